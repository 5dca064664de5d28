"""Figures of ``identify update --plots``: mobility curves analytical /
measured / improved (the paper's Figs. 11, 13) and mode shapes analytical /
measured / improved (Figs. 12, 14)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..figures import save_figure


def _mpl():
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def model_mobility(K, M, eta, rows, ref, freq_hz, lam=None, phi=None):
    """|iω H| at ``rows`` for excitation at ``ref``: from modes when given
    (all of them for small models), else by a sparse solve per frequency."""
    w = 2 * np.pi * np.asarray(freq_hz)
    if phi is not None and phi.shape[1] == K.shape[0]:
        d = 1.0 / (lam[None, :] * (1 + 1j * eta) - w[:, None] ** 2)      # (nf, nm)
        H = (phi[rows] @ (d * phi[ref][None, :]).T)
    else:
        from .synthetic import receptance
        H = receptance(K, M, eta, rows, ref, np.where(w > 0, freq_hz, np.nan))
    return 1j * w[None, :] * H


def update_figures(out, folder: Path) -> list[Path]:
    plt = _mpl()
    folder.mkdir(parents=True, exist_ok=True)
    m, meas, res = out.model, out.meas, out.result
    fm, shapes, col, idx = out.measured_modes
    f = meas.freq_hz
    K0, M0 = m.matrices(np.ones(len(m.parameters)))
    K1, M1 = m.matrices(res.factors)
    lam0, phi0 = out.modes0
    lam1, phi1 = out.modes1
    paths = []

    # mobility: the driving point (if measured) and the transfer FRF farthest from it
    c = col
    pick = []
    drive = np.flatnonzero(c.rows == c.ref)
    if drive.size:
        pick.append(int(drive[0]))
    others = [k for k in range(len(c.rows)) if k not in pick]
    if others:
        pick.append(others[len(others) // 2])
        pick.append(others[-1])
    pick = pick[:3]
    rows = c.rows[pick]
    ok = f > 0
    fp = f[ok]
    Y0 = model_mobility(K0, M0, m.loss_factor, rows, c.ref, fp, lam0, phi0)
    Y1 = model_mobility(K1, M1, m.loss_factor, rows, c.ref, fp, lam1, phi1)
    Yx = (1j * 2 * np.pi * fp)[None, :] * c.H[pick][:, ok]
    fig, axes = plt.subplots(len(pick), 1, figsize=(8, 2.8 * len(pick)), sharex=True, squeeze=False)
    for a, k in zip(axes[:, 0], range(len(pick))):
        a.semilogy(fp, np.abs(Yx[k]), color="k", lw=1.6, label="measured")
        a.semilogy(fp, np.abs(Y0[k]), color="tab:red", lw=1.0, ls="--", label="analytical")
        a.semilogy(fp, np.abs(Y1[k]), color="tab:blue", lw=1.0, label="improved")
        pts = res.points_hz
        a.plot(pts, np.interp(pts, fp, np.abs(Yx[k])), "o", ms=3, mfc="none", color="tab:green",
               label="points used")
        a.set_ylabel("|mobility| [m/s/N]")
        a.set_title(f"response {m.sub.label(rows[k])}, excitation {m.sub.label(c.ref)}", fontsize=9)
        a.grid(True, which="both", alpha=0.3)
    axes[0, 0].legend(fontsize=8, ncol=4)
    axes[-1, 0].set_xlabel("frequency [Hz]")
    fig.tight_layout()
    p = folder / "mobility.png"
    save_figure(fig, p, dpi=110, make_parents=False)
    paths.append(p)

    # mode shapes at the measured points; analytical/improved over the whole mesh when it has coordinates
    js = out.json["modes"]
    if shapes.size and js:
        from ..structure.mac import mac
        nshow = min(4, shapes.shape[1])
        mac0 = mac(phi0[c.rows], shapes)
        mac1 = mac(phi1[c.rows], shapes)
        s = m.sub
        w_rows = np.flatnonzero(s.dof_map[:, 1] == 3) if s.dof_map is not None else None
        have_mesh = s.coords is not None and s.node_ids is not None and w_rows is not None and w_rows.size >= 3
        fig, axes = plt.subplots(nshow, 3, figsize=(10, 2.6 * nshow), squeeze=False)
        for j in range(nshow):
            i0, i1 = int(np.argmax(mac0[:, j])), int(np.argmax(mac1[:, j])),
            xm = shapes[:, j] / np.max(np.abs(shapes[:, j]))
            for a, (title, vec, mk) in zip(axes[j], (
                    (f"analytical {np.sqrt(max(lam0[i0], 0)) / 2 / np.pi:.2f} Hz (MAC {mac0[i0, j]:.3f})", phi0[:, i0], None),
                    (f"measured {fm[j]:.2f} Hz", None, xm),
                    (f"improved {np.sqrt(max(lam1[i1], 0)) / 2 / np.pi:.2f} Hz (MAC {mac1[i1, j]:.3f})", phi1[:, i1], None))):
                if vec is not None:
                    v = vec * np.sign(vec[c.rows] @ xm or 1.0)
                    v = v / np.max(np.abs(v[c.rows]))
                if have_mesh:
                    nid = s.dof_map[w_rows, 0]
                    pos = {int(n): k for k, n in enumerate(s.node_ids)}
                    xy = s.coords[[pos[int(n)] for n in nid], :2]
                    mxy = s.coords[[pos[int(n)] for n in s.dof_map[c.rows, 0]], :2]
                    if vec is not None:
                        a.tricontourf(xy[:, 0], xy[:, 1], v[w_rows], levels=21, cmap="RdBu_r", vmin=-1, vmax=1)
                        a.plot(mxy[:, 0], mxy[:, 1], "k.", ms=3)
                    else:
                        a.scatter(mxy[:, 0], mxy[:, 1], c=xm, cmap="RdBu_r", vmin=-1, vmax=1, s=40,
                                  edgecolors="k", linewidths=0.4, clip_on=False)
                    pad = 0.04 * np.ptp(xy, axis=0).max()
                    a.set_xlim(xy[:, 0].min() - pad, xy[:, 0].max() + pad)
                    a.set_ylim(xy[:, 1].min() - pad, xy[:, 1].max() + pad)
                    a.set_aspect("equal")
                    a.set_xticks([])
                    a.set_yticks([])
                else:
                    a.plot(xm if vec is None else v[c.rows], "o-", ms=3)
                    a.axhline(0, color="0.7", lw=0.5)
                    a.set_xlabel("measured point")
                a.set_title(title, fontsize=8)
            axes[j, 0].set_ylabel(f"mode {j + 1}")
        fig.suptitle("mode shapes: analytical / measured (" + out.json["measured_modes_by"] + ") / improved", fontsize=10)
        fig.tight_layout()
        p = folder / "mode_shapes.png"
        save_figure(fig, p, dpi=110, make_parents=False)
        paths.append(p)

    if out.ema is not None:
        from .ema import stabilisation_figure
        paths.append(stabilisation_figure(out.ema, f, c.H, folder / "stabilisation.png"))

    # iteration history
    h = res.history
    fig, a = plt.subplots(figsize=(6, 3.2))
    F = np.array([[1.0] * len(m.parameters)] + [x["factors"] for x in h])
    for k, p in enumerate(m.parameters):
        a.plot(range(len(F)), F[:, k], "o-", ms=3, label=p.name)
    a.set_xlabel("iteration")
    a.set_ylabel("factor")
    a.grid(alpha=0.3)
    a.legend(fontsize=7, ncol=3)
    fig.tight_layout()
    p = folder / "iterations.png"
    save_figure(fig, p, dpi=110, make_parents=False)
    paths.append(p)
    return paths
