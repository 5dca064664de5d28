"""Time simulation of the reduced fin (41 DOF, 1 + 6 modes, hinge φ) through
a 60 s stepped sine: implicit Newmark with located events against
scipy's solve_ivp (LSODA, events at the break points) on the same model,
same run.

    .venv/bin/python benchmarks/fin_sim_speed.py [--seconds 60] [--ref-seconds 0.2] [--h 1e-4]

Friction-free hinge (Fc = 0): the solve_ivp reference carries no stick
phases. The reference is far too slow for 60 s here, so it runs over the
first --ref-seconds of the same input and is compared per simulated second.
"Equal accuracy": a tight reference (rtol 1e-10) over that piece gives the
error of Newmark at --h; the reference is then timed at the loosest rtol
whose own error is no larger.
"""

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")   # small matvecs: threads only spin on the shared machine

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from identify.fin.model import build_model  # noqa: E402
from identify.fin.newmark import simulate  # noqa: E402
from identify.fin.reference import reference  # noqa: E402
from identify.hinge import paper_hinge  # noqa: E402


def stepped_sine(total, f_lo=20.0, f_hi=200.0, n_freq=30, amp=3.0):
    fr = np.geomspace(f_lo, f_hi, n_freq)
    hold = total / n_freq
    ph0 = np.concatenate([[0.0], np.cumsum(2 * np.pi * fr * hold)])

    def force(t):
        t = np.asarray(t, float)
        i = np.minimum((t / hold).astype(int), n_freq - 1)
        return amp * np.sin(ph0[i] + 2 * np.pi * fr[i] * (t - i * hold))
    return force


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=60.0)
    ap.add_argument("--ref-seconds", type=float, default=0.2)
    ap.add_argument("--h", type=float, default=1e-4)
    a = ap.parse_args()
    m = build_model()
    hp = paper_hinge().replace(Fc=0.0, J=0.0)
    force = stepped_sine(a.seconds)
    n = int(round(a.seconds / a.h))
    t0 = time.perf_counter()
    r = simulate(m, hp, force, a.h, n)
    t_nm = time.perf_counter() - t0
    print(f"model: {m.n} DOF; Newmark h = {a.h:g} s, {n} steps over {a.seconds:g} s: {t_nm:.2f} s, "
          f"{n / t_nm:,.0f} steps/s, {r.events} located events")
    # accuracy over a piece of the same input where the hinge crosses its break points
    # most (the hold nearest 100 Hz), both sides started from Newmark's state there
    hold = a.seconds / 30
    fr = np.geomspace(20.0, 200.0, 30)
    i = int(np.argmin(abs(fr - 100.0)))
    t_start = (i + 0.5) * hold
    k0 = int(round(t_start / a.h))
    pre = simulate(m, hp, force, a.h, k0)
    fpiece = lambda t: force(np.asarray(t) + k0 * a.h)
    nr = int(round(a.ref_seconds / a.h))
    te = a.h * np.arange(nr + 1)
    piece = simulate(m, hp, fpiece, a.h, nr, x0=pre.x)
    y0 = pre.x[:2 * m.n]
    print(f"reference piece: {a.ref_seconds:g} s from t = {k0 * a.h:.2f} s ({fr[i]:.0f} Hz), "
          f"{piece.events} located events in it")
    t0 = time.perf_counter()
    tt, Yt, _ = reference(m, hp, fpiece, a.ref_seconds, te, rtol=1e-10, atol=1e-14, y0=y0)
    t_tight = time.perf_counter() - t0
    phi_t = np.interp(te, tt, Yt[m.n - 1])
    scale = np.ptp(phi_t)
    err_nm = np.max(np.abs(piece.phi - phi_t)) / scale
    print(f"tight reference (LSODA rtol 1e-10) over {a.ref_seconds:g} s: {t_tight:.2f} s; "
          f"Newmark max error in φ {100 * err_nm:.3f} % of its range")
    chosen = None
    for rtol in (1e-4, 1e-5, 1e-6, 1e-7, 1e-8):
        t0 = time.perf_counter()
        tr, Yr, ne = reference(m, hp, fpiece, a.ref_seconds, te, rtol=rtol, atol=rtol * 1e-4, y0=y0)
        dt = time.perf_counter() - t0
        err = np.max(np.abs(np.interp(te, tr, Yr[m.n - 1]) - phi_t)) / scale
        print(f"  LSODA rtol {rtol:g}: {dt:.2f} s, error {100 * err:.3f} %, {ne} events")
        if err <= err_nm:
            chosen = (rtol, dt, err)
            break
    if chosen is None:
        chosen = (rtol, dt, err)
        print("  (no tolerance tried reached Newmark's error; the tightest one is timed)")
    rtol, dt, err = chosen
    per_s_ref = dt / a.ref_seconds
    per_s_nm = t_nm / a.seconds
    print(f"per simulated second: Newmark {per_s_nm:.3f} s, solve_ivp (rtol {rtol:g}) {per_s_ref:.3f} s; "
          f"ratio {per_s_ref / per_s_nm:.1f}x")
    print(f"targets: >= 1e5 steps/s: {'met' if n / t_nm >= 1e5 else 'NOT met'}; "
          f">= 20x faster: {'met' if per_s_ref / per_s_nm >= 20 else 'NOT met'}")


if __name__ == "__main__":
    main()
