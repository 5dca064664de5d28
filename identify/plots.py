"""Figures of a fit: the measured restoring moment against the Eq. 3 model,
as in the paper's Fig. 5, and an overview of all frequencies with the
parameters against frequency.

Measured means f = M - J*theta_ddot (Eq. 2) with each row's own J, at the
conditioned states of the whole record (:func:`identify.conditioning.hinge_data`),
not the cycle averages the fit used; the model is Eq. 3 with the row's
parameters at the same measured states. Files are written atomically.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .conditioning import hinge_data
from .figures import legend_entries, save_figure
from .forcestate import axis_labels
from .hinge import restoring_force

#: The parameters shown against frequency, in panel order.
TREND_PARAMS = ("K1", "K2", "K3", "C1", "Fc", "P")
#: Cycles of each representative segment shown in the time histories.
N_CYCLES = 3


def _pretty_unit(u: str) -> str:
    return u.replace("*", r"$\cdot$").replace("^2", "$^2$")


def freq_label(f: float) -> str:
    """'30' for 29.99997, '12.5' for 12.5: the frequency in file names and titles."""
    return f"{f:.4g}"


class _Segments:
    """States of the record and the measured/model restoring moments of a
    fitted row on its segments."""

    def __init__(self, rec, report):
        self.rec = rec
        self.report = report
        self.hd = hinge_data(rec)
        self.by_index = {s.index: s for s in self.hd.segments if s.kind != "rest"}

    def level(self, seg) -> float:
        """A segment's excitation amplitude: the RMS of the applied moment
        times sqrt(2) (the file's nominal level may be absent or a drive voltage)."""
        m = self.hd.load[seg.slice()]
        return float(np.sqrt(2.0) * np.std(m))

    def representative(self, row, k=3):
        """Lowest, middle and highest level of the row's segments."""
        segs = [self.by_index[i] for i in row.segments if i in self.by_index]
        segs.sort(key=self.level)
        if len(segs) <= k:
            return segs
        pick = sorted({0, len(segs) // 2, len(segs) - 1})
        return [segs[i] for i in pick]

    def states(self, row, seg, sl=None):
        """(t, q, qd, f_measured, f_model) on ``sl`` (default: the whole segment)."""
        sl = sl or seg.slice()
        hd = self.hd
        q = hd.q[sl].copy()
        if not self.report.position_absolute:
            # The fit put each segment's (unknown) mean position at its offset.
            q = q - np.mean(hd.q[seg.slice()]) + row.offsets.get(int(seg.index), 0.0)
        p = row.hinge()
        f = hd.load[sl] - p.J * hd.qdd[sl]
        model = restoring_force(p, q, hd.qd[sl])
        t = self.rec.start_time_s + np.arange(sl.start, sl.stop) / hd.fs
        return t, q, hd.qd[sl], f, model

    def window(self, row, seg, n_cycles=N_CYCLES):
        """The last ``n_cycles`` excitation cycles of the segment (steady state)."""
        f0 = seg.frequency_hz if np.isfinite(seg.frequency_hz) else row.frequency_hz
        n = int(round(n_cycles * self.hd.fs / f0))
        first = max(seg.first, seg.last + 1 - n)
        return slice(first, seg.last + 1)

    def rate_floor(self, seg) -> float:
        """A rate below which the sign is not trustworthy: 4 noise std or 2 %
        of the segment's peak rate."""
        v = self.hd.qd[seg.slice()]
        return max(4.0 * self.hd.noise.get("qd", 0.0), 0.02 * float(np.quantile(np.abs(v), 0.995)))

    def nrmse(self, row, seg) -> float:
        _, _, _, f, model = self.states(row, seg)
        return float(np.sqrt(np.mean((f - model) ** 2)) / max(np.std(f), 1e-300))


def _params_text(row, units) -> str:
    p = row.params
    u = {k: _pretty_unit(v) for k, v in units.items()}
    return (f"$K_1$ = {p['K1']:.1f}, $K_2$ = {p['K2']:.1f}, $K_3$ = {p['K3']:.1f} {u['K1']};  "
            f"$s_1$ = {p['s1']:.4f}, $s_2$ = {p['s2']:.4f} {u['s1']};  "
            f"$C_1$ = {p['C1']:.3g} {u['C1']};  $F_c$ = {p['Fc']:.3g}, $P$ = {p['P']:.3g} {u['P']};  "
            f"J = {p['J']:.3g} {u['J']}")


def _level_text(seg, level, lab):
    return f"segment {seg.index}: amplitude {level:.3g} {lab['f_unit']}"


def _frequency_figure(S: _Segments, row, path: Path) -> Path:
    import matplotlib
    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt
    from matplotlib.ticker import MaxNLocator

    report = S.report
    lab = axis_labels(report.rotational)
    segs = S.representative(row)
    n = max(len(segs), 1)
    fig, axes = plt.subplots(n, 2, figsize=(13.0, 2.9 * n + 1.4), squeeze=False,
                             gridspec_kw=dict(width_ratios=(2.4, 1.0)))
    stick_drawn = False
    for (ax_t, ax_l), seg in zip(axes, segs):
        sl = S.window(row, seg)
        t, q, qd, f, model = S.states(row, seg, sl)
        for a, b in _stuck_spans(qd, S.rate_floor(seg), min_len=3):
            ax_t.axvspan(t[a], t[b], color="0.85", lw=0, zorder=0,
                         label=None if stick_drawn else
                         "rate $\\approx$ 0 (stick: sign of a noisy rate decides Eq. 3)")
            stick_drawn = True
        ax_t.plot(t, f, "-", color="0.2", lw=1.8, zorder=2,
                  label="measured $f = %s - J\\,\\ddot{%s}$" % (lab["load_sym"], lab["theta_sym"]))
        ax_t.plot(t, model, "--", color="tab:red", lw=1.1, zorder=3,
                  label="Eq. 3 with the fitted parameters, at the measured states")
        ax_t.set_ylabel(lab["f"])
        ax_t.grid(True, alpha=0.3)
        ax_t.ticklabel_format(axis="x", useOffset=False)
        ax_t.set_title(f"{_level_text(seg, S.level(seg), lab)};  NRMSE over the segment's samples "
                       f"{100 * S.nrmse(row, seg):.2f} %", fontsize=10, loc="left")
        ax_l.plot(q, f, "-", color="0.2", lw=1.6)
        ax_l.plot(q, model, "--", color="tab:red", lw=1.1)
        ax_l.set_ylabel(lab["f"])
        ax_l.grid(True, alpha=0.3)
        ax_l.ticklabel_format(axis="x", style="plain", useOffset=False)
        ax_l.xaxis.set_major_locator(MaxNLocator(5))
        ax_l.set_title(f"against {lab['theta'].split(' [')[0]}", fontsize=10, loc="left")
    if not segs:
        for ax in axes[0]:
            ax.text(0.5, 0.5, "no segment of this row found in the recording", ha="center",
                    va="center", transform=ax.transAxes)
    axes[-1][0].set_xlabel("time [s]")
    axes[-1][1].set_xlabel(lab["theta"])
    handles, labels = legend_entries(axes[:, 0])
    head = 1.3  # inches above the panels for the titles and the legend
    H = fig.get_figheight()
    fig.suptitle(f"{freq_label(row.frequency_hz)} Hz: measured {lab['f_name']} against the Eq. 3 model",
                 fontsize=12.5, y=1 - 0.1 / H, va="top")
    fig.text(0.5, 1 - 0.55 / H,
             f"last {N_CYCLES} cycles of the lowest, middle and highest level;  fit NRMSE "
             f"{100 * row.nrmse:.2f} % (on the cycle averages away from reversals)",
             ha="center", va="center", fontsize=9.5)
    fig.text(0.5, 1 - 0.82 / H, _params_text(row, report.units), ha="center", va="center",
             fontsize=9, color="0.25")
    fig.legend(handles, labels, loc="center", bbox_to_anchor=(0.5, 1 - 1.15 / H), ncol=3,
               fontsize=8.5, frameon=False)
    fig.subplots_adjust(left=0.065, right=0.985, bottom=0.6 / H, top=1 - (head + 0.25) / H,
                        hspace=0.42, wspace=0.17)
    return save_figure(fig, path)


def _stuck_spans(qd, floor, min_len=3):
    """(first, last) index pairs of runs where |qd| stays below ``floor``."""
    low = np.abs(qd) < floor
    if not low.any():
        return []
    d = np.diff(np.concatenate([[0], low.astype(int), [0]]))
    starts, ends = np.flatnonzero(d == 1), np.flatnonzero(d == -1) - 1
    return [(a, b) for a, b in zip(starts, ends) if b - a + 1 >= min_len]


def _overview_figure(S: _Segments, path: Path) -> Path:
    import matplotlib
    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt
    from matplotlib.ticker import MaxNLocator

    report = S.report
    rows = report.per_frequency
    lab = axis_labels(report.rotational)
    units = report.units
    nf = len(rows)
    per_line = min(max(nf, 1), 4)
    n_loop_rows = int(np.ceil(nf / per_line)) if nf else 1
    fig = plt.figure(figsize=(15.0, 3.4 * n_loop_rows + 6.2))
    outer = fig.add_gridspec(2, 1, height_ratios=(3.4 * n_loop_rows, 6.0), hspace=0.28)
    top = outer[0].subgridspec(n_loop_rows, per_line, wspace=0.28, hspace=0.45)
    colours = plt.get_cmap("viridis")(np.linspace(0.0, 0.85, 3))
    for k, row in enumerate(rows):
        ax = fig.add_subplot(top[k // per_line, k % per_line])
        for seg, col in zip(S.representative(row), colours):
            _, q, _, f, model = S.states(row, seg, S.window(row, seg, n_cycles=1))
            ax.plot(q, f, "-", color=col, lw=2.2, alpha=0.85,
                    label=f"{S.level(seg):.2g} {lab['f_unit']}")
            ax.plot(q, model, "--", color="k", lw=0.8)
        ax.set_title(f"{freq_label(row.frequency_hz)} Hz (NRMSE {100 * row.nrmse:.2f} %)", fontsize=10)
        ax.set_xlabel(lab["theta"], fontsize=9)
        if k % per_line == 0:
            ax.set_ylabel(lab["f"], fontsize=9)
        ax.grid(True, alpha=0.3)
        ax.tick_params(labelsize=8)
        ax.ticklabel_format(axis="x", style="plain", useOffset=False)
        ax.xaxis.set_major_locator(MaxNLocator(5))
        ax.plot([], [], "--", color="k", lw=0.8, label="Eq. 3 fit")
        ax.legend(fontsize=7, loc="lower right", framealpha=0.85, title="measured, amplitude",
                  title_fontsize=7)

    bottom = outer[1].subgridspec(2, 3, wspace=0.3, hspace=0.45)
    fr = np.array([r.frequency_hz for r in rows])
    a = report.all_sine
    for j, name in enumerate(TREND_PARAMS):
        ax = fig.add_subplot(bottom[j // 3, j % 3])
        val = np.array([r.params[name] for r in rows])
        err = np.array([r.stderr.get(name, np.nan) for r in rows], float)
        has_err = np.isfinite(err).any()
        ax.errorbar(fr, val, yerr=np.where(np.isfinite(err), err, 0.0) if has_err else None,
                    fmt="o-", color="tab:blue", ms=5, lw=1.2, capsize=4,
                    label="per frequency" + (" ($\\pm$1 s.e.)" if has_err else ""))
        ax.axhline(a.params[name], color="0.35", ls="--", lw=1.0, label="all sine data")
        se_all = a.stderr.get(name, np.nan)
        if np.isfinite(se_all):
            ax.axhspan(a.params[name] - se_all, a.params[name] + se_all, color="0.5", alpha=0.15)
        ax.set_xlabel("excitation frequency [Hz]", fontsize=9)
        ax.set_title(f"{name} [{_pretty_unit(units[name])}]", fontsize=10)
        ax.grid(True, alpha=0.3)
        ax.tick_params(labelsize=8)
        if len(fr):
            span = max(np.ptp(fr), 0.2 * max(abs(fr).max(), 1.0))
            ax.set_xlim(fr.min() - 0.08 * span, fr.max() + 0.08 * span)
        # At least +-5 % of the values' size: nearly constant parameters
        # should look nearly constant, not fill the panel with noise.
        lo = np.nanmin(np.concatenate([val - np.nan_to_num(err), [a.params[name]]]))
        hi = np.nanmax(np.concatenate([val + np.nan_to_num(err), [a.params[name]]]))
        size = np.nanmax(np.abs(np.concatenate([val, [a.params[name]]])))
        half = max(0.5 * (hi - lo) * 1.15, 0.05 * size)
        if np.isfinite(half) and half > 0:
            mid = 0.5 * (lo + hi)
            ax.set_ylim(mid - half, mid + half)
        if j == 0:
            ax.legend(fontsize=7.5, loc="best", framealpha=0.85)
    fig.suptitle(f"Eq. 3 fit of {Path(str(report.source)).name}: measured (solid) against fitted (dashed) "
                 f"{lab['f_name']}, one cycle per level, and the parameters against frequency",
                 fontsize=12)
    fig.subplots_adjust(left=0.06, right=0.98, top=0.93, bottom=0.06)
    return save_figure(fig, path)


def fit_figures(rec, report, out_dir) -> list[Path]:
    """Write ``fit_<freq>Hz.png`` per excitation frequency of ``report``
    (measured against fitted restoring moment over the last cycles of the
    lowest, middle and highest level, in time and against rotation) and
    ``fit_overview.png`` (loops of all frequencies and K1, K2, K3, C1, Fc, P
    against frequency with their standard errors). Returns the paths."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    S = _Segments(rec, report)
    paths, used = [], set()
    for row in report.per_frequency:
        name = f"fit_{freq_label(row.frequency_hz)}Hz"
        stem, k = name, 2
        while name in used:
            name, k = f"{stem}_{k}", k + 1
        used.add(name)
        paths.append(_frequency_figure(S, row, out / f"{name}.png"))
    paths.append(_overview_figure(S, out / "fit_overview.png"))
    return paths
