"""Wall time of ``identify explain`` on a ~2*10^5-sample recording.

Issue target: <= 10 s on this machine. The figure is printed in absolute
seconds and as a ratio to a plain hinge fit, ``identify.fit.fit_recording(rec,
n_boot=0)`` (the whole Table 1: a row per frequency plus the all-sine row), on
the same recording in the same run, so that a loaded machine moves both alike.

Recordings: the paper's 4 frequencies x 6 levels (0.8..6 N*m, geometric) at
5 kHz, 1 % sensor noise, Table 1's average hinge, segments in random order:
207 000 samples. Two of them: a null one (no extra physics: explain tries
every candidate once and stops) and one with a concealed cubic stiffness
(k3 = 3000 N*m/rad^3, ~1 % of the restoring moment: one accepted term, a
break-point refinement and a second round of candidates), the usual worst
case of a real search.

Times are minima over ``--repeat`` interleaved rounds (explain, fit, explain,
fit, ...), single-threaded BLAS. With ``--long`` each long record is run
with a round's candidates on one process and on both cores (``workers``),
interleaved; wall and CPU (the forked workers' included) are printed, with
the load average beside them.

Run:  /work/venv/bin/python benchmarks/explain_speed.py      (~1-2 min)
"""

from __future__ import annotations

import os

for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_v, "1")

import argparse  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402

from identify.explain import explain  # noqa: E402
from identify.explain.output import build  # noqa: E402
from identify.fit import fit_recording  # noqa: E402
from identify.hinge import paper_hinge  # noqa: E402
from identify.simulate import ExtraTerms  # noqa: E402
from identify.synthetic import SensorChain, make_stepped_sine  # noqa: E402

TARGET_S = 10.0


def recording(extra, *, levels, fs, seed):
    n_seg = 4 * len(levels)
    return make_stepped_sine(params=paper_hinge(), levels=levels, sample_rate_hz=fs,
                             chain=SensorChain(noise_frac=0.01), extra=extra, seed=seed,
                             order=np.random.default_rng(seed).permutation(n_seg))


def long_record(kind, n, fs, seed=7, noise=0.01):
    """A single long record of the paper's hinge (identify.simulate): a
    log sine sweep 3-80 Hz or band-limited random drive 2-80 Hz, n samples,
    force / displacement / acceleration at 0.1 m arm, 1 % noise."""
    from scipy import signal

    from identify.recording import Recording, Segment
    from identify.simulate import simulate_hinge
    t = np.arange(n) / fs
    if kind == "sweep":
        m = 4.0 * signal.chirp(t, 3.0, t[-1], 80.0, method="logarithmic")
    else:
        b, a = signal.butter(4, [2.0, 80.0], btype="bandpass", fs=fs)
        m = signal.filtfilt(b, a, np.random.default_rng(seed).normal(size=n))
        m *= 3.0 / np.std(m)
    r = simulate_hinge(m, fs, paper_hinge(), oversample=4)
    L = 0.1
    rng = np.random.default_rng(seed + 1)
    ch = {"force": m / L, "displacement": r.theta * L, "acceleration": r.theta_ddot * L}
    ch = {k: v + rng.normal(0, noise * np.std(v), n) for k, v in ch.items()}
    return Recording(source=f"<{kind}>", sample_rate_hz=fs, channels=ch, arm_length_m=L,
                     segments=[Segment(index=0, kind=kind, first=0, last=n - 1)])


def _cpu():
    """CPU seconds of this process and its waited-for children (the forked
    workers of a parallel round)."""
    t = os.times()
    return t.user + t.system + t.children_user + t.children_system


def _timed(rec, workers):
    t, c = time.perf_counter(), _cpu()
    found = [f["physics"] for f in build(explain(rec, workers=workers))["findings"]]
    return time.perf_counter() - t, _cpu() - c, found


def time_long(args):
    """The issue's long records: a 2e5-sample sweep and random record
    (target <= 10 s) and a 1e6-sample stepped sine (target <= 60 s).

    Each is run on one process and on both cores (a round's candidates in
    forked workers), interleaved, minima over --repeat: the ratio is the
    second core's gain on this machine, at its load."""
    worst = {}
    cases = [("sweep 2e5", lambda: long_record("sweep", 200_000, 5000.0), TARGET_S),
             ("random 2e5", lambda: long_record("random", 200_000, 5000.0), TARGET_S)]
    if args.million:
        lv = tuple(float(v) for v in np.round(np.geomspace(0.8, 6.0, 8), 3))
        cases.append(("stepped sine 1e6", lambda: recording(None, levels=lv, fs=20000.0, seed=args.seed),
                      60.0))
    for name, make, target in cases:
        rec = make()
        best = {1: (np.inf, np.inf), None: (np.inf, np.inf)}
        found = {}
        for _ in range(args.repeat):
            for w in (1, None):
                dt, cpu, found[w] = _timed(rec, w)
                best[w] = (min(best[w][0], dt), min(best[w][1], cpu))
        if found[1] != found[None]:
            print(f"  {name}: findings DIFFER between 1 and 2 processes: {found[1]} / {found[None]}")
        (d1, c1), (d2, c2) = best[1], best[None]
        worst[name] = d2
        print(f"  {name:17s} {rec.n_samples} samples: explain {d2:.1f} s wall, {c2:.1f} s CPU on both cores; "
              f"{d1:.1f} s wall, {c1:.1f} s CPU on one (wall ratio {d1 / d2:.2f}); target <= {target:g} s: "
              f"{'met' if d2 <= target else 'NOT met'}; findings {found[None] or 'none'}; "
              f"load {os.getloadavg()[0]:.1f}")
    return worst


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--levels", type=int, default=6, help="levels per frequency (default 6)")
    ap.add_argument("--sample-rate", type=float, default=5000.0)
    ap.add_argument("--repeat", type=int, default=3, help="interleaved rounds (default 3)")
    ap.add_argument("--seed", type=int, default=7)
    ap.add_argument("--long", action="store_true", help="also the 2e5-sample sweep and random records")
    ap.add_argument("--million", action="store_true", help="with --long: also a 1e6-sample stepped sine")
    args = ap.parse_args(argv)
    sys.stdout.reconfigure(line_buffering=True)
    levels = tuple(float(v) for v in np.round(np.geomspace(0.8, 6.0, args.levels), 3))
    cases = {"null": None, "cubic k3=3000": ExtraTerms(k3=3000.0)}
    print(f"explain speed: 4 frequencies x {args.levels} levels {levels} N*m at "
          f"{args.sample_rate:g} Hz, 1 % noise; minima over {args.repeat} interleaved rounds; "
          f"target <= {TARGET_S:g} s")
    worst = 0.0
    for name, extra in cases.items():
        rec = recording(extra, levels=levels, fs=args.sample_rate, seed=args.seed)
        n = len(next(iter(rec.channels.values())))
        best = {"explain": np.inf, "fit": np.inf}
        found = None
        for _ in range(args.repeat):
            t = time.perf_counter()
            res = explain(rec)
            best["explain"] = min(best["explain"], time.perf_counter() - t)
            found = [f["physics"] for f in build(res)["findings"]]
            t = time.perf_counter()
            fit_recording(rec, n_boot=0)
            best["fit"] = min(best["fit"], time.perf_counter() - t)
        worst = max(worst, best["explain"])
        print(f"  {name:14s} {n} samples: explain {best['explain']:.2f} s, "
              f"fit_recording(n_boot=0) {best['fit']:.2f} s, ratio explain/fit "
              f"{best['explain'] / best['fit']:.2f}; findings {found or 'none'}")
    print(f"slowest explain {worst:.2f} s: target <= {TARGET_S:g} s "
          f"{'met' if worst <= TARGET_S else 'NOT met'}")
    if args.long:
        time_long(args)
    return 0


if __name__ == "__main__":
    sys.exit(main())
