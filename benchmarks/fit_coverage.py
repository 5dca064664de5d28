"""Coverage of the fit's 95 % intervals over many simulated recordings.

Each recording is a simulated stepped-sine test with a known hinge and its
own sensor-noise seed; it is fitted with ``fit_recording(rec, n_boot=...,
seed=<same seed>)`` and every row's ``ci95[name] = [lo, hi]`` (block bootstrap
over excitation cycles) is checked against the simulated value. Target: 90-98 %
of intervals contain the truth, per parameter.

Design (default, chosen to keep the run short): one excitation frequency,
30 Hz, x the paper's eight levels, simulated with Table 1's 30 Hz row and
J = PAPER_INERTIA, 5 kHz, 1 % sensor noise, the product's default dwell
(1 s recorded per level, ~29 averaged cycles after settling). The recording
then has one hinge, so the 30 Hz row and the all-sine row (same samples,
other bootstrap seed) are both checked. ``--frequencies 5 15 30 50`` runs
the paper's full design (about 5x the time); with ``--hinge table-row``
each frequency gets its own Table 1 row and the all-sine row, which then has
no single truth, is skipped.

Baseline, in the same run: a naive Gaussian interval, estimate +- 1.96 se,
se from the Jacobian covariance sigma^2 (J^T J)^-1 at the product's optimum,
J^T J from the final (in-band) design matrix at the estimated break points
with the s1, s2 columns by central finite differences, sigma^2 = RSS/(n-9).
Same point estimate, so the two differ only in the interval.

Printed per parameter: coverage (bootstrap, naive), mean interval width over
|truth|, bias/se = mean(estimate - truth) / mean(bootstrap stderr), sd/se =
std of the estimates over the recordings / mean bootstrap stderr (> 1: the
bootstrap intervals are too narrow), the same against the naive se, and
off0/se = (estimate on a noise-free recording - truth) / mean stderr, the
deterministic part of the bias, and the same noise-free offset with 4x the
sample rate ("4x fs") and with 4x the simulator's internal rate at the same
sample rate ("4x sim"), to tell conditioning/sampling effects from the
simulator's integration error. "reading" compares the coverage a Gaussian
estimate would have with only the observed bias or only the observed width
mismatch.

Run:   /work/venv/bin/python benchmarks/fit_coverage.py            (~3-10 min, 2 workers)
Smoke: /work/venv/bin/python benchmarks/fit_coverage.py --recordings 20
Dask:  ... fit_coverage.py --scheduler local      (identify.batch's local cluster, --jobs workers)
       ... fit_coverage.py --scheduler tcp://HOST:8786   (a running cluster; see README)
"""

from __future__ import annotations

import os

# One BLAS thread per worker: the workers are the parallelism.
for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_v, "1")

import argparse  # noqa: E402
import multiprocessing as mp  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from math import erf  # noqa: E402

import numpy as np  # noqa: E402

from identify.bandfit import BandProblem  # noqa: E402
from identify.breakpoints import LINEAR_NAMES  # noqa: E402
from identify.conditioning import classify_segments  # noqa: E402
from identify.fit import GroupData, fit_recording, group_by_frequency, prepare  # noqa: E402
from identify.hinge import PAPER_INERTIA, PARAMETER_NAMES, paper_hinge  # noqa: E402
from identify.synthetic import SensorChain, make_stepped_sine  # noqa: E402

NAMES = PARAMETER_NAMES  # K1 K2 K3 s1 s2 C1 Fc P J
CFG: dict = {}


def hinge_for(cfg):
    if cfg["hinge"] == "average":
        return lambda f: paper_hinge(None, J=PAPER_INERTIA)
    return lambda f: paper_hinge(f, J=PAPER_INERTIA)


def simulate(cfg, seed, noise, *, rate_factor=1, oversample=4):
    return make_stepped_sine(params=hinge_for(cfg), frequencies_hz=tuple(cfg["frequencies"]),
                             sample_rate_hz=cfg["sample_rate"] * rate_factor,
                             chain=SensorChain(noise_frac=noise), seed=seed, oversample=oversample)


def _phi(x):
    return 0.5 * (1.0 + erf(x / np.sqrt(2.0)))


def reading(cover, b, r, off0):
    """Why a coverage misses the target, from b = bias/se and r = sd/se:
    the coverage a Gaussian estimate would have with only the bias (r = 1),
    or only the width mismatch (b = 0)."""
    if 0.90 <= cover <= 0.98:
        return "ok"
    if cover > 0.98:
        return "too wide"
    bias_only = _phi(1.96 - b) - _phi(-1.96 - b)
    width_only = 2 * _phi(1.96 / r) - 1
    if width_only >= 0.90 and bias_only < 0.90:
        why = "bias"
    elif bias_only >= 0.90 and width_only < 0.90:
        why = "too narrow"
    elif bias_only < 0.90:
        why = "bias + too narrow"
    else:
        why = "bias and width together"
    if "bias" in why and abs(off0) > 0.5 * abs(b) and np.sign(off0) == np.sign(b):
        why += " (deterministic)"
    return why


def group_data(rec):
    """The GroupData fit_recording builds: one per frequency, then the pool."""
    fs = rec.sample_rate_hz
    segs = [s for s in classify_segments(rec)
            if not (s.kind == "sine" and s.n_samples * s.frequency_hz / fs < 2.0)]
    gds = [prepare(rec, g) for g in group_by_frequency(segs)]
    pooled = GroupData(derivers=[d for gd in gds for d in gd.derivers],
                       masks=[m for gd in gds for m in gd.masks], absolute=gds[0].absolute)
    return gds + [pooled]


def naive_se(gd: GroupData, params: dict) -> np.ndarray:
    """Jacobian (Gauss-Newton) standard errors at the estimate, NAMES order."""
    if not gd.absolute:
        raise RuntimeError("naive baseline implemented for recordings with absolute position only")
    states = [d.states() for d in gd.derivers]
    bp = BandProblem(states, gd.masks, noise=gd.noise())
    s1, s2 = params["s1"], params["s2"]
    theta = np.array([params[k] for k in LINEAR_NAMES])
    X, y = bp.design(s1, s2)
    r = y - X @ theta
    h = 1e-3 * (s2 - s1)
    d1 = (bp.design(s1 + h, s2)[0] @ theta - bp.design(s1 - h, s2)[0] @ theta) / (2 * h)
    d2 = (bp.design(s1, s2 + h)[0] @ theta - bp.design(s1, s2 - h)[0] @ theta) / (2 * h)
    Jm = np.column_stack([X, d1, d2])  # LINEAR_NAMES + (s1, s2)
    n, p = Jm.shape
    sigma2 = float(r @ r) / (n - p)
    sc = np.sqrt(np.sum(Jm * Jm, axis=0)) + 1e-300
    Jn = Jm / sc
    cov = np.linalg.pinv(Jn.T @ Jn) / np.outer(sc, sc) * sigma2
    se = dict(zip(LINEAR_NAMES + ("s1", "s2"), np.sqrt(np.maximum(np.diag(cov), 0.0))))
    return np.array([se[k] for k in NAMES])


def truth_rows(cfg, report):
    """(label, truth vector or None) per row, in report order."""
    hinge = hinge_for(cfg)
    out = []
    for row in report.per_frequency:
        f = min(cfg["frequencies"], key=lambda g: abs(g - row.frequency_hz))
        t = hinge(f)
        out.append((row.label, np.array([getattr(t, k) for k in NAMES])))
    single = cfg["hinge"] == "average" or len(cfg["frequencies"]) == 1
    t = hinge(cfg["frequencies"][0])
    out.append((report.all_sine.label, np.array([getattr(t, k) for k in NAMES]) if single else None))
    return out


def run_one(seed, cfg=None):
    cfg = cfg or CFG
    try:
        rec = simulate(cfg, seed, cfg["noise"])
        rep = fit_recording(rec, n_boot=cfg["n_boot"], seed=seed)
        gds = group_data(rec)
        rows = rep.per_frequency + [rep.all_sine]
        res = {}
        for (label, tv), row, gd in zip(truth_rows(cfg, rep), rows, gds):
            if tv is None:
                continue
            res[label] = dict(
                est=np.array([row.params[k] for k in NAMES]),
                se=np.array([row.stderr[k] for k in NAMES]),
                lo=np.array([row.ci95[k][0] for k in NAMES]),
                hi=np.array([row.ci95[k][1] for k in NAMES]),
                nse=naive_se(gd, row.params), truth=tv)
        return seed, res, None
    except Exception as e:  # a failed fit is counted, not fatal
        return seed, None, f"{type(e).__name__}: {e}"


def _init(cfg):
    CFG.update(cfg)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--recordings", type=int, default=200)
    ap.add_argument("--n-boot", type=int, default=100)
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--frequencies", type=float, nargs="+", default=[30.0])
    ap.add_argument("--hinge", choices=("table-row", "average"), default="table-row",
                    help="Table 1's row per frequency (default) or its average row for all")
    ap.add_argument("--noise", type=float, default=0.01, help="sensor noise, fraction of channel RMS")
    ap.add_argument("--sample-rate", type=float, default=5000.0)
    ap.add_argument("--first-seed", type=int, default=1000)
    ap.add_argument("--scheduler", metavar="local|tcp://HOST:PORT",
                    help="run the recordings through identify.batch's Dask machinery: a local "
                         "cluster of --jobs workers, or a running scheduler (default: a fork pool)")
    args = ap.parse_args(argv)
    sys.stdout.reconfigure(line_buffering=True)
    cfg = dict(frequencies=sorted(args.frequencies), hinge=args.hinge, noise=args.noise,
               sample_rate=args.sample_rate, n_boot=args.n_boot)
    _init(cfg)
    seeds = list(range(args.first_seed, args.first_seed + args.recordings))
    print(f"design: {len(cfg['frequencies'])} frequency(ies) {cfg['frequencies']} Hz x 8 levels, "
          f"hinge = Table 1 {'row per frequency' if args.hinge == 'table-row' else 'average row'}, "
          f"J = {PAPER_INERTIA:.5g}, {args.sample_rate:g} Hz, noise {100 * args.noise:g} % of RMS; "
          f"{args.recordings} recordings (noise seeds {seeds[0]}..{seeds[-1]}, bootstrap seed = "
          f"noise seed), n_boot = {args.n_boot}, {args.jobs} worker(s)", flush=True)

    # Deterministic part of the bias: the same test without sensor noise.
    # Diagnostics of where it comes from: 4x the sample rate (conditioning,
    # anti-alias filter and reversal masks shrink in time), and 4x the
    # simulator's internal rate at the same sample rate (integration error).
    def noise_free(**kw):
        rep0 = fit_recording(simulate(cfg, 0, 0.0, **kw), n_boot=0)
        return {lab: np.array([row.params[k] for k in NAMES])
                for row, (lab, tv) in zip(rep0.per_frequency + [rep0.all_sine], truth_rows(cfg, rep0))
                if tv is not None}

    est0, est0_fs, est0_dt = noise_free(), noise_free(rate_factor=4), noise_free(oversample=16)

    t0 = time.perf_counter()
    results, failures = [], []
    dask_ctx = None
    if args.scheduler:
        # The same submission, retries and KilledWorker handling as identify
        # batch (identify.batch.engine); the task is this script's run_one,
        # which simulates in memory and needs the naive baseline's data.
        from identify.batch.engine import cluster_client, completed
        dask_ctx = cluster_client(None if args.scheduler == "local" else args.scheduler, args.jobs)
        client = dask_ctx.__enter__()
        pool = None
        it = ((seed, *((res[1], res[2]) if res else (None, err))) for seed, res, err in
              completed(client, run_one, seeds, data=lambda _s: cfg, retries=0))
    elif args.jobs > 1:
        pool = mp.get_context("fork").Pool(args.jobs, initializer=_init, initargs=(cfg,))
        it = pool.imap_unordered(run_one, seeds)
    else:
        pool, it = None, map(run_one, seeds)
    for i, (seed, res, err) in enumerate(it, 1):
        if err is not None:
            failures.append((seed, err))
        else:
            results.append(res)
        if i % 10 == 0 or i == len(seeds):
            el = time.perf_counter() - t0
            print(f"  {i}/{len(seeds)} recordings, {el:.0f} s, eta {el / i * (len(seeds) - i):.0f} s",
                  file=sys.stderr, flush=True)
    if pool is not None:
        pool.close()
        pool.join()
    if dask_ctx is not None:
        dask_ctx.__exit__(None, None, None)
    elapsed = time.perf_counter() - t0
    print(f"fitted {len(results)} recordings in {elapsed:.0f} s "
          f"({elapsed * args.jobs / max(len(seeds), 1):.1f} s per recording per worker); "
          f"{len(failures)} failed" + (": " + "; ".join(f"seed {s}: {e}" for s, e in failures[:5])
                                       if failures else ""))
    if not results:
        return 1
    n = len(results)
    mc = 100 * np.sqrt(0.95 * 0.05 / n)
    print(f"Monte-Carlo standard error of a 95 % coverage figure over {n} recordings: {mc:.1f} points")
    labels = list(results[0])
    summary = {}
    for lab in labels:
        g = {k: np.array([r[lab][k] for r in results]) for k in results[0][lab]}
        t = g["truth"][0]
        cover = np.mean((g["lo"] <= t) & (t <= g["hi"]), axis=0)
        ncover = np.mean(np.abs(g["est"] - t) <= 1.96 * g["nse"], axis=0)
        width = np.mean((g["hi"] - g["lo"]) / np.abs(t), axis=0)
        nwidth = np.mean(2 * 1.96 * g["nse"] / np.abs(t), axis=0)
        se = np.mean(g["se"], axis=0)
        nse = np.mean(g["nse"], axis=0)
        bias = np.mean(g["est"], axis=0) - t
        sd = np.std(g["est"], axis=0, ddof=1)
        off0 = est0[lab] - t
        off_fs = est0_fs[lab] - t
        off_dt = est0_dt[lab] - t
        summary[lab] = cover
        print()
        print(f"row '{lab}': {n} recordings")
        print(f"  {'':3s} {'truth':>11s} {'cover':>6s} {'naive':>6s} {'width/|t|':>9s} "
              f"{'naive w':>8s} {'bias/|t|':>9s} {'bias/se':>7s} {'sd/se':>5s} "
              f"{'sd/naive':>8s} {'off0/se':>7s} {'4x fs':>6s} {'4x sim':>6s}  reading")
        for j, k in enumerate(NAMES):
            why = reading(cover[j], bias[j] / se[j], sd[j] / se[j], off0[j] / se[j])
            print(f"  {k:3s} {t[j]:11.5g} {100 * cover[j]:5.1f}% {100 * ncover[j]:5.1f}% "
                  f"{width[j]:9.2e} {nwidth[j]:8.2e} {bias[j] / abs(t[j]):+9.2e} "
                  f"{bias[j] / se[j]:+7.2f} {sd[j] / se[j]:5.2f} {sd[j] / nse[j]:8.2f} "
                  f"{off0[j] / se[j]:+7.2f} {off_fs[j] / se[j]:+6.2f} {off_dt[j] / se[j]:+6.2f}  {why}")
        inside = np.sum((cover >= 0.90) & (cover <= 0.98))
        print(f"  bootstrap: {inside}/{len(NAMES)} parameters within 90-98 %, mean coverage "
              f"{100 * cover.mean():.1f} % (naive Gaussian baseline: "
              f"{np.sum((ncover >= 0.90) & (ncover <= 0.98))}/{len(NAMES)}, mean {100 * ncover.mean():.1f} %;"
              f" bootstrap/naive mean coverage x{cover.mean() / max(ncover.mean(), 1e-12):.2f},"
              f" mean width ratio x{np.mean(width / nwidth):.2f})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
