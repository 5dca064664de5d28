"""``identify fit RECORDING [--json OUT] [--plots DIR] [--model-out MODEL.json]``."""

from __future__ import annotations

import json
from pathlib import Path

from ..atomic import check_folder, check_outputs, write_text_atomic
from ..errors import RecordingError
from .inputs import add_input, incomplete, load

HELP = "fit Eq. 3 per excitation frequency (Table 1)"


def add_arguments(p) -> None:
    add_input(p)
    p.add_argument("--json", metavar="OUT", help="write the results as JSON")
    p.add_argument("--plots", metavar="DIR", help="write measured-against-fitted figures (Fig. 5)")
    p.add_argument("--model-out", metavar="MODEL.json", help="write the average hinge as a model file")
    p.add_argument("--bootstrap", type=int, default=100, metavar="N",
                   help="block-bootstrap replicates for the uncertainties (default 100; 0 = none)")
    p.add_argument("--seed", type=int, default=0, help="seed of the bootstrap")


def run(args) -> int:
    from ..fit import fit_recording
    from ..table import format_table
    if args.bootstrap < 0:
        raise RecordingError("--bootstrap", f"{args.bootstrap} replicates: must be >= 0")
    if not 0 <= args.seed < 2 ** 32:
        raise RecordingError("--seed", f"{args.seed} must be an integer from 0 to {2 ** 32 - 1}")
    check_outputs(args.json, args.model_out)
    if args.plots:
        check_folder(args.plots)
    rec = load(args)
    warn = incomplete(rec)
    report = fit_recording(rec, n_boot=args.bootstrap, seed=args.seed, warnings=[warn] if warn else ())
    print(format_table(report))
    if args.json:
        d = report.as_json()
        d["complete"] = rec.complete
        write_text_atomic(args.json, json.dumps(d, indent=2) + "\n")
        print(f"wrote {args.json}")
    if args.model_out:
        model = {"model": "hinge_eq3", "units": report.units, "parameters": report.average,
                 "source": report.source}
        write_text_atomic(args.model_out, json.dumps(model, indent=2) + "\n")
        print(f"wrote {args.model_out}")
    if args.plots:
        from ..plots import fit_figures
        for p in fit_figures(rec, report, Path(args.plots)):
            print(f"wrote {p}")
    return 0
