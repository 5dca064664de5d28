"""Figures of ``identify verify``."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..figures import save_figure


def _plt():
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def mac_grid(linear: dict, path: Path):
    plt = _plt()
    tags = [t for t in ("fixed", "free", "free_converged") if t in linear]
    fig, axes = plt.subplots(len(tags), 3, figsize=(12, 3.8 * len(tags)), layout="constrained", squeeze=False)
    for row, tag in enumerate(tags):
        for col, k in enumerate(("K1", "K2", "K3")):
            M = np.array(linear[tag][k]["mac"])
            ax = axes[row, col]
            im = ax.imshow(M, vmin=0, vmax=1, cmap="viridis")
            for i in range(M.shape[0]):
                for j in range(M.shape[1]):
                    bad = (i == j and M[i, j] < 0.9) or (i != j and M[i, j] > 0.1)
                    ax.text(j, i, f"{M[i, j]:.2f}", ha="center", va="center", fontsize=7,
                            fontweight="bold" if bad else "normal",
                            color="#ff5050" if bad else ("k" if M[i, j] > 0.5 else "w"))
            n = M.shape[0]
            ax.set_xticks(range(n), [str(i + 1) for i in range(n)])
            ax.set_yticks(range(n), [str(i + 1) for i in range(n)])
            ax.set_xlabel("full FE mode")
            ax.set_ylabel("reduced-model mode")
            m = linear[tag][k].get("modes", {"A": 1, "B": 6})
            ax.set_title(f"{tag.replace('_', ' ')} ({m['A']} + {m['B']} modes), hinge {k}")
    fig.colorbar(im, ax=axes, shrink=0.6, label="MAC (w DOF)")
    fig.suptitle("MAC, reduced model (modes of A + B) vs full FE model; red: diagonal < 0.9 or off-diagonal > 0.1")
    save_figure(fig, path, dpi=110, make_parents=False)


def level_dependence(random: dict, linear: dict, path: Path, extra: dict | None = None):
    plt = _plt()
    from .verify import PAPER_TABLE4
    fig, ax = plt.subplots(figsize=(7.5, 5), layout="constrained")
    for series, lab, mk in ((random, "identified hinge (friction)", "o-"), (extra, "same hinge, Fc = 0", "s--")):
        if not series:
            continue
        rows = [r for r in series["levels"] if not r["outside_band"]]
        L = [r["level_N_rms"] for r in rows]
        F = [r["first_frequency_hz"] for r in rows]
        U = [r["uncertainty_hz"] for r in rows]
        ax.errorbar(L, F, yerr=U, fmt=mk, capsize=3, label=lab)
    colors = {"K1": "C3", "K2": "C2", "K3": "C4"}
    for k in ("K1", "K2", "K3"):
        f = linear["fixed"][k]["reduced_hz"][0]
        ax.axhline(f, color=colors[k], lw=1, ls=":", label=f"linear {k}: {f:.1f} Hz (paper {PAPER_TABLE4[k]} Hz)")
    ax.set_xscale("log")
    ax.set_xlabel("tip force level, N rms (10–400 Hz random)")
    ax.set_ylabel("first natural frequency, Hz (one-mode fit of H1)")
    stuck = [r["level_N_rms"] for r in random["levels"] if r["outside_band"]]
    if stuck:
        ax.text(0.02, 0.97, f"friction holds the hinge (frequency above the band) at {stuck} N",
                transform=ax.transAxes, va="top", fontsize=8)
    ax.set_title("Fig. 17 analogue: first frequency against input level, A clamped")
    ax.legend(fontsize=8)
    save_figure(fig, path, dpi=110, make_parents=False)


def sweeps(runs: list, path: Path):
    plt = _plt()
    fig, axes = plt.subplots(1, len(runs), figsize=(5 * len(runs), 4.4), layout="constrained", squeeze=False)
    for ax, r in zip(axes[0], runs):
        f = r["freqs_hz"]
        ax.semilogy(f, r["up_m"], "o-", ms=3, label="sweep up")
        ax.semilogy(f, r["down_m"], "s--", ms=3, label="sweep down")
        ttl = f"{r['amplitude_N']} N, C1 = {r['C1']:g}"
        ttl += f"\njump {r['jump_separation_percent']:.1f} %" if r["jump"] else "\nno jump"
        ax.set_title(ttl, fontsize=9)
        ax.set_xlabel("frequency, Hz")
        ax.set_ylabel("tip w amplitude, m")
        ax.legend(fontsize=8)
    fig.suptitle("Fig. 2 analogue: stepped sine up and down, A clamped")
    save_figure(fig, path, dpi=110, make_parents=False)


def tip_sine(series, nrmse, path: Path):
    plt = _plt()
    t, F, yr, ys, ph_s, ph_r = series
    sel = t >= t[-1] - 0.1
    fig, (a1, a2, a3) = plt.subplots(3, 1, figsize=(8, 7.5), sharex=True, layout="constrained")
    a1.plot(t[sel], F[sel])
    a1.set_ylabel("tip force, N")
    a1.set_title("Fig. 18 analogue: 40 Hz tip sine, A clamped")
    a2.plot(t[sel], yr[sel], label="recorded (concealed hinge + noise)", lw=1)
    a2.plot(t[sel], ys[sel], "--", label=f"model (NRMSE {100 * nrmse:.1f} %)", lw=1.2)
    a2.set_ylabel("tip acceleration, m/s²")
    a2.legend(fontsize=8)
    a3.plot(t[sel], ph_r[sel], label="recorded φ")
    a3.plot(t[sel], ph_s[sel], "--", label="model φ")
    a3.set_ylabel("hinge rotation φ, rad")
    a3.set_xlabel("time, s")
    a3.legend(fontsize=8)
    save_figure(fig, path, dpi=110, make_parents=False)
