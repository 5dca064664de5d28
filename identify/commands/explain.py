"""``identify explain RECORDING [--baseline hinge|linear|MODEL.json|FIN.toml] [--json OUT] [--report DIR]``."""

from __future__ import annotations

import json
from pathlib import Path

from ..atomic import check_folder, check_outputs, write_text_atomic
from ..errors import RecordingError
from .inputs import add_input, incomplete, load

HELP = "find the physics a model leaves out, model it, show the fit improve"


def add_arguments(p) -> None:
    add_input(p)
    p.add_argument("--baseline", default="hinge", metavar="hinge|linear|MODEL.json|FIN.toml",
                   help="model to start from: Eq. 3 (default), a linear oscillator, a model file, or a "
                        "coupled-fin model (FIN_MODEL .toml: the recording is compared with the fin's simulation)")
    p.add_argument("--fixed", action="store_true",
                   help="with MODEL.json: use its parameters as given instead of refitting them")
    p.add_argument("--json", metavar="OUT", help="write baseline, findings and final model as JSON")
    p.add_argument("--report", "--plots", dest="report", metavar="DIR",
                   help="write the figures and a short summary")


def run(args) -> int:
    from ..explain import explain, model_from_file
    from ..explain.output import build, summary
    from ..explain.response import response_nrmse
    check_outputs(args.json)
    if args.report:
        check_folder(args.report)
    if str(args.baseline).endswith(".toml"):
        return _run_fin(args)
    rec = load(args)
    baseline = args.baseline
    if baseline not in ("hinge", "linear"):
        baseline = model_from_file(Path(baseline), fixed=args.fixed)
    elif args.fixed:
        raise RecordingError(args.recording, "--fixed needs --baseline MODEL.json")
    result = explain(rec, baseline=baseline)
    nrmse = {"response_nrmse_baseline": response_nrmse(rec, result.baseline),
             "response_nrmse_final": response_nrmse(rec, result.final)}
    # A model that cannot be simulated has no response figure.
    d = build(result, response=None if None in nrmse.values() else nrmse)
    d["source"] = str(args.recording)
    d["complete"] = rec.complete
    warn = incomplete(rec)
    if warn:
        d.setdefault("warnings", []).append(warn)
    from ..trends import frequency_trends
    trend = frequency_trends(rec, result=result)
    if trend is not None:
        d["trends"] = [trend]
    print(summary(d, args.recording))
    if warn:
        print(f"warning: {warn}")
    if args.json:
        write_text_atomic(args.json, json.dumps(d, indent=2) + "\n")
        print(f"wrote {args.json}")
    if args.report:
        from ..explain.report import write_report
        for p in write_report(rec, result, d, Path(args.report)):
            print(f"wrote {p}")
    return 0


def _run_fin(args) -> int:
    """The recording against the coupled fin of a FIN_MODEL file."""
    from ..explain.fin_baseline import explain_fin
    from ..explain.fin_output import build, summary, write_report
    from ..fin.finfile import read_fin_model
    if args.fixed:
        raise RecordingError(args.baseline, "--fixed is for MODEL.json; a fin model is always used as given")
    spec = read_fin_model(args.baseline)
    rec = load(args)
    result = explain_fin(rec, spec)
    d = build(result)
    d["source"] = str(args.recording)
    d["complete"] = rec.complete
    warn = incomplete(rec)
    if warn:
        d.setdefault("warnings", []).append(warn)
    print(summary(d, args.recording))
    if warn:
        print(f"warning: {warn}")
    if args.json:
        write_text_atomic(args.json, json.dumps(d, indent=2) + "\n")
        print(f"wrote {args.json}")
    if args.report:
        for p in write_report(result, d, Path(args.report)):
            print(f"wrote {p}")
    return 0
