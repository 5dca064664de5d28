"""Speed and reliability of the Eq. 3 fit against the paper's approach.

The paper fitted all nine parameters (J, P, C1, Fc, K1, K2, K3, s1, s2) of
M = J*qdd + f(q, qd) with MATLAB's lsqnonlin from a starting guess. The
baseline here is its SciPy counterpart, ``scipy.optimize.least_squares``
(trust-region reflective, 2-point finite-difference Jacobian, no scaling:
lsqnonlin's defaults), on the residual

    r = load - J*qdd - (P + C1*qd + Fc*sign(qd) + K1*a + K2*b + K3*c),

(a, b, c from :func:`identify.hinge.stiffness_basis`), started from a generic
guess: a linear fit load ~ J*qdd + c0 + C1*qd + Fc*sign(qd) + K*q gives J,
C1, Fc and K1 = K2 = K3 = K; s1, s2 sit at -/+25 % of the position range
around its mean, and P = c0 + K*s1 so that the start reproduces the linear
fit exactly.

Everything is measured in one run on one simulated stepped-sine recording of
about 10^6 samples (the paper's 4 frequencies x 8 levels, 1 % sensor noise),
and every figure is printed as a ratio against the baseline of that run.
Times are minima over interleaved rounds (``--repeat``), with single-threaded
BLAS: other jobs share the machine, and interleaving lets a burst of load hit
every contender alike.

Three comparisons, from like-for-like to end-to-end:

A. Same conditioned samples: the product's all-sine pooled set
   (``prepare`` + ``GroupData.arrays()``: cycle-averaged states, velocity
   reversals set aside). The product's solver there is the profiled
   break-point search (stage 1, :class:`BreakpointProblem`), which minimises
   the very same residual; its full group fit adds bias compensation and the
   in-band second stage, which deliberately minimise something else.
B. Same raw samples: the conditioned raw record from
   ``identify.conditioning.hinge_data`` over every sample of every sine
   segment (no cycle averaging, reversals kept), ~9e5 samples; product =
   profiled search on those samples.
C. End to end from the recording: ``fit_recording(rec, n_boot=0)`` (the whole
   Table 1: a row per frequency plus the all-sine row) against
   ``hinge_data`` + ``least_squares`` on B's samples (one all-sine row).

Then ``--starts`` random starts of least_squares on A's samples: break points
uniform in the position range (s1 < s2), the other parameters randomised
around the generic guess (factor exp(U(-ln 2, ln 2)) on J, C1, Fc, K1..K3;
P from the start's K1 and s1 plus N(0, 0.1*std(load))). A start reaches the
global optimum when its cost is within 1e-6 relative of (or below) the
product's profiled cost, or all nine parameters are within 1 % of the
product's. The product's search has no start: it grids the whole (s1, s2)
plane, so its result does not depend on one.

D. ``identify fit`` as shipped: 10^6 samples with its default bootstrap
   (100 replicates per row), target <= 5 s on this two-core machine. Timed
   end to end as the command runs it (``identify fit FILE --json``, a fresh
   process each time, the environment's own BLAS threading), wall and CPU
   (the process and its workers), against two baselines of the same run:
   ``np.load`` of the same channels and ``identify fit --bootstrap 0``. Then
   in-process against the previous implementation (``identify/fit.py`` and
   ``breakpoints.py`` as of ``--previous REV``, loaded from git: a simplex
   polish per replicate, a weighted sum per state and segment per replicate)
   and against the current one on one worker; parameters must agree to
   1e-9, standard errors within the bootstrap's own spread, and the current
   one's JSON for one and for all workers exactly.

Run:  /work/venv/bin/python benchmarks/fit_speed.py   (about 2-3 min)
      /work/venv/bin/python benchmarks/fit_speed.py --part bootstrap   (D only)
"""

from __future__ import annotations

import os

# Single-threaded BLAS for both contenders: on a shared two-core machine
# threaded BLAS spins against other jobs and makes timings erratic.
for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_v, "1")

import argparse  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402
from scipy.optimize import least_squares  # noqa: E402

from identify.breakpoints import BreakpointProblem  # noqa: E402
from identify.conditioning import classify_segments, hinge_data  # noqa: E402
from identify.fit import fit_group, fit_recording, group_by_frequency, prepare  # noqa: E402
from identify.hinge import PAPER_INERTIA, paper_hinge, stiffness_basis  # noqa: E402
from identify.synthetic import PAPER_FREQUENCIES_HZ, SensorChain, make_stepped_sine  # noqa: E402

#: Parameter order of the nine-parameter residual.
NAMES = ("J", "P", "C1", "Fc", "K1", "K2", "K3", "s1", "s2")


def residual(p, q, qd, qdd, load):
    J, P, C1, Fc, K1, K2, K3, s1, s2 = p
    a, b, c = stiffness_basis(q, s1, s2)
    return load - J * qdd - (P + C1 * qd + Fc * np.sign(qd) + K1 * a + K2 * b + K3 * c)


def rss(p, data) -> float:
    r = residual(p, *data)
    return float(r @ r)


def vec(d: dict) -> np.ndarray:
    return np.array([d[k] for k in NAMES], float)


def linear_fit(data):
    q, qd, qdd, load = data
    X = np.column_stack([qdd, np.ones_like(q), qd, np.sign(qd), q])
    return np.linalg.lstsq(X, load, rcond=None)[0]


def generic_guess(data) -> np.ndarray:
    q = data[0]
    J, c0, C1, Fc, K = linear_fit(data)
    m, span = float(np.mean(q)), float(np.ptp(q))
    s1, s2 = m - 0.25 * span, m + 0.25 * span
    return np.array([J, c0 + K * s1, C1, Fc, K, K, K, s1, s2])


def random_start(data, rng) -> np.ndarray:
    q, load = data[0], data[3]
    J, c0, C1, Fc, K = linear_fit(data)
    f = lambda: float(np.exp(rng.uniform(-np.log(2.0), np.log(2.0))))
    s1, s2 = np.sort(rng.uniform(q.min(), q.max(), 2))
    K1, K2, K3 = K * f(), K * f(), K * f()
    P = c0 + K1 * s1 + rng.normal(0.0, 0.1 * np.std(load))
    return np.array([J * f(), P, C1 * f(), Fc * f(), K1, K2, K3, s1, s2])


def interleaved(fns: dict, rounds: int):
    """Minimum wall time of each callable over ``rounds`` rounds that run them
    all in turn, so that a burst of load from other jobs hits every contender
    alike; returns ({name: seconds}, {name: last result})."""
    best = {k: np.inf for k in fns}
    out = {}
    for _ in range(rounds):
        for k, fn in fns.items():
            t = time.perf_counter()
            out[k] = fn()
            best[k] = min(best[k], time.perf_counter() - t)
    return best, out


def lsq(data, x0):
    return least_squares(residual, x0, args=tuple(data))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--sample-rate", type=float, default=5000.0, help="Hz (default 5000)")
    ap.add_argument("--duration", type=float, default=5.5,
                    help="recorded seconds per (frequency, level) dwell; 5.5 s gives ~1e6 samples")
    ap.add_argument("--noise", type=float, default=0.01, help="sensor noise, fraction of channel RMS")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--starts", type=int, default=20)
    ap.add_argument("--repeat", type=int, default=3, help="timing repeats (minimum is kept)")
    ap.add_argument("--per-frequency-hinge", action="store_true",
                    help="simulate Table 1's row per frequency instead of one hinge (average row)")
    ap.add_argument("--part", choices=("all", "bootstrap"), default="all",
                    help="bootstrap: only D (identify fit with its default bootstrap)")
    ap.add_argument("--previous", default="5ef836e",
                    help="git revision of the previous fit implementation for D")
    args = ap.parse_args(argv)
    R = max(1, args.repeat)

    truth = paper_hinge(J=PAPER_INERTIA)
    params = paper_hinge if args.per_frequency_hinge else truth
    t0 = time.perf_counter()
    rec = make_stepped_sine(params=params, frequencies_hz=PAPER_FREQUENCIES_HZ,
                            sample_rate_hz=args.sample_rate, min_duration_s=args.duration,
                            chain=SensorChain(noise_frac=args.noise), seed=args.seed)
    t_sim = time.perf_counter() - t0
    print(f"recording: {rec.n_samples} samples at {args.sample_rate:g} Hz, "
          f"{len(PAPER_FREQUENCIES_HZ)} frequencies x 8 levels, {args.duration:g} s per dwell, "
          f"noise {100 * args.noise:g} % of RMS, hinge = "
          f"{'Table 1 row per frequency' if args.per_frequency_hinge else 'Table 1 average row'}, "
          f"J = {PAPER_INERTIA:.4g} (simulated in {t_sim:.1f} s)")
    print(f"timings: minimum over interleaved rounds ({5 * R} for A, {R} for B and C); "
          "least_squares = TRF, 2-point Jacobian, x_scale=1, default tolerances "
          "(lsqnonlin defaults); "
          f"BLAS threads {os.environ['OPENBLAS_NUM_THREADS']}")

    if args.part == "bootstrap":
        bootstrap_speed(rec, args.previous, R)
        return
    segs = classify_segments(rec)
    sines = [s for g in group_by_frequency(segs) for s in g]
    gd = prepare(rec, sines)
    q, qd, qdd, load, _ = gd.arrays()
    A = (q, qd, qdd, load)
    x0A = generic_guess(A)

    # --- A: same conditioned samples (cheap: many interleaved rounds) ---
    tA, oA = interleaved({
        "lsq": lambda: lsq(A, x0A),
        "search": lambda: BreakpointProblem(*A).search(),
        "group": lambda: fit_group(gd, rec.source, label="all sine", n_boot=0),
    }, 5 * R)
    t_lsA, t_searchA, t_group = tA["lsq"], tA["search"], tA["group"]
    lsA, solA, row = oA["lsq"], oA["search"], oA["group"]
    pA_prod, pA_full, pA_ls = vec(solA.as_dict()), vec(row.params), lsA.x
    cA_prod, cA_full, cA_ls, cA_0 = rss(pA_prod, A), rss(pA_full, A), rss(pA_ls, A), rss(x0A, A)

    # --- B and C: the raw record and the whole recording ---
    hd = hinge_data(rec)
    sel = np.zeros(hd.n, bool)
    for s in sines:
        sel[s.slice()] = True
    B = (hd.q[sel], hd.qd[sel], hd.qdd[sel], hd.load[sel])
    x0B = generic_guess(B)
    tB, oB = interleaved({
        "hinge_data": lambda: hinge_data(rec),
        "lsq": lambda: lsq(B, x0B),
        "search": lambda: BreakpointProblem(*B).search(),
        "fit_recording": lambda: fit_recording(rec, n_boot=0),
        "all_sine": lambda: fit_group(prepare(rec, sines), rec.source, label="all sine", n_boot=0),
    }, R)
    t_hd, t_lsB, t_searchB, t_rec, t_allrow = (tB[k] for k in ("hinge_data", "lsq", "search",
                                                                "fit_recording", "all_sine"))
    lsB, solB = oB["lsq"], oB["search"]
    pB_prod, pB_ls = vec(solB.as_dict()), lsB.x
    cB_prod, cB_ls, cB_full = rss(pB_prod, B), rss(pB_ls, B), rss(pA_full, B)

    print()
    print("A. same conditioned samples: all-sine pooled set (cycle-averaged, reversals set aside), "
          f"n = {len(q)}")
    print(f"   least_squares from generic guess  {t_lsA:8.3f} s  nfev {lsA.nfev:4d}  RSS {cA_ls:.6g}"
          f"   (RSS at the start {cA_0:.4g})   = baseline")
    print(f"   product profiled search (stage 1) {t_searchA:8.3f} s  speed x{t_lsA / t_searchA:6.2f}"
          f"  RSS {cA_prod:.6g}  RSS ratio {cA_prod / cA_ls:.7f}")
    print(f"   product full group fit, n_boot=0  {t_group:8.3f} s  speed x{t_lsA / t_group:6.2f}"
          f"  RSS {cA_full:.6g}  RSS ratio {cA_full / cA_ls:.7f}"
          "  (bias-compensated, in-band stage 2: not the plain-RSS minimiser)")
    print()
    print(f"B. same raw samples: hinge_data over every sine-segment sample, n = {len(B[0])}")
    print(f"   least_squares from generic guess  {t_lsB:8.3f} s  nfev {lsB.nfev:4d}  RSS {cB_ls:.6g}"
          "   = baseline")
    print(f"   product profiled search (stage 1) {t_searchB:8.3f} s  speed x{t_lsB / t_searchB:6.2f}"
          f"  RSS {cB_prod:.6g}  RSS ratio {cB_prod / cB_ls:.7f}")
    print(f"   product all-sine row (fit on A) evaluated on B:            "
          f"  RSS {cB_full:.6g}  RSS ratio {cB_full / cB_ls:.7f}")
    print()
    print(f"C. end to end from the {rec.n_samples}-sample recording")
    base_C = t_hd + t_lsB
    print(f"   hinge_data + least_squares (1 row) {base_C:7.3f} s  "
          f"(conditioning {t_hd:.3f} s + fit {t_lsB:.3f} s)   = baseline")
    print(f"   fit_recording, n_boot=0 (5 rows)  {t_rec:8.3f} s  speed x{base_C / t_rec:6.2f}"
          f"   vs least_squares alone x{t_lsB / t_rec:6.2f}")
    print(f"   prepare + all-sine fit_group      {t_allrow:8.3f} s  speed x{base_C / t_allrow:6.2f}"
          f"   vs least_squares alone x{t_lsB / t_allrow:6.2f}")

    print()
    print("parameters (relative error against the simulated hinge"
          + (", which differs per frequency: all-sine rows have no single truth)"
             if args.per_frequency_hinge else ")"))
    cols = [("product all-sine", pA_full), ("A profiled", pA_prod), ("A lsq", pA_ls),
            ("B profiled", pB_prod), ("B lsq", pB_ls)]
    print("   " + f"{'':4s}{'truth':>11s}" + "".join(f"{c:>18s}" for c, _ in cols))
    tv = vec(truth.as_dict())
    for j, k in enumerate(NAMES):
        print("   " + f"{k:4s}{tv[j]:11.5g}" + "".join(f"{p[j] / tv[j] - 1:+18.2e}" for _, p in cols))

    # --- random starts on A ---
    n = args.starts
    if n > 0:
        print()
        print(f"{n} random starts of least_squares on A's samples (n = {len(q)}); "
              "global optimum = product's profiled cost")
        rng = np.random.default_rng(args.seed)
        ok, t_all, best = 0, 0.0, cA_ls
        for i in range(n):
            x0 = random_start(A, rng)
            t = time.perf_counter()
            r = lsq(A, x0)
            dt = time.perf_counter() - t
            t_all += dt
            c = rss(r.x, A)
            best = min(best, c)
            close = np.all(np.abs(r.x / pA_prod - 1.0) <= 0.01)
            hit = bool(c <= cA_prod * (1 + 1e-6) or close)
            ok += hit
            print(f"   start {i:2d}: s1 {x0[7]:+.5f} s2 {x0[8]:+.5f} -> s1 {r.x[7]:+.5f} s2 {r.x[8]:+.5f}"
                  f"  RSS/global {c / cA_prod:12.6g}  nfev {r.nfev:4d}  {dt:6.2f} s  "
                  f"{'global' if hit else 'LOCAL'}")
        print(f"   least_squares reached the global optimum from {ok}/{n} starts "
              f"({100 * ok / n:.0f} %); {n - ok} ended in a local optimum")
        print(f"   least_squares time over all starts {t_all:.3f} s"
              + (f", per start that reached the global optimum {t_all / ok:.3f} s"
                 f" (x{t_all / ok / t_searchA:.1f} the profiled search)" if ok else ""))
        print(f"   lowest RSS least_squares found (generic guess included) / product's profiled RSS"
              f" = {best / cA_prod:.7f}"
              + ("  (below 1: the search's grid refinement stops that far short of the exact"
                 " optimum)" if best < cA_prod else ""))
    grid = []
    for ng in (60, 120, 240):
        grid.append(BreakpointProblem(*A).search(n_grid=ng).cost)
    print("   product profiled search: no start (grids the whole s1 < s2 plane); its cost with "
          "n_grid 60/120/240 relative to 120: "
          + " / ".join(f"{c / grid[1]:.7f}" for c in grid))

    print()
    print("targets: >= 20x faster at equal or lower RSS (ratio <= 1 + 1e-6); never a local optimum")

    def verdict(speed, ratio):
        return "met" if speed >= 20 and ratio <= 1 + 1e-6 else "NOT met"

    print(f"   A: profiled search x{t_lsA / t_searchA:.1f} at RSS ratio {cA_prod / cA_ls:.7f}: "
          f"{verdict(t_lsA / t_searchA, cA_prod / cA_ls)};"
          f" full group fit x{t_lsA / t_group:.2f} at {cA_full / cA_ls:.4f}: "
          f"{verdict(t_lsA / t_group, cA_full / cA_ls)}")
    print(f"   B: profiled search x{t_lsB / t_searchB:.1f} at RSS ratio {cB_prod / cB_ls:.7f}: "
          f"{verdict(t_lsB / t_searchB, cB_prod / cB_ls)}")
    print(f"   C: fit_recording x{base_C / t_rec:.1f} (x{t_lsB / t_rec:.1f} against the least_squares "
          f"call alone); its all-sine row on B's samples at RSS ratio {cB_full / cB_ls:.4f}: "
          f"{verdict(base_C / t_rec, cB_full / cB_ls)}")
    if n > 0:
        print(f"   local optima: least_squares {n - ok}/{n} random starts; product: none possible "
              "(no start, global grid)")

    print()
    bootstrap_speed(rec, args.previous, R)


def previous_fit(rev):
    """identify.fit as of ``rev`` (with its breakpoints module), loaded from
    git into the identify package under other names; None if git cannot."""
    import importlib.util
    import subprocess
    import sys
    from pathlib import Path

    root = Path(__file__).resolve().parent.parent
    mods = {}
    for name in ("breakpoints", "fit"):
        try:
            src = subprocess.run(["git", "-C", str(root), "show", f"{rev}:identify/{name}.py"],
                                 capture_output=True, text=True, check=True).stdout
        except (OSError, subprocess.CalledProcessError):
            return None
        src = src.replace("from .breakpoints import", "from ._prev_breakpoints import")
        # Names renamed since (issue 10), under the old names.
        src = src.replace("_hinge_channels, classify_segments",
                          "classify_segments, hinge_channels as _hinge_channels")
        src = src.replace("Deriver, reversal_mask", "Deriver, keep_away_from_reversals as reversal_mask")
        # The same analysis band as the current fit (its change is a
        # deliberate change of results, not of speed).
        src = src.replace("d = Deriver(stack, floors)",
                          "from .fit import fit_edge_hz\n        d = Deriver(stack, floors, "
                          "edge_hz=fit_edge_hz(stack.rate_hz, stack.frequency_hz))")
        full = f"identify._prev_{name}"
        spec = importlib.util.spec_from_loader(full, loader=None)
        mod = importlib.util.module_from_spec(spec)
        mod.__package__ = "identify"
        sys.modules[full] = mod
        exec(compile(src, f"<identify/{name}.py at {rev}>", "exec"), mod.__dict__)
        mods[name] = mod
    return mods["fit"]


def _cli_time(args, env=None, cwd=None):
    """Wall and CPU seconds (the process and its workers) of one command."""
    import resource
    import subprocess

    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t = time.perf_counter()
    subprocess.run(args, check=True, capture_output=True, env=env, cwd=cwd)
    wall = time.perf_counter() - t
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return wall, cpu


def bootstrap_speed(rec, rev, R):
    import json
    import sys
    import tempfile
    from pathlib import Path

    from identify import fit as cur
    from identify.load import load_recording
    from identify.runfile import write_run

    n_boot = 100
    workers = cur.default_workers()
    print(f"D. identify fit with its default bootstrap ({n_boot} replicates per row) on "
          f"{rec.n_samples} samples; {workers} worker process(es) by default; target <= 5 s")
    prev = previous_fit(rev)
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "rec.h5"
        write_run(path, rec)
        npy = Path(tmp) / "channels.npz"
        np.savez(npy, **rec.channels)
        exe = str(Path(sys.executable).with_name("identify"))
        out = Path(tmp) / "fit.json"
        # The CLI as a user runs it: the environment's own BLAS threading
        # (this script pins BLAS to one thread for the in-process contenders).
        env_blas = {k: os.environ.pop(k) for k in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS",
                                                    "MKL_NUM_THREADS") if k in os.environ}
        cli = {"np.load of the channels (baseline)": None,
               "identify fit --bootstrap 0": [exe, "fit", str(path), "--bootstrap", "0",
                                              "--json", str(out)],
               "identify fit (default bootstrap)": [exe, "fit", str(path), "--json", str(out)]}
        # The command as of --previous: that revision's identify package,
        # exported from git, run with this interpreter.
        prev_env = None
        try:
            import subprocess
            old = Path(tmp) / "previous"
            old.mkdir()
            root = Path(__file__).resolve().parent.parent
            archive = subprocess.run(["git", "-C", str(root), "archive", rev, "identify"],
                                     capture_output=True, check=True).stdout
            subprocess.run(["tar", "-x", "-C", str(old)], input=archive, check=True)
            prev_env = dict(os.environ, PYTHONPATH=str(old))
            cli[f"identify fit at {rev} (default)"] = [sys.executable, "-m", "identify", "fit",
                                                       str(path), "--json", str(out)]
        except (OSError, subprocess.CalledProcessError):
            pass
        best = {k: (np.inf, np.inf) for k in cli}
        for _ in range(R):
            for k, args in cli.items():
                if args is None:
                    t = time.perf_counter()
                    c = time.process_time()
                    with np.load(npy) as z:
                        _ = {n: z[n] for n in z.files}
                    r = (time.perf_counter() - t, time.process_time() - c)
                else:
                    r = (_cli_time(args, prev_env, cwd=prev_env["PYTHONPATH"])  # not this checkout
                         if k.startswith("identify fit at") else _cli_time(args))
                best[k] = (min(best[k][0], r[0]), min(best[k][1], r[1]))
        os.environ.update(env_blas)
        base = best["np.load of the channels (baseline)"][0]
        print("   end to end, a fresh process each (minimum over rounds; CPU = the process and its "
              "workers, user + system):")
        for k, (w, c) in best.items():
            verdict = ("   (target <= 5 s: " + ("met" if w <= 5 else "NOT met") + ")"
                       if k.endswith("(default bootstrap)") else "")
            if k.startswith("identify fit at"):
                cur_w, cur_c = best["identify fit (default bootstrap)"]
                verdict = f"   current x{w / cur_w:.2f} faster (wall), x{c / cur_c:.2f} less CPU"
            print(f"   {k:38s} {w:7.2f} s wall  {c:6.2f} s CPU  x{w / base:7.1f} the np.load"
                  + verdict)
        print(f"   default bootstrap against --bootstrap 0: x{best['identify fit (default bootstrap)'][0] / best['identify fit --bootstrap 0'][0]:.2f} wall")

        fns = {"current": lambda: cur.fit_recording(load_recording(path), n_boot=n_boot),
               "current, 1 worker": lambda: cur.fit_recording(load_recording(path), n_boot=n_boot,
                                                              workers=1)}
        if prev is not None:
            fns["previous"] = lambda: prev.fit_recording(load_recording(path), n_boot=n_boot)
        t, res = interleaved(fns, R)
    base = t.get("previous")
    print(f"   in-process (BLAS pinned to one thread; previous = identify/fit.py at {rev}):")
    for k, v in t.items():
        rel = f"  x{base / v:5.2f} faster than previous" if base else ""
        print(f"   {k:22s} {v:7.2f} s{rel}")
    a, b = res["current"].as_json(), res["current, 1 worker"].as_json()
    same = json.dumps(a, sort_keys=True) == json.dumps(b, sort_keys=True)
    print(f"   current on all workers and on one: {'identical JSON' if same else 'DIFFERENT'}")
    if "previous" in res:
        c = res["previous"].as_json()
        rows = [(r, q) for r, q in zip(a["per_frequency"] + [a["all_sine"]], c["per_frequency"] + [c["all_sine"]])]
        worst = max(abs(r[k] / q[k] - 1) for r, q in rows for k in NAMES)
        se = [abs(r["stderr"][k] / q["stderr"][k] - 1) for r, q in rows for k in NAMES
              if q["stderr"].get(k)]
        print(f"   current vs previous: parameters agree to {worst:.1e} (relative), standard errors "
              f"to {max(se):.1e} (median {np.median(se):.1e}; the bootstrap's own spread of a "
              f"standard error from {n_boot} replicates is ~{1 / np.sqrt(2 * (n_boot - 1)):.0%})")


if __name__ == "__main__":
    main()
