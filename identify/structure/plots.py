"""Figures of ``identify synth``: mode shapes (w) over the meshes, MAC image."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..figures import save_figure


def _w_at_nodes(sub, u):
    """Transverse displacement (component 3, else the largest translation) per node."""
    w = np.zeros(len(sub.node_ids))
    if sub.dof_map is None:
        return None
    pos = {int(n): i for i, n in enumerate(sub.node_ids)}
    comp = 3 if np.any(sub.dof_map[:, 1] == 3) else int(sub.dof_map[0, 1])
    for r in np.flatnonzero(sub.dof_map[:, 1] == comp):
        w[pos[int(sub.dof_map[r, 0])]] = u[r]
    return w


def mode_shapes_figure(coupled, shapes: dict, freqs_hz, path: Path, n_modes=6):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.collections import PolyCollection
    subs = {k: r.sub for k, r in coupled.reduced.items()}
    drawable = {k: s for k, s in subs.items() if s.coords is not None and s.elements and s.dof_map is not None}
    if not drawable:
        return None
    k0 = coupled.n_rigid
    idx = list(range(k0, min(k0 + n_modes, len(freqs_hz))))
    ncol = 3
    nrow = int(np.ceil(len(idx) / ncol))
    fig, axes = plt.subplots(nrow, ncol, figsize=(3.6 * ncol, 4.0 * nrow), squeeze=False, layout="constrained")
    for ax, m in zip(axes.flat, idx):
        ws = {k: _w_at_nodes(s, shapes[k][:, m]) for k, s in drawable.items()}
        scale = max(np.abs(w).max() for w in ws.values()) or 1.0
        polys, vals = [], []
        for k, s in drawable.items():
            pos = {int(n): i for i, n in enumerate(s.node_ids)}
            for e in s.elements:
                ii = [pos[int(n)] for n in e]
                polys.append(s.coords[ii, :2])
                vals.append(np.mean(ws[k][ii]) / scale)
        pc = PolyCollection(polys, array=np.array(vals), cmap="RdBu_r", edgecolors="k", linewidths=0.3)
        pc.set_clim(-1, 1)
        ax.add_collection(pc)
        ax.autoscale_view()
        ax.set_aspect("equal")
        ax.set_title(f"mode {m + 1}: {freqs_hz[m]:.2f} Hz")
        ax.set_xlabel("x [m]")
        ax.set_ylabel("y [m]")
    for ax in list(axes.flat)[len(idx):]:
        ax.axis("off")
    fig.colorbar(pc, ax=axes, shrink=0.6, label="w / max|w| (element mean)")
    fig.suptitle("Coupled mode shapes, recovered by Eq. 26")
    return save_figure(fig, path, dpi=110, make_parents=False)


def mac_figure(M: np.ndarray, path: Path, xlabel="Craig–Bampton mode", ylabel="full-model mode"):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=(5.6, 4.8))
    im = ax.imshow(M, vmin=0, vmax=1, cmap="viridis", origin="upper")
    n, m = M.shape
    ax.set_xticks(range(m), [str(i + 1) for i in range(m)])
    ax.set_yticks(range(n), [str(i + 1) for i in range(n)])
    for i in range(n):
        for j in range(m):
            if M[i, j] >= 0.05:
                ax.text(j, i, f"{M[i, j]:.2f}", ha="center", va="center", fontsize=7,
                        color="k" if M[i, j] > 0.6 else "w")
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.set_title("MAC over all physical DOF")
    fig.colorbar(im, ax=ax)
    fig.tight_layout()
    return save_figure(fig, path, dpi=110, make_parents=False)
