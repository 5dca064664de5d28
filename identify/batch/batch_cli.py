"""``identify batch``: re-identify a campaign of stored runs on a Dask cluster."""

from __future__ import annotations

from pathlib import Path

from ..atomic import check_folder
from ..errors import RecordingError

HELP = "fit, explain or map many runs at once, locally or on a Dask cluster; one table"


def add_arguments(p):
    p.add_argument("jobs", nargs="+", metavar="JOB",
                   help="a run file, CSV or MAT recording, a folder (searched recursively) or a glob")
    p.add_argument("--do", choices=("fit", "explain", "map"), default="fit",
                   help="what to do with each run (default fit)")
    p.add_argument("--out", required=True, metavar="RESULTS_DIR",
                   help="folder for campaign.parquet, campaign.csv and runs/ (per-run JSON, figures)")
    p.add_argument("--scheduler", metavar="ADDRESS",
                   help="a running Dask scheduler, e.g. tcp://10.0.0.5:8786 (default: a local cluster)")
    p.add_argument("--workers", type=int, metavar="N",
                   help="local worker processes (default: one per core)")
    p.add_argument("--resume", action="store_true",
                   help="skip runs whose content and options already have a result in RESULTS_DIR")
    p.add_argument("--upload", action="store_true",
                   help="ship each file's bytes to the workers (when they cannot see the paths)")
    p.add_argument("--plots", action="store_true",
                   help="per-run figures beside the JSON (fit: Fig. 5; explain: the report; map: always)")
    p.add_argument("--bootstrap", type=int, default=100, metavar="N",
                   help="fit: block-bootstrap replicates (default 100, as identify fit)")
    p.add_argument("--seed", type=int, default=0, help="fit: seed of the bootstrap (default 0)")
    p.add_argument("--baseline", default="hinge", metavar="hinge|linear|MODEL.json",
                   help="explain: model to start from (as identify explain)")
    p.add_argument("--fixed", action="store_true", help="explain: with MODEL.json, do not refit it")
    p.add_argument("--channels", metavar="MAP", help="channel map for .mat files (as identify fit)")
    p.add_argument("--sample-rate", type=float, metavar="HZ", help="sample rate when a file has none")
    p.add_argument("--arm-length", type=float, metavar="M", help="arm length [m]; overrides the files'")
    p.add_argument("--run", help="run name inside run files holding several")


def options_of(args) -> dict:
    """The options a result depends on (its resume key) and nothing else."""
    o = {"channels": args.channels, "sample_rate": args.sample_rate,
         "arm_length": args.arm_length, "run": args.run, "figures": bool(args.plots or args.do == "map")}
    if args.do == "fit":
        o.update(bootstrap=args.bootstrap, seed=args.seed)
    if args.do == "explain":
        baseline = args.baseline
        if baseline not in ("hinge", "linear"):
            # The model travels by value: the workers need not see the file,
            # and an edited model file is another option set.
            baseline = str(Path(baseline).resolve())
        o.update(baseline=baseline, fixed=args.fixed)
    return o


def check(args):
    if args.bootstrap < 0:
        raise RecordingError("--bootstrap", f"{args.bootstrap} replicates: must be >= 0")
    if not 0 <= args.seed < 2 ** 32:
        raise RecordingError("--seed", f"{args.seed} must be an integer from 0 to {2 ** 32 - 1}")
    if args.workers is not None and args.workers < 1:
        raise RecordingError("--workers", f"{args.workers}: must be >= 1")
    if args.workers is not None and args.scheduler:
        raise RecordingError("--workers", "applies to the local cluster, not to --scheduler")
    if args.scheduler and "://" not in args.scheduler:
        raise RecordingError("--scheduler", f"{args.scheduler!r}: expected an address like tcp://HOST:PORT")
    if args.do == "explain" and args.baseline not in ("hinge", "linear"):
        from ..explain import model_from_file
        model_from_file(Path(args.baseline), fixed=args.fixed)  # bad model file: refused now
    elif args.fixed:
        raise RecordingError("--fixed", "needs --do explain --baseline MODEL.json")
    check_folder(args.out, what="the results")


def run(args) -> int:
    from .engine import run_batch
    from .jobs import expand_jobs
    check(args)
    paths = expand_jobs(args.jobs)
    options = options_of(args)
    o = run_batch(paths, do=args.do, options=options, out_dir=Path(args.out), scheduler=args.scheduler,
                  workers=args.workers, resume_done=args.resume, upload=args.upload)
    print(f"identify batch: {o.total} run(s): {o.ok} ok, {o.failed} failed"
          + (f", {o.skipped} skipped (already done)" if o.skipped else "")
          + f"; {o.ran} ran in {o.elapsed_s:.1f} s")
    for p in o.table:
        print(f"wrote {p}")
    return 0
