"""Figures of the force-state map: the map itself (the paper's Fig. 4), its
stiffness and its damping section. Saved through :func:`identify.figures.save_figure`."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..figures import save_figure
from .analysis import DampingSection, ForceStateMap, ForceStateSamples, StiffnessSection


def axis_labels(rotational: bool) -> dict:
    """Axis labels (mathtext) with units for figures."""
    if rotational:
        return {"theta": r"rotation $\theta$ [rad]", "theta_dot": r"rate $\dot\theta$ [rad/s]",
                "f": r"restoring moment $f$ [N$\cdot$m]", "theta_sym": r"\theta",
                "f_unit": r"N$\cdot$m", "theta_unit": "rad", "theta_dot_unit": "rad/s",
                "f_name": "restoring moment", "load_sym": "M"}
    return {"theta": r"tip displacement $x$ [m]", "theta_dot": r"tip velocity $\dot x$ [m/s]",
            "f": r"restoring force $f$ [N]", "theta_sym": "x", "f_unit": "N",
            "theta_unit": "m", "theta_dot_unit": "m/s", "f_name": "restoring force",
            "load_sym": "F"}


def _thin(n, max_points, seed=0):
    if n <= max_points:
        return np.arange(n)
    rng = np.random.default_rng(seed)
    return np.sort(rng.choice(n, max_points, replace=False))


def _title_suffix(s: ForceStateSamples):
    if s.frequency_filter is not None:
        return f"{s.frequency_filter:g} Hz"
    fr = sorted(g for g in set(np.unique(s.group).tolist()) if g > 0)
    other = bool(np.any(s.group <= 0))
    if len(fr) == 1 and not other:
        return f"{fr[0]:.3g} Hz"
    if fr:
        return ("all segments (" + ", ".join(f"{f:.3g}" for f in fr) + " Hz"
                + (" and others" if other else "") + ")")
    return "all segments"


def _position_note(s: ForceStateSamples) -> str:
    if s.data.position_absolute:
        return ""
    return "\nno position channel: position integrated, each segment's mean position unknown (set to 0)"


def _j_text(s: ForceStateSamples):
    u = s.units["J"].replace("*", r"$\cdot$").replace("^2", "$^2$")
    how = "estimated" if s.fit.J_estimated else "given"
    return f"J = {s.J:.4g} {u} ({how})"


def plot_map(s: ForceStateSamples, grid: ForceStateMap, path: Path) -> Path:
    """Left: the gridded map as a surface (Fig. 4) with thinned measured
    samples; right: the measured bin means seen from above, so the orbits
    that carry the data and the friction step at zero rate are plain."""
    import matplotlib
    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt
    from matplotlib import cm

    lab = axis_labels(s.rotational)
    fig = plt.figure(figsize=(15.0, 6.8))
    gs = fig.add_gridspec(1, 2, width_ratios=(1.25, 1.0))
    ax = fig.add_subplot(gs[0, 0], projection="3d")
    T, V = np.meshgrid(grid.theta, grid.theta_dot, indexing="ij")
    finite = np.isfinite(grid.f_filled)
    vmin, vmax = ((np.nanmin(grid.f_filled), np.nanmax(grid.f_filled)) if finite.any()
                  else (-1.0, 1.0))
    Z = np.ma.masked_invalid(grid.f_filled)
    ax.plot_surface(T, V, Z, cmap=cm.viridis, vmin=vmin, vmax=vmax, rstride=1, cstride=1,
                    linewidth=0.1, edgecolor=(0, 0, 0, 0.2), antialiased=True, alpha=0.9)
    idx = _thin(len(s.q), 2500, seed=1)
    ax.scatter(s.q[idx], s.qd[idx], s.f[idx], s=1.2, c="k", alpha=0.5, depthshade=False,
               label="measured samples (thinned)")
    ax.set_xlabel(lab["theta"], labelpad=12)
    ax.set_ylabel(lab["theta_dot"], labelpad=8)
    ax.set_zlabel(lab["f"], labelpad=6)
    ax.ticklabel_format(axis="x", style="plain", useOffset=False)
    ax.view_init(elev=30, azim=-40)
    ax.set_box_aspect((1.2, 1.0, 0.85), zoom=1.08)
    ax.set_title("surface: bin means, empty bins interpolated inside the measured hull",
                 fontsize=9)
    ax.legend(loc="upper left", fontsize=8, markerscale=6, frameon=False)

    ax2 = fig.add_subplot(gs[0, 1])
    mesh = ax2.pcolormesh(grid.theta_edges, grid.theta_dot_edges, np.ma.masked_invalid(grid.f_mean).T,
                          cmap=cm.viridis, vmin=vmin, vmax=vmax, shading="flat")
    ax2.axhline(0, color="k", lw=0.6, alpha=0.6)
    ax2.set_xlabel(lab["theta"])
    ax2.set_ylabel(lab["theta_dot"])
    ax2.set_title(f"measured bin means ({grid.shape[0]} x {grid.shape[1]} bins; "
                  f"{int((grid.count > 0).sum())} occupied, white = no data)", fontsize=9)
    ax2.grid(True, alpha=0.25)
    cb = fig.colorbar(mesh, ax=ax2, pad=0.02)
    cb.set_label(lab["f"])
    fig.suptitle(f"Force-state map, {_title_suffix(s)}: {lab['f_name']} "
                 f"f = {lab['load_sym']} $-$ J$\\,\\ddot{{{lab['theta_sym']}}}$, {_j_text(s)}"
                 + _position_note(s), fontsize=12)
    fig.subplots_adjust(left=0.0, right=0.96, top=0.9, bottom=0.09, wspace=0.22)
    return save_figure(fig, path)


def plot_stiffness(s: ForceStateSamples, sec: StiffnessSection, path: Path) -> Path:
    import matplotlib
    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    lab = axis_labels(s.rotational)
    sym = lab["theta_sym"]
    fig, (ax, axd) = plt.subplots(2, 1, figsize=(9.0, 7.2), sharex=True,
                                  gridspec_kw=dict(height_ratios=(3.2, 1.0), hspace=0.06))
    _scatter_groups(ax, s.q, sec.y,
                    ((sec.transition, "0.72", "within the reversal guard (friction in transition)"),
                     (sec.positive, "tab:red", r"$\dot{%s} > 0$" % sym),
                     (sec.negative, "tab:blue", r"$\dot{%s} < 0$" % sym)), seed=2)
    for fm, colour, sign in ((sec.f_pos, "darkred", "+"), (sec.f_neg, "navy", "-")):
        # NaN bins break the line: no branch is drawn across theta without data.
        ax.plot(sec.theta_bins, fm, "o-", color=colour, ms=3.5, lw=1.3, zorder=3,
                label=f"branch mean ({sign})")
    qq = np.linspace(s.fit.knots[0], s.fit.knots[-1], 400)
    gq = s.fit.elastic(qq)
    # Only where the fit had data: beyond, the curve is the penalty's guess.
    iv = np.clip(np.searchsorted(s.fit.knots, qq, side="right") - 1, 0, len(s.fit.counts) - 1)
    gq[s.fit.counts[iv] < 5] = np.nan
    ax.plot(qq, gq, "k-", lw=1.0, alpha=0.75, zorder=2.5,
            label="elastic curve g (model-free fit of all data)")
    ax.set_ylabel(f"{lab['f']}\nless viscous part $C\\,\\dot{{{sym}}}$")
    ax.grid(True, alpha=0.3)
    d = sec.branch_difference()
    axd.plot(sec.theta_bins, d, "o", color="purple", ms=4,
             label="per bin: offset of (+) from g $-$ offset of (-)")
    if np.isfinite(sec.gap):
        axd.axhline(sec.gap, color="k", ls="--", lw=1.0, label=f"2$F_c$ = {sec.gap:.3g} (fit)")
    axd.axhline(0, color="k", lw=0.5, alpha=0.5)
    fin = d[np.isfinite(d)]
    top = max([0.0] + list(fin) + ([sec.gap] if np.isfinite(sec.gap) else []))
    bot = min([0.0] + list(fin))
    pad = 0.15 * max(top - bot, 1e-12)
    axd.set_ylim(bot - pad, top + pad)
    axd.set_ylabel(f"branch gap\n[{lab['f_unit']}]")
    axd.set_xlabel(lab["theta"])
    axd.grid(True, alpha=0.3)
    axd.legend(loc="lower center", fontsize=8, framealpha=0.9, ncol=2)
    axd.ticklabel_format(axis="x", style="plain", useOffset=False)
    ax.set_title(f"Stiffness section, {_title_suffix(s)}: "
                 f"$|\\dot{{{sym}}}|$ $\\leq$ {100 * sec.rel_band:.0f} % of each segment's peak rate"
                 + _position_note(s), fontsize=11 if s.data.position_absolute else 9)
    if np.isfinite(sec.gap):
        unit_c = lab["f_unit"] + r"$\cdot$s/" + lab["theta_unit"]
        txt = (f"branch gap at equal ${sym}$: 2$F_c$ = {sec.gap:.3g} $\\pm$ {sec.gap_stderr:.2g} "
               f"{lab['f_unit']}  ($F_c$ = {sec.gap / 2:.3g} {lab['f_unit']})\n"
               f"viscous part removed: C = {_c_text(sec.viscous)} {unit_c}\n{_j_text(s)}")
        ax.text(0.98, 0.03, txt, transform=ax.transAxes, ha="right", va="bottom", fontsize=9,
                bbox=dict(boxstyle="round", fc="white", ec="0.7", alpha=0.9))
    else:
        ax.text(0.98, 0.03, "the two branches share no position: no friction offset measured",
                transform=ax.transAxes, ha="right", va="bottom", fontsize=9)
    ax.legend(loc="upper left", fontsize=8, markerscale=2, framealpha=0.9)
    fig.subplots_adjust(left=0.12, right=0.97, top=0.94, bottom=0.08)
    return save_figure(fig, path)


def _c_text(damping: dict) -> str:
    """'0.13' for one frequency, '0.21 (5 Hz), 0.13 (15 Hz), ...' for several."""
    items = sorted(damping.items())
    if len(items) == 1:
        return f"{items[0][1]:.3g}"
    return ", ".join(f"{C:.3g} ({g:.3g} Hz)" if g > 0 else f"{C:.3g} (other)" for g, C in items)


def _scatter_groups(ax, x, y, groups, seed, size=4):
    for m, colour, name in groups:
        idx = np.flatnonzero(m)
        if len(idx) == 0:
            continue
        idx = idx[_thin(len(idx), 4000, seed=seed)]
        grey = colour.replace(".", "").isdigit()
        ax.scatter(x[idx], y[idx], s=size, c=colour, alpha=0.45 if grey else 0.5, linewidths=0,
                   label=name, zorder=1 if grey else 2)


def plot_damping(s: ForceStateSamples, sec: DampingSection, path: Path) -> Path:
    import matplotlib
    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    lab = axis_labels(s.rotational)
    sym = lab["theta_sym"]
    unit_c = lab["f_unit"] + r"$\cdot$s/" + lab["theta_unit"]
    fig, ax = plt.subplots(figsize=(9.0, 5.8))
    vmax = np.max(np.abs(s.qd[sec.in_band])) if sec.in_band.any() else 1.0
    v_pos = np.linspace(0, vmax, 50)
    if sec.per_group:
        # One colour per excitation frequency: C falls with frequency.
        _scatter_groups(ax, s.qd, sec.y, ((sec.transition, "0.72", "within the reversal guard"),),
                        seed=3, size=5)
        colours = plt.get_cmap("viridis")(np.linspace(0.0, 0.85, len(sec.per_group)))
        lines = []
        for (g, fit), col in zip(sorted(sec.per_group.items()), colours):
            m = (sec.positive | sec.negative) & (s.group == g)
            idx = np.flatnonzero(m)
            idx = idx[_thin(len(idx), 1500, seed=4)]
            name = f"{g:.3g} Hz" if g > 0 else "other segments"
            ax.scatter(s.qd[idx], sec.y[idx], s=5, color=col, alpha=0.5, linewidths=0, zorder=2)
            vm = np.max(np.abs(s.qd[m]))
            for sign in (1.0, -1.0):
                v = np.linspace(0, sign * vm, 30)
                ax.plot(v, fit.intercept + fit.slope * v + 0.5 * fit.jump * sign, "-", color=col,
                        lw=1.6, zorder=3)
            ax.plot([], [], "o-", color=col, ms=2.5, label=name)
            lines.append(f"{name}: $C_1$ = {fit.slope:.3g} $\\pm$ {fit.slope_stderr:.1g}, "
                         f"2$F_c$ = {fit.jump:.3g}")
        txt = (f"line pair per frequency (slope $C_1$ [{unit_c}], jump 2$F_c$ [{lab['f_unit']}]):\n"
               + "\n".join(lines))
    else:
        _scatter_groups(ax, s.qd, sec.y, ((sec.transition, "0.72", "within the reversal guard"),
                                          (sec.positive, "tab:red", r"$\dot{%s} > 0$" % sym),
                                          (sec.negative, "tab:blue", r"$\dot{%s} < 0$" % sym)),
                        seed=3, size=5)
        txt = ""
        fit = sec.pooled
        if fit is not None:
            for sign, colour in ((1, "darkred"), (-1, "navy")):
                v = sign * v_pos
                ax.plot(v, fit.intercept + fit.slope * v + 0.5 * fit.jump * sign, "-",
                        color=colour, lw=1.5, zorder=3, label="line fits" if sign > 0 else None)
            unit_k = lab["f_unit"] + "/" + lab["theta_unit"]
            txt = (f"line fit, common slope and a jump at zero rate:\n"
                   f"slope $C_1$ = {fit.slope:.3g} $\\pm$ {fit.slope_stderr:.2g} {unit_c}\n"
                   f"jump 2$F_c$ = {fit.jump:.3g} $\\pm$ {fit.jump_stderr:.2g} {lab['f_unit']}\n"
                   f"local stiffness removed: {fit.local_stiffness:.3g} {unit_k}")
    if txt:
        ax.text(0.98, 0.03, txt, transform=ax.transAxes, ha="right", va="bottom", fontsize=8.5,
                bbox=dict(boxstyle="round", fc="white", ec="0.7", alpha=0.9))
    if sec.pooled is not None:
        ax.set_ylabel(f"{lab['f']}\nmoved to ${sym}_c$ with the local stiffness")
    else:
        ax.set_ylabel(lab["f"])
    ax.axvline(0, color="k", lw=0.6, alpha=0.5)
    ax.set_xlabel(lab["theta_dot"])
    ax.grid(True, alpha=0.3)
    where = ("middle of the free-play gap" if sec.gap is not None else "median position")
    ax.set_title(f"Damping section, {_title_suffix(s)}\n"
                 f"$|{sym} - {sym}_c|$ $\\leq$ {sec.half_width:.2g} {lab['theta_unit']} around "
                 f"${sym}_c$ = {sec.theta_c:.3g} {lab['theta_unit']} ({where})" + _position_note(s),
                 fontsize=10.5 if s.data.position_absolute else 9)
    ax.legend(loc="upper left", fontsize=8, markerscale=2, framealpha=0.9)
    fig.tight_layout()
    return save_figure(fig, path)
