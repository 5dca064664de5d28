"""``identify trend``: the hinge across a campaign, with a test of change."""

from __future__ import annotations

import json
from pathlib import Path

from ..errors import RecordingError

HELP = "each hinge parameter across a batch's runs, with a test of change (parameter_drift)"


def add_arguments(p):
    p.add_argument("results", metavar="RESULTS_DIR", help="the --out folder of identify batch --do fit")
    p.add_argument("--by", metavar="KEY",
                   help="date (default when the runs have one), run, or a metadata key "
                        "(temperature_c: a trend; specimen, a hinge build: a step between groups)")
    p.add_argument("--row", default="average",
                   help="which Table 1 row to follow: average (default), 'all sine' or e.g. '30 Hz'")
    p.add_argument("--plots", metavar="DIR", help="write a figure per parameter with error bars")
    p.add_argument("--json", metavar="OUT", help="write the trends and tests as JSON "
                                                 "(default RESULTS_DIR/trend.json)")


def run(args) -> int:
    from ..atomic import write_text_atomic
    from .table import TABLE_NAME, read_table
    from .trend import summary, trend, trend_figures
    res = Path(args.results)
    if not (res / f"{TABLE_NAME}.parquet").is_file():
        raise RecordingError(res, f"holds no {TABLE_NAME}.parquet (expected the --out folder of identify batch)")
    if args.plots and Path(args.plots).exists() and not Path(args.plots).is_dir():
        raise RecordingError(args.plots, "is a file, expected a folder for the figures")
    try:
        table = read_table(res)
    except Exception as e:  # pyarrow's errors for a damaged file
        raise RecordingError(res / f"{TABLE_NAME}.parquet", f"cannot read ({' '.join(str(e).split())})") from None
    if "K1" not in table:
        raise RecordingError(res, "the table holds no fit parameters (run identify batch --do fit)")
    d = trend(table, by=args.by, row=args.row)
    print(summary(d))
    out = Path(args.json) if args.json else res / "trend.json"
    write_text_atomic(out, json.dumps(d, indent=2) + "\n")
    print(f"wrote {out}")
    if args.plots:
        for p in trend_figures(d, Path(args.plots)):
            print(f"wrote {p}")
    return 0
