"""``rigctl run PLAN [--sim] [--fast] [--out RUN.h5] [plan overrides]``.

Validates the whole plan first (exit 2 before anything is driven), connects
to the instruments (``--sim``: a simulated rig started in this process),
configures them, streams every sample into the run file and executes the
plan, printing one status line per step.  Exit statuses:
:data:`rigctl.safety.EXIT`.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

from ..plans import PlanError, add_plan_arguments, load_plan, overrides_from_args
from ..rigfile import add_rig_arguments
from ..safety import EXIT, EXIT_FAULT

HELP = "run a test plan on the rig (or --sim), streaming into a run file"


def add_arguments(p) -> None:
    p.add_argument("plan", metavar="PLAN", help="built-in plan (stepped-sine, sweep, random) "
                                                "or a .toml plan file")
    p.add_argument("--out", metavar="RUN.h5", help="run file to write (default run-<UTC time>.h5); "
                                                   "an existing file is refused unless --overwrite")
    p.add_argument("--overwrite", action="store_true", help="replace an existing run file")
    p.add_argument("--sim", action="store_true",
                   help="run on a simulated rig started in this process")
    p.add_argument("--fast", action="store_true",
                   help="with --sim: faster than real time")
    p.add_argument("--sim-config", metavar="FILE",
                   help="with --sim: simulator config (physics, [sim], [faults.*])")
    add_rig_arguments(p)
    add_plan_arguments(p)


def _usage(msg):
    from ..errors import UsageError
    return UsageError(msg)


def connect(args, plan):
    """The rig for ``args`` (``--rig``, ``--sim`` or the plan's instruments), not connected."""
    from ..rig_setup import rig_from_args
    return rig_from_args(args, plan)


def run(args) -> int:

    try:
        plan = load_plan(args.plan, overrides_from_args(args), simulated=bool(args.sim or args.rig))
    except PlanError as exc:
        raise _usage(str(exc)) from None
    if getattr(args, "yes", False) and hasattr(plan, "prompt"):
        plan.prompt = "none"
    out = Path(args.out) if args.out else Path(time.strftime("run-%Y%m%d-%H%M%S.h5", time.gmtime()))
    try:
        # A new folder for a run is what an engineer means by --out runs/today/x.h5.
        out.parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise _usage(f"{out.parent}: cannot create the folder ({exc.strerror})") from None
    # The write lock first, before the file or the instruments are touched: a run
    # being written is never replaced, --overwrite or not (the RunWriter takes it again).
    from ..runlock import RunLocked, acquire, lock_path
    from ..stream import StreamError, free_space_problem
    try:
        lock = acquire(out)
    except RunLocked as exc:
        raise _usage(str(exc)) from None
    except OSError as exc:
        raise _usage(f"{out}: cannot create the lock file {lock_path(out).name} "
                     f"({exc.strerror or exc})") from None
    if lock.unsupported:
        print(f"# {out.parent}: the file system does not support locks; nothing stops a second "
              f"run on {out.name}", flush=True)
    try:
        if out.exists() and not args.overwrite:
            raise _usage(f"{out} exists; choose another --out or give --overwrite")
        try:
            problem = free_space_problem(out)
        except StreamError as exc:
            raise _usage(str(exc)) from None
        if problem:
            raise _usage(problem)
        rig = connect(args, plan)
        try:
            status, _ = execute(rig, plan, out, overwrite=bool(args.overwrite),
                                simulated=bool(args.sim))
            return status
        finally:
            rig.close()
    finally:
        lock.release()


def execute(rig, plan, out, *, overwrite=False, simulated=False, printer=None, engine_hook=None):
    """Connect, configure and run ``plan`` on ``rig`` (a :class:`~rigctl.rig_setup.Rig`
    not yet connected); returns (exit status, engine or None).  The caller closes the rig."""
    from ..engine import Engine
    from ..rig_setup import AC_CORNER_HZ, block_size_for
    from ..safety import Shutdown
    from ..stream import StreamError

    say = printer or (lambda s: print(s, flush=True))
    problems = rig.connect()
    for name, idn in rig.identities.items():
        say(f"# {name}: {idn['manufacturer']} {idn['model']} s/n {idn['serial']} "
            f"fw {idn['firmware']} at {idn['resource']}")
    if problems:
        for p in problems:
            print(f"rigctl: {p}", file=sys.stderr)
        Shutdown(rig).make_safe()
        return EXIT_FAULT, None
    fs = float(plan.sample_rate_hz)
    block = block_size_for(fs)
    try:
        pending = rig.error_queues()
        for name, errs in pending.items():
            if errs:
                say(f"# {name}: cleared old errors " + "; ".join(f"{c} {m!r}" for c, m in errs))
        setup = rig.configure(fs, block)
    except Exception as exc:
        print(f"rigctl: configuring the instruments failed: {exc}", file=sys.stderr)
        Shutdown(rig).make_safe()
        return EXIT_FAULT, None
    say(f"# digitizer {setup['sample_rate_hz']:g} Hz, {block}-sample blocks, inputs "
        + ", ".join(f"{l}=ch{n}" for l, n in setup["channels"].items()))
    say(f"# writing {out}")
    meta = {"instruments": dict(rig.identities, amplifier_gain_v_per_v=rig.amplifier_gain,
                                simulated=bool(simulated), rig=rig.run_file_description()),
            "sensors": {k: v.as_json() for k, v in rig.sensors.items() if k in setup["channels"]}}
    eng = Engine(rig, plan, out, fs=fs, block=block, ac_corner_hz=AC_CORNER_HZ,
                 mode="w" if overwrite else "w-", printer=say)
    if engine_hook is not None:
        engine_hook(eng)
    try:
        status = eng.run(meta)
    except StreamError as exc:
        Shutdown(rig).make_safe()
        raise _usage(str(exc)) from None
    finish = getattr(plan, "finish_run_file", None)      # results written after the stream
    if finish is not None and eng.summary is not None:
        n = finish(out, eng)
        say(f"# wrote the FRFs of {n} points into {out}")
    trip = eng.shutdown.trip
    if trip is not None:
        print(f"rigctl: run stopped: {trip.kind}: {trip.message}", file=sys.stderr)
        for a in eng.shutdown.actions:
            say(f"# {a}")
    summary = getattr(eng, "summary", None)
    say(f"# wrote {out}: {summary.samples if summary else '?'} samples, "
        f"status {status} ({EXIT.get(status, '?')})")
    return status, eng
