"""``identify``: hinge models from stored shaker runs.

    identify fit RECORDING [--json OUT] [--plots DIR]
    identify map RECORDING --out DIR
    identify explain RECORDING [--baseline hinge|linear|MODEL.json] [--json OUT] [--report DIR]

Exit status: 0 done; 2 bad input or an unusable output path (one line on
stderr naming the file and the problem); 1 an unexpected internal error, a
bug (one line; IDENTIFY_DEBUG=1 shows the traceback); 130 interrupted.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import warnings
from pathlib import Path

from .errors import RecordingError


def _add_input(p):
    p.add_argument("recording", help="a run file (.h5), CSV interchange file (.csv) or MATLAB file (.mat)")
    p.add_argument("--channels", metavar="MAP",
                   help="for .mat files: quantity=VAR[unit],... e.g. force=V1[N],displacement=V2[m]")
    p.add_argument("--sample-rate", type=float, metavar="HZ", help="sample rate when the file has no time base")
    p.add_argument("--arm-length", type=float, metavar="M",
                   help="arm from hinge axis to the tip sensors [m]; overrides the file's")
    p.add_argument("--run", help="run name inside a run file with several runs")


def _load(args):
    from .load import load_recording
    return load_recording(args.recording, channel_map=args.channels, run=args.run,
                          sample_rate_hz=args.sample_rate, arm_length_m=args.arm_length)


def _atomic_write_text(path: Path, text: str):
    """Write through a temporary name so a crash never leaves a half file
    under the real name."""
    from .atomic import write_text_atomic
    write_text_atomic(path, text)


def _check_outputs(*paths):
    """Refuse an unusable output path before the work, not after it."""
    for p in paths:
        if p:
            if Path(p).is_dir():
                raise RecordingError(p, "is a directory, expected a file name")
            _check_folder(Path(p).parent, named=p)


def _check_folder(path, named=None):
    """An output folder must be a folder, or creatable: no file in the way."""
    p = Path(path)
    if p.exists() and not p.is_dir():
        raise RecordingError(named or p, f"{p} is a file, not a folder" if named
                             else "is a file, expected a folder for the output")
    for parent in p.parents:
        if parent.exists():
            if not parent.is_dir():
                raise RecordingError(named or p, f"{parent} is a file, not a folder")
            break


def _incomplete(rec):
    """The warning every reader gives for a run that did not finish, or None."""
    from .load import incomplete_warning
    return incomplete_warning(rec)


def cmd_fit(args) -> int:
    from .fit import fit_recording
    from .table import format_table
    if args.bootstrap < 0:
        raise RecordingError("--bootstrap", f"{args.bootstrap} replicates: must be >= 0")
    if not 0 <= args.seed < 2 ** 32:
        raise RecordingError("--seed", f"{args.seed} must be an integer from 0 to {2 ** 32 - 1}")
    _check_outputs(args.json, args.model_out)
    if args.plots:
        _check_folder(args.plots)
    rec = _load(args)
    warn = _incomplete(rec)
    report = fit_recording(rec, n_boot=args.bootstrap, seed=args.seed, warnings=[warn] if warn else ())
    print(format_table(report))
    if args.json:
        d = report.as_json()
        d["complete"] = rec.complete
        _atomic_write_text(Path(args.json), json.dumps(d, indent=2) + "\n")
        print(f"wrote {args.json}")
    if args.model_out:
        model = {"model": "hinge_eq3", "units": report.units, "parameters": report.average,
                 "source": report.source}
        _atomic_write_text(Path(args.model_out), json.dumps(model, indent=2) + "\n")
        print(f"wrote {args.model_out}")
    if args.plots:
        from .plots import fit_figures
        for p in fit_figures(rec, report, Path(args.plots)):
            print(f"wrote {p}")
    return 0


def _require_one_cycle(rec):
    """A force that never crosses its mean both ways holds no full cycle."""
    import numpy as np
    from .conditioning import _hinge_channels
    ch, _ = _hinge_channels(rec)
    x = ch["moment"] - np.mean(ch["moment"])
    up = np.count_nonzero((x[:-1] < 0) & (x[1:] >= 0))
    down = np.count_nonzero((x[:-1] >= 0) & (x[1:] < 0))
    if min(up, down) < 1:
        raise RecordingError(rec.source, f"record too short to hold one cycle of its excitation "
                                         f"({rec.n_samples} samples, {rec.duration_s:.3g} s)")


def cmd_map(args) -> int:
    from .forcestate import write_map
    _check_folder(args.out)
    rec = _load(args)
    if "moment" in rec.channels or "force" in rec.channels:
        _require_one_cycle(rec)
    warn = _incomplete(rec)
    if warn:
        print(f"warning: {warn}")
    for p in write_map(rec, Path(args.out)):
        print(f"wrote {p}")
    return 0


def cmd_explain(args) -> int:
    from .explain import explain, model_from_file
    from .explain_output import build, summary
    from .explain_response import response_nrmse
    _check_outputs(args.json)
    if args.report:
        _check_folder(args.report)
    rec = _load(args)
    baseline = args.baseline
    if baseline not in ("hinge", "linear"):
        baseline = model_from_file(Path(baseline), fixed=args.fixed)
    elif args.fixed:
        raise RecordingError(args.recording, "--fixed needs --baseline MODEL.json")
    result = explain(rec, baseline=baseline)
    response = {"response_nrmse_baseline": response_nrmse(rec, result.baseline),
                "response_nrmse_final": response_nrmse(rec, result.final)}
    if None in response.values():
        response = None  # a model that cannot be simulated has no response figure
    d = build(result, response=response)
    d["source"] = str(args.recording)
    d["complete"] = rec.complete
    warn = _incomplete(rec)
    if warn:
        d.setdefault("warnings", []).append(warn)
    from .trends import frequency_trends
    trend = frequency_trends(rec, result=result)
    if trend is not None:
        d["trends"] = [trend]
    print(summary(d, args.recording))
    if warn:
        print(f"warning: {warn}")
    if args.json:
        _atomic_write_text(Path(args.json), json.dumps(d, indent=2) + "\n")
        print(f"wrote {args.json}")
    if args.report:
        from .explain_report import write_report
        for p in write_report(rec, result, d, Path(args.report)):
            print(f"wrote {p}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="identify", description=__doc__.split("\n")[0])
    sub = ap.add_subparsers(dest="command", required=True)
    p = sub.add_parser("fit", help="fit Eq. 3 per excitation frequency (Table 1)")
    _add_input(p)
    p.add_argument("--json", metavar="OUT", help="write the results as JSON")
    p.add_argument("--plots", metavar="DIR", help="write measured-against-fitted figures (Fig. 5)")
    p.add_argument("--model-out", metavar="MODEL.json", help="write the average hinge as a model file")
    p.add_argument("--bootstrap", type=int, default=100, metavar="N",
                   help="block-bootstrap replicates for the uncertainties (default 100; 0 = none)")
    p.add_argument("--seed", type=int, default=0, help="seed of the bootstrap")
    p.set_defaults(func=cmd_fit)
    p = sub.add_parser("map", help="force-state map (Fig. 4) and its sections")
    _add_input(p)
    p.add_argument("--out", required=True, metavar="DIR", help="folder for the PNG figures and gridded data")
    p.set_defaults(func=cmd_map)
    p = sub.add_parser("explain", help="find the physics a model leaves out, model it, show the fit improve")
    _add_input(p)
    p.add_argument("--baseline", default="hinge", metavar="hinge|linear|MODEL.json",
                   help="model to start from: Eq. 3 (default), a linear oscillator, or a model file")
    p.add_argument("--fixed", action="store_true",
                   help="with MODEL.json: use its parameters as given instead of refitting them")
    p.add_argument("--json", metavar="OUT", help="write baseline, findings and final model as JSON")
    p.add_argument("--report", metavar="DIR", help="write the figures and a short summary")
    p.set_defaults(func=cmd_explain)
    from .structure.synth_cli import COMMANDS
    from .modal.update_cli import COMMANDS as MODAL_COMMANDS
    for name, c in {**COMMANDS, **MODAL_COMMANDS}.items():
        p = sub.add_parser(name, help=c.HELP)
        c.add_arguments(p)
        p.set_defaults(func=c.run)
    _add_campaign_commands(sub)
    from .fin import verify_cli
    p = sub.add_parser("verify", help=verify_cli.HELP)
    verify_cli.add_arguments(p)
    p.set_defaults(func=verify_cli.run)
    return ap


def _add_campaign_commands(sub):
    """``identify batch`` and ``identify trend`` (identify/batch/)."""
    from .batch import batch_cli, trend_cli
    for name, mod in (("batch", batch_cli), ("trend", trend_cli)):
        p = sub.add_parser(name, help=mod.HELP)
        mod.add_arguments(p)
        p.set_defaults(func=mod.run)


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    try:
        with warnings.catch_warnings():
            # numpy's RuntimeWarnings on odd data would print before (and
            # instead of) our one line; every input is checked where it is read.
            warnings.simplefilter("ignore", RuntimeWarning)
            return args.func(args)
    except RecordingError as e:
        print(f"identify: error: {_one_line(e)}", file=sys.stderr)
        return 2
    except OSError as e:
        # A file that cannot be opened or read (permissions, a vanished
        # disk); outputs report their own path through identify.atomic.
        where = e.filename or getattr(args, "recording", "")
        print(f"identify: error: {where}: {_one_line(e.strerror or e)}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("identify: interrupted", file=sys.stderr)
        return 130
    except Exception as e:  # a bug, not bad input: say so on one line
        if os.environ.get("IDENTIFY_DEBUG"):
            raise
        print(f"identify: internal error: {type(e).__name__}: {_one_line(e)} "
              "(set IDENTIFY_DEBUG=1 for the traceback)", file=sys.stderr)
        return 1


def _one_line(e) -> str:
    return " ".join(str(e).split())


if __name__ == "__main__":
    sys.exit(main())
