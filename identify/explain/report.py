"""The report of ``identify explain --report DIR``: four figures and a short
Markdown summary that carry the argument "the baseline misfits here, this
named physics removes it, and it does so on held-out data".

* ``residual_map.png``: the in-sample residual restoring moment (load minus
  the model's prediction, at the samples the search compares) binned over
  the state plane (position, rate): baseline, final model and their
  difference (what the finding explains) on one symmetric colour scale; below,
  its mean against position and against rate, before and after.
* ``residual_time.png``: the held-out RMS residual of every statistical unit
  (sine segment, or block of a raw stretch) before and after, in recording
  time order labelled with segment index, frequency and time (drift), and
  against excitation frequency (frequency dependence).
* ``residual_spectrum.png``: harmonic amplitudes of the residual over each
  whole averaged cycle (the model evaluated on every sample of the piece,
  the samples the search sets aside then zeroed: they hold the stick phase,
  which dominates otherwise), against harmonic number and against
  frequency k*f0; a Welch PSD of the same for raw stretches.
* ``response.png``: the recorded moment of two or three representative
  segments simulated through the baseline and through the final model,
  against the recorded rotation (or acceleration when there is no position
  channel), with the error averaged over the steady cycles.
* ``summary.md``: verdict, findings table, decision rule, baseline, final
  model, the figures by relative link.

With no finding the figures show the baseline alone (before = after); a
model without inertia, or a recording without the channels, gets a response
figure that says why it cannot be simulated.

Every file is written under a temporary name and renamed.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np

from .. import catalogue as cat
from ..atomic import write_text_atomic as _write_text
from ..conditioning import hinge_channels
from ..figures import legend_entries, save_figure
from ..forcestate import axis_labels
from ..simulate import simulate_hinge
from . import search as ex
from .output import fmt_param, param_units, params_text, physics_name, where_text
from .response import to_simulation

#: Highest harmonic shown for the averaged cycles.
N_HARMONICS = 12
#: Cycles of each representative sine segment shown in the response figure.
RESPONSE_CYCLES = 3
#: Window shown for a raw (non-sine) stretch in the response figure [s].
RAW_WINDOW_S = 0.3
#: Longest stretch simulated for the response figure [s] (its end is kept).
MAX_SIM_S = 20.0

C_BEFORE = "tab:orange"
C_AFTER = "tab:blue"


def _plt():
    import matplotlib
    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt
    return plt


# --------------------------------------------------------------------------
# Residuals of a model: at the kept samples, held out, and over full pieces
# --------------------------------------------------------------------------

class _Models:
    """Residuals of the baseline and the final model on the prepared data."""

    def __init__(self, result: ex.Result):
        self.result = result
        self.pr = pr = result.prepared
        self.base = result.baseline
        self.final = result.final
        self.found = bool(result.steps)
        self.r = {}
        self.h = {}
        self.um = {}
        self.full = {}
        for key, m in (("before", self.base), ("after", self.final)):
            # The drift column is built from the model's own elastic law.
            ex._update_context(pr, m)
            self.r[key] = ex.residual(pr, m)
            self.h[key] = ex.heldout_residuals(pr, m)
            self.um[key] = ex.unit_mse(pr, self.h[key])
            self.full[key] = self._full_residuals(m)
        ex._update_context(pr, self.final)
        self.units = self._unit_table()

    def series(self):
        """(key, colour, label) of what the figures compare: baseline and
        final, or the baseline alone when nothing was added."""
        if self.found:
            return [("before", C_BEFORE, "baseline"), ("after", C_AFTER, "final")]
        return [("before", C_BEFORE, "baseline (= final: no finding)")]

    # Full pieces ------------------------------------------------------------

    def _delay_model(self, term):
        """The model a sensor_delay column was built with: the one before it
        was accepted (explain.delay_column)."""
        for trial, before, _ in self.result.steps:
            if trial.term == term:
                return trial.built_on if trial.built_on is not None else before
        return None

    def _piece_predictions(self, pr, model, delay_full=None):
        """The model's prediction on every sample of every piece."""
        out = []
        for k, p in enumerate(pr.ctx.pieces):
            full = replace(p, keep=np.ones(len(p.q), bool))
            pred = np.zeros(len(p.q))
            for t in model.terms:
                if delay_full is not None and t in delay_full:
                    cols = {"delay_s": delay_full[t][k]}
                else:
                    cols = cat.piece_columns(t, pr.ctx, k, full, model.nl.get(t))
                for name, c in cols.items():
                    pred = pred + model.coef.get(name, 0.0) * c
            out.append(pred)
        return out

    def _delay_full(self, model):
        """sensor_delay columns on every sample, built as explain builds them
        at the kept ones: the change of the earlier model's misfit when the
        channel is advanced, through the whole pipeline."""
        pr = self.pr
        out = {}
        for t in model.terms:
            if not t.startswith("sensor_delay:") or t not in pr.ctx.delay_cols:
                continue
            m0 = self._delay_model(t)
            if m0 is None:
                continue
            shifted = ex._shifted_pieces(pr, t.split(":", 1)[1])
            ctx2 = replace(pr.ctx, pieces=shifted, cache={}, delay_cols={})
            pr2 = replace(pr, ctx=ctx2, y=ctx2.stack("load"))
            ex._update_context(pr2, m0)
            r1 = [p.load - f for p, f in zip(shifted, self._piece_predictions(pr2, m0))]
            ex._update_context(pr, m0)
            r0 = [p.load - f for p, f in zip(pr.ctx.pieces, self._piece_predictions(pr, m0))]
            dt = ex.DELAY_STEP_SAMPLES / pr.rec.sample_rate_hz
            out[t] = [-(a - b) / dt for a, b in zip(r1, r0)]
        return out

    def _full_residuals(self, model):
        pr = self.pr
        delay = self._delay_full(model)
        ex._update_context(pr, model)
        pred = self._piece_predictions(pr, model, delay)
        return [p.load - f for p, f in zip(pr.ctx.pieces, pred)]

    # Units ------------------------------------------------------------------

    def _unit_table(self):
        """Per statistical unit: its piece, mid time [s], segment, frequency
        and excitation amplitude."""
        pr = self.pr
        rows = []
        tk = []
        pk = []
        for k, p in enumerate(pr.ctx.pieces):
            idx = np.flatnonzero(p.keep)
            if p.periodic:
                tk.append(np.full(len(idx), p.time_s))
            else:
                start_s = p.time_s - len(p.q) / (2 * p.rate_hz)
                tk.append(start_s + idx / p.rate_hz)
            pk.append(np.full(len(idx), k))
        tk = np.concatenate(tk)
        pk = np.concatenate(pk)
        for u in range(pr.n_units):
            sel = pr.unit == u
            if not sel.any():
                rows.append(None)
                continue
            k = int(pk[sel][0])
            p = pr.ctx.pieces[k]
            seg = pr.segments[k] if k < len(pr.segments) else None
            f = float(seg.frequency_hz) if seg is not None and p.periodic else float("nan")
            rows.append(dict(piece=k, t=float(np.mean(tk[sel])), seg=seg, f=f, periodic=p.periodic,
                             level=_amplitude(p)))
        return rows


def _amplitude(p) -> float:
    """Excitation amplitude of a piece: the fundamental of an averaged
    cycle, sqrt(2) times the RMS of a raw stretch."""
    if p.periodic:
        return float(2 * np.abs(np.fft.rfft(p.load)[1]) / len(p.load))
    return float(np.sqrt(2.0) * np.std(p.load))


# --------------------------------------------------------------------------
# Labels
# --------------------------------------------------------------------------

def _term_label(term: str) -> str:
    """Catalogue name, with the channel of a sensor delay."""
    if term.startswith("sensor_delay:"):
        return f"sensor_delay ({term.split(':', 1)[1]})"
    return physics_name(term)


def _rms(x):
    return float(np.sqrt(np.mean(np.asarray(x) ** 2))) if len(x) else float("nan")


# --------------------------------------------------------------------------
# 1. The residual force-state map
# --------------------------------------------------------------------------

def _binned(x, r, n_bins=30, min_count=5):
    lo, hi = np.quantile(x, [0.005, 0.995])
    if not hi > lo:
        return np.array([]), np.array([])
    edges = np.linspace(lo, hi, n_bins + 1)
    k = np.clip(np.searchsorted(edges, x, side="right") - 1, 0, n_bins - 1)
    inside = (x >= lo) & (x <= hi)
    cnt = np.bincount(k[inside], minlength=n_bins)
    s = np.bincount(k[inside], r[inside], minlength=n_bins)
    ok = cnt >= min_count
    c = (edges[:-1] + edges[1:]) / 2
    return c[ok], s[ok] / cnt[ok]


def _grid_edges(x, n):
    lo, hi = np.quantile(x, [0.002, 0.998])
    if not hi > lo:
        lo, hi = lo - 1.0, hi + 1.0
    pad = 0.02 * (hi - lo)
    return np.linspace(lo - pad, hi + pad, n + 1)


def _grid_mean(x, y, r, ex_, ey, min_count=2):
    """Mean of r in the (x, y) bins; NaN where fewer than min_count samples."""
    i = np.searchsorted(ex_, x, side="right") - 1
    j = np.searchsorted(ey, y, side="right") - 1
    nx, ny = len(ex_) - 1, len(ey) - 1
    ok = (i >= 0) & (i < nx) & (j >= 0) & (j < ny)
    flat = i[ok] * ny + j[ok]
    cnt = np.bincount(flat, minlength=nx * ny)
    s = np.bincount(flat, r[ok], minlength=nx * ny)
    with np.errstate(invalid="ignore", divide="ignore"):
        m = np.where(cnt >= min_count, s / cnt, np.nan)
    return m.reshape(nx, ny)


def _position_scale(rotational):
    """Positions are shown in mrad (or mm): their values read without an offset."""
    return 1e3, ("mrad" if rotational else "mm")


def plot_residual_map(M: _Models, path: Path) -> Path:
    plt = _plt()
    pr = M.pr
    rot = pr.ctx.rotational
    lab = axis_labels(rot)
    qs, qu = _position_scale(rot)
    qname = "rotation $\\theta$" if rot else "tip displacement $x$"
    qlab = f"{qname} [{qu}]"
    q, qd = qs * pr.ctx.stack("q"), pr.ctx.stack("qd")
    r0, r1 = M.r["before"], M.r["after"]
    ex_, ey = _grid_edges(q, 40), _grid_edges(qd, 32)
    g0 = _grid_mean(q, qd, r0, ex_, ey)
    g1 = _grid_mean(q, qd, r1, ex_, ey)
    fin = np.isfinite(g0)
    vlim = float(np.quantile(np.abs(g0[fin]), 0.98)) if fin.any() else 1.0
    vlim = max(vlim, 1e-300)

    fig = plt.figure(figsize=(16.0, 10.0))
    gs = fig.add_gridspec(2, 4, width_ratios=(1, 1, 1, 0.045), height_ratios=(1.15, 1.0),
                          hspace=0.42, wspace=0.16)
    axes = [fig.add_subplot(gs[0, 0])]
    axes += [fig.add_subplot(gs[0, c], sharex=axes[0], sharey=axes[0]) for c in (1, 2)]
    cax = fig.add_subplot(gs[0, 3])
    added = ", ".join(_term_label(t.term) for t, _, _ in M.result.steps)
    panels = [(g0, f"before: baseline\nRMS residual {_rms(r0):.3g} {lab['f_unit']}"),
              (g1, (f"after: baseline + {added}" if M.found else "after: nothing added (= baseline)")
               + f"\nRMS residual {_rms(r1):.3g} {lab['f_unit']}"),
              (g0 - g1, "before $-$ after: the misfit the finding explains"
               if M.found else "before $-$ after: zero (no finding)")]
    mesh = None
    for ax, (g, title) in zip(axes, panels):
        mesh = ax.pcolormesh(ex_, ey, np.ma.masked_invalid(g).T, cmap="RdBu_r", vmin=-vlim, vmax=vlim,
                             shading="flat")
        ax.axhline(0, color="k", lw=0.5, alpha=0.5)
        ax.set_xlabel(qlab)
        ax.set_facecolor("0.93")
        ax.grid(True, alpha=0.25)
        ax.set_title(title, fontsize=9.5)
    if not M.found:
        axes[2].text(0.5, 0.5, "no term was added:\nbefore = after", ha="center", va="center",
                     fontsize=11, transform=axes[2].transAxes,
                     bbox=dict(facecolor="white", edgecolor="0.6"))
    if "freeplay" in M.final.nl:
        for s in M.final.nl["freeplay"]:
            for ax in axes:
                ax.axvline(qs * s, color="0.25", ls=":", lw=1.0)
    axes[0].set_ylabel(lab["theta_dot"])
    for ax in axes[1:]:
        plt.setp(ax.get_yticklabels(), visible=False)
    cb = fig.colorbar(mesh, cax=cax, extend="both")
    cb.set_label(f"mean residual {lab['f_name']} in the bin [{lab['f_unit']}]")

    bottom = fig.add_gridspec(2, 2, height_ratios=(1.15, 1.0), hspace=0.42, wspace=0.22,
                              left=0.06, right=0.94)
    for col, (x, xl) in enumerate(((q, qlab), (qd, lab["theta_dot"]))):
        ax = fig.add_subplot(bottom[1, col])
        for key, colour, name in M.series():
            c, m = _binned(x, M.r[key])
            ax.plot(c, m, "o-" if key == "before" else "s-", color=colour, ms=3.5, lw=1.3, label=name)
        ax.axhline(0, color="k", lw=0.6)
        ax.set_xlabel(xl)
        ax.set_ylabel(f"mean residual [{lab['f_unit']}]")
        ax.grid(True, alpha=0.3)
        ax.set_title(f"mean residual against {xl.split(' [')[0]} "
                     f"(over all {'rates' if col == 0 else 'positions'})",
                     fontsize=9.5)
        ax.legend(fontsize=8.5, loc="best")
    fig.suptitle(f"Where the model misfits: residual {lab['f_name']} "
                 f"({lab['load_sym']} minus the model's prediction) over the state plane",
                 fontsize=13, y=0.985)
    note = ("in-sample residual at the samples the search compares (averaged cycles, away from velocity "
            "reversals and sticking); bin means, grey = no data; one colour scale, clipped at the 98th "
            "percentile of the baseline's")
    if "freeplay" in M.final.nl:
        note += "; dotted: free-play gap $s_1$, $s_2$"
    fig.text(0.5, 0.94, note, ha="center", fontsize=9, color="0.25")
    fig.subplots_adjust(left=0.06, right=0.94, top=0.87, bottom=0.065)
    return save_figure(fig, path)


# --------------------------------------------------------------------------
# 2. Residual against time and segment
# --------------------------------------------------------------------------

def _group_frequencies(f, rel=0.01):
    """Each frequency replaced by the mean of those within ``rel`` of it
    (one nominal frequency measured a little differently per segment)."""
    f = np.asarray(f, float).copy()
    fin = np.flatnonzero(np.isfinite(f))
    order = fin[np.argsort(f[fin])]
    group = []
    for i in order:
        if group and f[i] > f[group[0]] * (1 + rel):
            f[group] = np.mean(f[group])
            group = []
        group.append(i)
    if group:
        f[group] = np.mean(f[group])
    return f


def plot_residual_time(M: _Models, path: Path) -> Path:
    plt = _plt()
    pr = M.pr
    lab = axis_labels(pr.ctx.rotational)
    rows = [(u, row) for u, row in enumerate(M.units) if row is not None]
    rows.sort(key=lambda x: x[1]["t"])
    b = np.sqrt(np.array([M.um["before"][u] for u, _ in rows]))
    a = np.sqrt(np.array([M.um["after"][u] for u, _ in rows]))
    freqs = _group_frequencies(np.array([row["f"] for _, row in rows]))
    by_freq = len(np.unique(freqs[np.isfinite(freqs)])) >= 2

    n_ax = 2 if by_freq else 1
    fig, axes = plt.subplots(n_ax, 1, figsize=(13.5, 4.6 * n_ax + 1.2), squeeze=False)
    ax = axes[0, 0]
    x = np.arange(len(rows))
    ser = M.series()
    w = 0.8 / len(ser)
    vals = {"before": b, "after": a}
    for i, (key, colour, name) in enumerate(ser):
        ax.bar(x + (i - (len(ser) - 1) / 2) * w, vals[key], w, color=colour, label=name)
    ymax = float(max(np.max(b), np.max(a))) if len(b) else 1.0
    labels = []
    for (u, row), xi in zip(rows, x):
        seg = row["seg"]
        if row["periodic"] and np.isfinite(row["f"]):
            labels.append(f"#{seg.index}  {row['f']:.3g} Hz\n{row['t']:.0f} s")
        else:
            kind = f"#{seg.index} {seg.kind}" if seg is not None else "record"
            labels.append(f"{kind}\n{row['t']:.1f} s")
    step = max(1, int(np.ceil(len(rows) / 40)))
    ax.set_xticks(x[::step])
    ax.set_xticklabels(labels[::step], fontsize=7.5 if len(rows) > 16 else 8.5,
                       rotation=90 if len(rows) > 16 else 0)
    ax.set_xlim(-0.7, len(rows) - 0.3)
    ax.set_ylim(0, 1.12 * ymax)
    ax.set_ylabel(f"held-out RMS residual [{lab['f_unit']}]")
    ax.set_xlabel("statistical unit in recording time order (sine segment: #index, excitation "
                  "frequency, mid time; raw stretch: block mid time)")
    ax.grid(True, axis="y", alpha=0.3)
    ax.legend(fontsize=9, loc="upper left", ncol=2)
    ax.set_title("per unit, in recording order: a trend along the record means drift", fontsize=10,
                 loc="left")
    if by_freq:
        ax2 = axes[1, 0]
        fin = np.isfinite(freqs)
        lev = np.array([row["level"] for _, row in rows])
        uf = np.unique(freqs[fin])
        # Spread the points of one frequency a little, by level, to see them.
        span = (uf.max() - uf.min()) if len(uf) > 1 else 1.0
        jit = np.zeros(len(freqs))
        for f in uf:
            s = np.flatnonzero(fin & (freqs == f))
            order = np.argsort(lev[s])
            jit[s[order]] = np.linspace(-0.012, 0.012, len(s)) * span if len(s) > 1 else 0.0
        for key, colour, name in ser:
            v = vals[key]
            if key == "before":
                ax2.scatter(freqs[fin] + jit[fin], v[fin], s=28, marker="o", facecolor="none",
                            edgecolor=colour, lw=1.3, label=name)
            else:
                ax2.scatter(freqs[fin] + jit[fin], v[fin], s=22, marker="s", color=colour, label=name)
            for f in uf:
                sel = fin & (freqs == f)
                ax2.plot([f - 0.02 * span, f + 0.02 * span], [np.sqrt(np.mean(v[sel] ** 2))] * 2,
                         color=colour, lw=2.5)
        ax2.plot([], [], color="0.4", lw=2.5, label="RMS over the frequency's segments")
        ax2.set_xticks(uf)
        ax2.set_xticklabels([f"{f:.3g}" for f in uf])
        ax2.set_xlabel("excitation frequency [Hz] (segments of one frequency spread by level, "
                       "lowest left)")
        ax2.set_ylabel(f"held-out RMS residual [{lab['f_unit']}]")
        ax2.set_ylim(0, 1.12 * ymax)
        ax2.grid(True, alpha=0.3)
        ax2.legend(fontsize=9, loc="upper left", ncol=3)
        ax2.set_title("against excitation frequency: a trend here means frequency dependence",
                      fontsize=10, loc="left")
    fig.suptitle(f"Residual {lab['f_name']} per segment, held out (each unit predicted by the "
                 "model fitted without its fold)", fontsize=12.5)
    H = fig.get_figheight()
    rotated = len(rows) > 16
    fig.subplots_adjust(left=0.07, right=0.98, top=1 - 0.75 / H,
                        bottom=(0.75 if by_freq else (1.3 if rotated else 0.9)) / H,
                        hspace=0.62 if rotated else 0.45)
    return save_figure(fig, path)


# --------------------------------------------------------------------------
# 3. The residual spectrum
# --------------------------------------------------------------------------

def _gated(M: _Models, key):
    """Residual over every sample of each piece, the samples the search set
    aside (near reversals and sticking) zeroed."""
    return [np.where(p.keep, r, 0.0) for p, r in zip(M.pr.ctx.pieces, M.full[key])]


def _harmonics(M: _Models, key):
    """(f0, amplitudes of harmonics 1, 2, ... up to the band edge) of each
    periodic piece's gated residual."""
    pr = M.pr
    out = []
    for k, (p, r) in enumerate(zip(pr.ctx.pieces, _gated(M, key))):
        if not p.periodic:
            continue
        seg = pr.segments[k] if k < len(pr.segments) else None
        n = len(r)
        f_seg = float(seg.frequency_hz) if seg is not None else float("nan")
        n_cyc = max(1, int(round(f_seg * n / p.rate_hz))) if np.isfinite(f_seg) else 1
        f0 = n_cyc * p.rate_hz / n
        R = np.fft.rfft(r)
        n_h = max(N_HARMONICS, int(p.edge_hz / f0))
        kk = np.arange(1, n_h + 1) * n_cyc
        amp = np.full(n_h, np.nan)
        ok = kk < len(R)
        amp[ok] = 2 * np.abs(R[kk[ok]]) / n
        out.append((f0, amp, p.edge_hz))
    return out


def _welch(M: _Models, key):
    from scipy.signal import welch
    pr = M.pr
    psd, f, edge = [], None, None
    for p, r in zip(pr.ctx.pieces, _gated(M, key)):
        if p.periodic or len(r) < 64:
            continue
        nper = int(min(len(r), 2 ** int(np.log2(max(p.rate_hz / 2, 64)))))   # ~0.5 s segments
        fi, pi = welch(r, fs=p.rate_hz, nperseg=nper)
        if f is None or len(fi) == len(f):
            f, edge = fi, p.edge_hz
            psd.append(pi)
    if not psd:
        return None
    return f, np.mean(psd, axis=0), edge


def _log_binned_rms(F, A, n_bins=18):
    ok = np.isfinite(A) & (F > 0)
    F, A = F[ok], A[ok]
    if len(F) < 2:
        return np.array([]), np.array([])
    edges = np.geomspace(F.min() * 0.999, F.max() * 1.001, n_bins + 1)
    k = np.clip(np.searchsorted(edges, F, side="right") - 1, 0, n_bins - 1)
    cnt = np.bincount(k, minlength=n_bins)
    s = np.bincount(k, A * A, minlength=n_bins)
    good = cnt > 0
    return np.sqrt(edges[:-1] * edges[1:])[good], np.sqrt(s[good] / cnt[good])


def plot_residual_spectrum(M: _Models, path: Path) -> Path:
    plt = _plt()
    pr = M.pr
    lab = axis_labels(pr.ctx.rotational)
    hb, ha = _harmonics(M, "before"), _harmonics(M, "after")
    wb, wa = _welch(M, "before"), _welch(M, "after")
    panels = (2 if hb else 0) + (1 if wb is not None else 0)
    npan = max(panels, 1)
    fig, axes = plt.subplots(1, npan, figsize=(max(6.3 * npan + 0.8, 10.0), 5.9), squeeze=False)
    axes = list(axes[0])
    if hb:
        kk = np.arange(1, N_HARMONICS + 1)
        Ab = np.array([h[1][:N_HARMONICS] for h in hb])
        Aa = np.array([h[1][:N_HARMONICS] for h in ha])
        ax = axes.pop(0)
        w = 0.4
        with np.errstate(invalid="ignore"):
            rb = np.sqrt(np.nanmean(Ab ** 2, axis=0))
            ra = np.sqrt(np.nanmean(Aa ** 2, axis=0))
        ser = M.series()
        w = 0.8 / len(ser)
        for i, (key, colour, name) in enumerate(ser):
            ax.bar(kk + (i - (len(ser) - 1) / 2) * w, rb if key == "before" else ra, w, color=colour,
                   label=name)
        ax.set_yscale("log")
        ax.set_xticks(kk)
        ax.set_xlabel("harmonic number k of the excitation frequency")
        ax.set_ylabel(f"residual amplitude [{lab['f_unit']}] (RMS over segments)")
        ax.set_title(f"harmonics of the residual over the averaged cycle, {len(hb)} sine segments\n"
                     "(a symmetric nonlinearity puts it into odd harmonics)", fontsize=9.5)
        ax.grid(True, axis="y", alpha=0.3, which="both")
        ax.legend(fontsize=9)
        ax = axes.pop(0)
        Fb = np.concatenate([h[0] * np.arange(1, len(h[1]) + 1) for h in hb])
        Ab = np.concatenate([h[1] for h in hb])
        Aa = np.concatenate([h[1] for h in ha])
        edge = max(h[2] for h in hb)
        sel = (Fb <= edge) & np.isfinite(Ab)
        for key, colour, _ in ser:
            ax.scatter(Fb[sel], (Ab if key == "before" else Aa)[sel], s=7, color=colour, alpha=0.2, lw=0)
        pos = np.concatenate([Ab[sel], Aa[sel]])
        pos = pos[np.isfinite(pos) & (pos > 0)]
        if len(pos):
            ax.set_ylim(np.quantile(pos, 0.02) / 2, pos.max() * 2)
        for key, colour, name in ser:
            c, m = _log_binned_rms(Fb[sel], (Ab if key == "before" else Aa)[sel])
            ax.plot(c, m, "o-", color=colour, lw=2.0, ms=4, label=f"{name} (RMS per frequency band)")
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xlabel("frequency k$\\cdot f_0$ [Hz] (up to the analysis band edge)")
        ax.set_ylabel(f"residual amplitude [{lab['f_unit']}]")
        ax.set_title("every harmonic of every segment against frequency (dots)\n"
                     "(a resonance or a delay shows at its frequency, whatever the segment)",
                     fontsize=9.5)
        ax.grid(True, alpha=0.3, which="both")
        ax.legend(fontsize=8.5, loc="lower left")
    if wb is not None:
        ax = axes.pop(0)
        f, pb, edge = wb
        _, pa, _ = wa
        ok = (f > 0) & (f <= 1.5 * edge)
        for key, colour, name in M.series():
            ax.semilogy(f[ok], pb[ok] if key == "before" else pa[ok], color=colour, lw=1.2, label=name)
        if edge <= f[ok][-1]:
            ax.axvline(edge, color="0.4", ls="--", lw=0.9, label="analysis band edge")
        ax.set_xlabel("frequency [Hz]")
        ax.set_ylabel(f"residual PSD [({lab['f_unit']})$^2$/Hz]")
        ax.set_title("raw (non-sine) stretches: Welch PSD of the residual", fontsize=9.5)
        ax.grid(True, alpha=0.3, which="both")
        ax.legend(fontsize=9)
    if not panels:
        ax = axes[0]
        ax.text(0.5, 0.5, "no piece long enough for a spectrum", ha="center", va="center",
                transform=ax.transAxes)
        ax.set_axis_off()
    whole = [_rms(np.concatenate(M.full[k])) for k in ("before", "after")]
    kept = [_rms(M.r[k]) for k in ("before", "after")]
    fig.suptitle(f"Residual {lab['f_name']} spectrum, before and after", fontsize=12.5, y=0.975)
    import textwrap
    note = ("residual over each whole averaged cycle (or raw stretch), the samples the search sets aside "
            "(near reversals and sticking) set to zero; they carry the stick phase, which no catalogue term "
            f"models (RMS residual over every sample {whole[0]:.3g} -> {whole[1]:.3g} {lab['f_unit']}, "
            f"over the compared ones {kept[0]:.3g} -> {kept[1]:.3g} {lab['f_unit']})")
    W = fig.get_figwidth()
    fig.text(0.5, 0.895, textwrap.fill(note, width=int(W * 15.5)), ha="center", va="center",
             fontsize=8.8, color="0.25")
    fig.subplots_adjust(left=0.07 if npan > 1 else 0.1, right=0.98, top=0.78, bottom=0.11, wspace=0.3)
    return save_figure(fig, path)


# --------------------------------------------------------------------------
# 4. The simulated response
# --------------------------------------------------------------------------

def _advance(x, n_samples):
    n = len(x)
    X = np.fft.rfft(np.concatenate([x, x[::-1]]))
    f = np.fft.rfftfreq(2 * n, 1.0)
    return np.fft.irfft(X * np.exp(2j * np.pi * f * n_samples), 2 * n)[:n]


def _representative(M: _Models, rec, k=3):
    """Up to ``k`` stretches (first, last, f0, label): the sine segments
    where the final model gains most on held-out data (distinct frequencies
    first), or the lowest, middle and highest level without a finding."""
    pr = M.pr
    n = rec.n_samples
    cands = []
    for i, p in enumerate(pr.ctx.pieces):
        seg = pr.segments[i] if i < len(pr.segments) else None
        units = [u for u, row in enumerate(M.units) if row is not None and row["piece"] == i]
        gain = float(sum(M.um["before"][u] - M.um["after"][u] for u in units))
        if seg is None:
            first, last, f0, name = 0, n - 1, float("nan"), "whole record"
        else:
            first, last = int(seg.first), int(seg.last)
            f0 = float(seg.frequency_hz) if p.periodic else float("nan")
            name = f"segment {seg.index}" + (f", {f0:.3g} Hz" if np.isfinite(f0) else f", {seg.kind}")
        cands.append(dict(first=first, last=last, f0=f0, name=name, gain=gain,
                          level=_amplitude(p), t=p.time_s))
    if not cands:
        return []
    if M.found:
        order = sorted(cands, key=lambda c: -c["gain"])
        chosen, seen = [], set()
        for c in order:
            key = f"{c['f0']:.3g}" if np.isfinite(c["f0"]) else None
            if key in seen:
                continue
            chosen.append(c)
            seen.add(key)
            if len(chosen) == k:
                break
        for c in order:
            if len(chosen) == k:
                break
            if c not in chosen:
                chosen.append(c)
    else:
        by_level = sorted(cands, key=lambda c: c["level"])
        pick = sorted({0, len(by_level) // 2, len(by_level) - 1}) if len(by_level) > k else range(len(by_level))
        chosen = [by_level[i] for i in pick]
    return sorted(chosen, key=lambda c: c["t"])


def _simulate(rec, model, moment, ref, ref_name, first, last, q_range):
    """The model driven by the recorded moment over first..last; the
    response as the recorded channel would read it, or a reason why not."""
    sim = to_simulation(model, q_range)
    if sim is None:
        return None, "cannot be simulated (no positive inertia J)"
    hp, extra, delay = sim
    fs = rec.sample_rate_hz
    if extra.stiffness_change:
        # The fit's drift column is centred on the record's middle.
        extra.drift_duration_s = rec.duration_s
    m = moment[first:last + 1]
    if delay and delay[0] in ("force", "moment"):
        m = _advance(moment, delay[1] * fs)[first:last + 1]
    th0 = float(np.median(ref[first:first + 5])) if ref_name == "angle" else 0.0
    try:
        with np.errstate(all="ignore"):
            r = simulate_hinge(m, fs, hp, oversample=2, extra=extra, theta0=th0,
                               t0_s=first / fs - rec.duration_s / 2 if extra.stiffness_change else 0.0)
    except (ValueError, OverflowError, FloatingPointError) as e:
        return None, f"simulation failed ({e})"
    out = r.theta if ref_name == "angle" else r.theta_ddot
    if delay and delay[0] in ("displacement", "angle", "acceleration", "angular_acceleration"):
        out = _advance(out, -delay[1] * fs)
    if not np.all(np.isfinite(out)):
        return None, "simulation diverged"
    return out, None


def plot_response(M: _Models, rec, path: Path, d: dict | None = None) -> Path:
    plt = _plt()
    pr = M.pr
    rot = pr.ctx.rotational
    lab = axis_labels(rot)
    ch, _ = hinge_channels(rec)
    ref_name = "angle" if "angle" in ch else ("angular_acceleration" if "angular_acceleration" in ch else None)
    problem = None
    if "moment" not in ch:
        problem = "no force or moment channel to drive a simulation"
    elif ref_name is None:
        problem = "no position or acceleration channel to compare a simulation with"
    stretches = _representative(M, rec) if problem is None else []
    if problem is None and not stretches:
        problem = "no segment to simulate"
    if problem is None:
        q_try = (float(np.min(ch[ref_name])), float(np.max(ch[ref_name]))) if ref_name == "angle" else (-1.0, 1.0)
        if all(to_simulation(m, q_try) is None for m in ((M.base, M.final) if M.found else (M.base,))):
            problem = ("the " + ("models have" if M.found else "model has") + " no positive inertia J, "
                       "so the recorded moment cannot drive a simulation of "
                       + ("them" if M.found else "it"))
    if problem is not None:
        fig, ax = plt.subplots(figsize=(12, 3.2))
        ax.text(0.5, 0.5, f"Response check not possible:\n{problem}.", ha="center", va="center",
                fontsize=13, transform=ax.transAxes)
        ax.set_axis_off()
        return save_figure(fig, path)

    fs = rec.sample_rate_hz
    assert ref_name is not None     # a None ref_name set ``problem`` above
    ref = ch[ref_name]
    if ref_name == "angle":
        scale, unit = 1e3, ("mrad" if rot else "mm")
        ylab = f"{'rotation' if rot else 'displacement'} [{unit}]"
        q_range = (float(np.min(ref)), float(np.max(ref)))
    else:
        scale, unit = 1.0, ("rad/s$^2$" if rot else "m/s$^2$")
        ylab = f"{'angular ' if rot else ''}acceleration [{unit}]"
        q_range = (-1.0, 1.0)
    moment = ch["moment"]
    n = len(stretches)
    fig, axes = plt.subplots(n, 2, figsize=(14.0, 2.9 * n + 1.6), squeeze=False,
                             gridspec_kw=dict(width_ratios=(1.6, 1.0)))
    notes = set()
    same = not M.found
    periodic_rows = False
    for (ax_r, ax_e), c in zip(axes, stretches):
        first, last = c["first"], c["last"]
        first = max(first, last - int(MAX_SIM_S * fs))
        periodic = np.isfinite(c["f0"])
        periodic_rows |= periodic
        if periodic:
            nw = int(round(RESPONSE_CYCLES * fs / c["f0"]))
            # Steady state: the second half of the segment, whole cycles.
            n_cyc = max(RESPONSE_CYCLES, int((last + 1 - first) / 2 * c["f0"] / fs))
            s0 = max(first, last + 1 - int(round(n_cyc * fs / c["f0"])))
        else:
            nw = int(RAW_WINDOW_S * fs)
            s0 = max(first, (first + last) // 2)
        w0 = max(first, last + 1 - nw)
        t = (np.arange(w0, last + 1)) / fs + rec.start_time_s
        y_st = ref[s0:last + 1]
        y = ref[w0:last + 1]
        ax_r.plot(t, scale * y, color="k", lw=2.0, label="recorded")
        sims = [("baseline", M.base, C_BEFORE, "--")]
        if not same:
            sims.append(("final", M.final, C_AFTER, "-"))
        titles = []
        for name, model, colour, ls in sims:
            out, why = _simulate(rec, model, moment, ref, ref_name, first, last, q_range)
            if out is None:
                notes.add(f"{name} {why}")
                titles.append(f"{name}: {why}")
                continue
            s_st = out[s0 - first:]
            if ref_name == "angle":
                # A friction hinge can settle at another mean position.
                s_st = s_st - np.mean(s_st) + np.mean(y_st)
            e = s_st - y_st
            nr = float(np.sqrt(np.mean(e ** 2)) / max(np.std(y_st), 1e-300))
            lbl = name + (" = final (no finding)" if same else "")
            ax_r.plot(t, scale * s_st[w0 - s0:], ls, color=colour, lw=1.3, label=f"simulated, {lbl}")
            if periodic:
                # The error averaged over the steady cycles: sensor noise averages out.
                ph = ((np.arange(len(e)) / fs) * c["f0"]) % 1.0
                nb = int(min(60, max(8, round(fs / c["f0"]))))
                k = np.floor(ph * nb + 1e-6).astype(int) % nb
                em = np.bincount(k, e, minlength=nb) / np.maximum(np.bincount(k, minlength=nb), 1)
                x = (np.arange(nb) + 0.5) / nb / c["f0"] * 1e3
                ax_e.plot(x, scale * em, ls, color=colour, lw=1.5, label=lbl)
            else:
                ax_e.plot(t, scale * e[w0 - s0:], ls, color=colour, lw=1.0, label=lbl)
            titles.append(f"{name} {100 * nr:.1f} %")
        if not ax_e.lines:
            ax_e.text(0.5, 0.5, "no simulation to compare", ha="center", va="center",
                      transform=ax_e.transAxes, color="0.3")
        ax_r.set_ylabel(ylab)
        ax_r.grid(True, alpha=0.3)
        ax_r.ticklabel_format(axis="x", useOffset=False)
        ax_r.set_title(f"{c['name']}, amplitude {c['level']:.3g} {lab['f_unit']}: "
                       f"NRMSE {', '.join(titles)}", fontsize=9.5, loc="left")
        ax_e.axhline(0, color="k", lw=0.6)
        ax_e.set_ylabel(f"simulated $-$ recorded [{unit}]")
        ax_e.grid(True, alpha=0.3)
        if periodic:
            ax_e.set_xlim(0, 1e3 / c["f0"])
            ax_e.set_xlabel("time within the excitation cycle [ms]")
            ax_e.set_title(f"error averaged over the last {len(y_st) * c['f0'] / fs:.0f} cycles",
                           fontsize=9.5, loc="left")
        else:
            ax_e.ticklabel_format(axis="x", useOffset=False)
            ax_e.set_xlabel("time in the recording [s]")
            ax_e.set_title("error of the simulation", fontsize=9.5, loc="left")
    axes[-1][0].set_xlabel("time in the recording [s]")
    handles, labels = legend_entries(axes[:, 0])
    H = fig.get_figheight()
    fig.suptitle(f"Simulated against recorded response: the recorded {lab['f_name'].split()[-1]} "
                 f"driven through each model", fontsize=12.5, y=1 - 0.12 / H, va="top")
    raw_rows = any(not np.isfinite(c["f0"]) for c in stretches)
    shown = ", ".join(x for x, on in ((f"last {RESPONSE_CYCLES} cycles of a sine segment", periodic_rows),
                                      (f"last {RAW_WINDOW_S:g} s of a raw stretch", raw_rows)) if on)
    sub = (("the segments where the final model gains most on held-out data" if M.found
            else "lowest, middle and highest level") + f" ({shown} shown); NRMSE over the segment's second half")
    if ref_name == "angle":
        sub += ("\nsimulated rotation shifted to the recorded mean over that half (a friction hinge can settle "
                "anywhere in its gap)")
    fin = (d or {}).get("final", {})
    if fin.get("response_nrmse_baseline") is not None and fin.get("response_nrmse_final") is not None:
        sub += (f"\nwhole record: response NRMSE {100 * fin['response_nrmse_baseline']:.2f} % (baseline) "
                f"-> {100 * fin['response_nrmse_final']:.2f} % (final), non-rest segments")
    if notes:
        sub += "\n" + "; ".join(sorted(notes))
    fig.text(0.5, 1 - 0.5 / H, sub, ha="center", va="top", fontsize=9, color="0.2")
    fig.legend(handles, labels, loc="lower center", ncol=3, fontsize=9, frameon=False)
    fig.subplots_adjust(left=0.07, right=0.985, top=1 - 1.25 / H, bottom=0.85 / H, hspace=0.5,
                        wspace=0.2)
    return save_figure(fig, path)


# --------------------------------------------------------------------------
# 5. The summary
# --------------------------------------------------------------------------


NO_FINDING = ("No missing physics: the recording holds nothing the baseline cannot explain "
              "within its noise (no candidate passed the held-out rule).")


def _best_rejected(result, k=3):
    if not result.trials:
        return []
    rej = [t for t in result.trials[-1] if not t.accepted]
    return sorted(rej, key=lambda t: -t.gain)[:k]


def _p_text(p) -> str:
    return "p < 0.0001" if p < 1e-4 else f"p = {p:.2g}"


def _rejected_text(t) -> str:
    """A rejected candidate, its evidence and why it failed."""
    p = getattr(t, "p", None)
    why = []
    if getattr(t, "reason", None):
        why.append(t.reason)
    if t.gain < ex.MIN_GAIN:
        why.append(f"gain below {100 * ex.MIN_GAIN:g} %")
    if p is not None and hasattr(ex, "MAX_P") and p > ex.MAX_P:
        why.append("not significant")
    if getattr(t, "at_edge", False):
        why.append("its nonlinear parameter at the edge of the searched grid")
    ev = f"gain {100 * t.gain:+.1f} %" + (f", {_p_text(p)}" if p is not None else f", t = {t.t:.1f}")
    return f"{_term_label(t.term)} ({ev}{': ' + ', '.join(why) if why else ''})"


def _pct(x):
    return "n/a" if x is None else f"{100 * x:.2f} %"


def _significance(f) -> str:
    parts = []
    if f.get("p_value") is not None:
        parts.append(_p_text(f["p_value"]))
    if f.get("t") is not None:
        parts.append(f"t = {f['t']:.1f}")
    return ", ".join(parts) or "-"


def summary_markdown(rec, result, d: dict, figures: list[str]) -> str:
    rot = result.prepared.ctx.rotational
    units = param_units(rot)
    force = "restoring moment" if rot else "restoring force"
    source = d.get("source") or getattr(rec, "source", "")
    L = [f"# identify explain: {source}", ""]
    fnd = d["findings"]
    base = d["baseline"]
    fin = d["final"]
    resp = (fin.get("response_nrmse_baseline"), fin.get("response_nrmse_final"))
    if fnd:
        names = " then ".join(f["physics"] for f in fnd)
        L.append(f"**Verdict:** missing physics found: **{names}**. With {'it' if len(fnd) == 1 else 'them'} "
                 f"added, the held-out {force} NRMSE goes from {_pct(base['nrmse_heldout'])} to "
                 f"{_pct(fin['nrmse_heldout'])}"
                 + (f"; the simulated response NRMSE from {_pct(resp[0])} to {_pct(resp[1])}."
                    if None not in resp else "."))
        L.append("")
        for f in fnd:
            L.append(f"- **{f['physics']}**: {params_text(f['parameters'], units)} "
                     f"(held-out NRMSE {_pct(f['heldout_nrmse_before'])} → {_pct(f['heldout_nrmse_after'])})")
    else:
        L.append(f"**Verdict:** {NO_FINDING}")
        L.append("")
        L.append(f"The baseline's held-out {force} NRMSE is {_pct(base['nrmse_heldout'])}.")
    L.append("")
    if fnd:
        L += ["## Findings, most important first (what removing each from the final model costs)", "",
              "| # | physics | parameters | held-out NRMSE before → after | mean gain per unit | "
              "significance | where |",
              "|---|---|---|---|---|---|---|"]
        for i, f in enumerate(fnd, 1):
            w = f["where"]
            segs = w.get("segments", [])
            seg_txt = (", ".join(str(x) for x in segs[:8]) + (", …" if len(segs) > 8 else "")) or "-"
            fr = ", ".join(f"{x:g}" for x in w.get("frequency_hz", [])) or "-"
            ts = w.get("time_s", [float("nan")] * 2)
            where = (where_text(w) if w.get("time_spans_s") else
                     f"{w.get('state', '-')}; segments {seg_txt}; t = {ts[0]:.1f}–{ts[1]:.1f} s; "
                     f"f = {fr} Hz")
            L.append(f"| {i} | {f['physics']} | {params_text(f['parameters'], units)} | "
                     f"{_pct(f['heldout_nrmse_before'])} → {_pct(f['heldout_nrmse_after'])} | "
                     f"{100 * f['heldout_gain']:.1f} % | {_significance(f)} | {where} |")
        L.append("")
        L.append("*Mean gain per unit*: mean relative reduction of the held-out mean-square error over the "
                 "units (segments or blocks). *Where*: the state region, segments, times and frequencies "
                 "that hold half of the improvement.")
        for f in fnd:
            if "model" in f["parameters"]:
                L.append(f"{f['physics']} model: {f['parameters']['model']}.")
        L.append("")
    if d.get("rejected"):
        L += ["## Not findings", "",
              "What lowered the error but is not physics the data support, and why:", ""]
        for r in d["rejected"]:
            L.append(f"- **{r['physics']}** (held-out gain {100 * r['heldout_gain']:.1f} %): {r['reason']}.")
        L.append("")
    trends = [tr for tr in d.get("trends", []) or [] if tr.get("indicates") or "exponent" in tr]
    if trends:
        L += ["## Trends over excitation frequency", ""]
        for tr in trends:
            L.append(f"- {tr.get('evidence', '')}"
                     + (f" → indicates **{tr['indicates']}**" if tr.get("indicates") else ""))
            per = tr.get("per_frequency")
            if per:
                keys = [k for k in ("K1", "K2", "K3", "s1", "s2", "C1", "Fc", "P", "J") if k in per]
                L += ["", "| f [Hz] | " + " | ".join(keys) + " |", "|---" * (len(keys) + 1) + "|"]
                for i, f in enumerate(per["frequency_hz"]):
                    L.append(f"| {f:.3g} | " + " | ".join(f"{per[k][i]:.4g}" for k in keys) + " |")
        L.append("")
    rule = d.get("rule", "")
    L += ["## Decision rule", "", (rule[:1].upper() + rule[1:]).rstrip(".") + "."]
    rej = _best_rejected(result)
    if rej:
        L.append("")
        L.append("Best candidates that did not pass, last round: "
                 + "; ".join(_rejected_text(t) for t in rej) + ".")
    L.append("")
    L += ["## Baseline", ""]
    fixed = bool(result.baseline.fixed)
    L.append(f"{' + '.join(base['terms'])}"
             + (", parameters used as given (not refitted)." if fixed else ", fitted to this recording."))
    L.append("")
    L.append("Parameters: " + "; ".join(fmt_param(k, v, units) for k, v in base["parameters"].items())
             + (f"; free-play gap s1 = {result.baseline.nl['freeplay'][0]:.4g} {units['s1']}, "
                f"s2 = {result.baseline.nl['freeplay'][1]:.4g} {units['s2']}"
                if "freeplay" in result.baseline.nl else "") + ".")
    L.append("")
    L.append(f"{force[0].upper() + force[1:]} NRMSE {_pct(base['nrmse'])} in sample, "
             f"{_pct(base['nrmse_heldout'])} held out.")
    L.append("")
    L += ["## Final model", ""]
    L.append(f"{' + '.join(fin['terms'])}: {force} NRMSE {_pct(fin['nrmse'])} in sample, "
             f"{_pct(fin['nrmse_heldout'])} held out.")
    if "response_nrmse_final" in fin or "response_nrmse_baseline" in fin:
        L.append("")
        if None not in resp:
            L.append(f"Recorded moment simulated through the model against the recorded response: NRMSE "
                     f"{_pct(resp[0])} (baseline) → {_pct(resp[1])} (final).")
        else:
            L.append(f"Simulated response NRMSE: baseline {_pct(resp[0])}, final {_pct(resp[1])} "
                     "(n/a: the model cannot be simulated or the recording lacks the channels).")
    L.append("")
    captions = {
        "residual_map.png": f"Residual {force} over (position, rate): baseline, final, and their difference "
                            "(the misfit the finding explains), on one colour scale; below, its mean "
                            "against position and against rate.",
        "residual_time.png": "Held-out RMS residual per segment in recording order (drift shows as a "
                             "trend) and against excitation frequency (frequency dependence).",
        "residual_spectrum.png": "Harmonic amplitudes of the residual over the averaged cycle (Welch PSD "
                                 "for raw stretches): which harmonics and frequencies the finding removes.",
        "where.png": "Where each finding's improvement lies along the record (shaded time spans) and in "
                     "frequency (the sweep's instantaneous frequency there, or the band of the residual "
                     "spectrum it removes).",
        "hysteresis_loop.png": "The hysteresis element's moment against position: the fitted loop of the "
                               "form that won, over the measured one (final residual plus the element).",
        "response.png": "Recorded moment of representative segments simulated through baseline and final "
                        "model, against the recorded response; right, the error averaged over cycles.",
    }
    L += ["## Figures", ""]
    for name in figures:
        L.append(f"![{name[:-4].replace('_', ' ')}]({name})")
        L.append("")
        L.append(f"*{captions.get(name, '')}*")
        L.append("")
    return "\n".join(L).rstrip() + "\n"


# --------------------------------------------------------------------------

def plot_where(M: _Models, d: dict, path: Path) -> Path:
    """Where in a long record the findings lie: the residual's RMS along
    time (windows) and its spectrum, baseline and final, with each
    finding's time spans and frequency range shaded."""
    from scipy.signal import welch
    plt = _plt()
    pr = M.pr
    lab = axis_labels(pr.ctx.rotational)
    raw = [k for k, p in enumerate(pr.ctx.pieces) if not p.periodic]
    fig, (ax, ax2) = plt.subplots(2, 1, figsize=(13.5, 9.0))
    offs = np.cumsum([0] + [int(p.keep.sum()) for p in pr.ctx.pieces])
    from .output import _sample_times
    colours = ["tab:green", "tab:purple", "tab:red", "tab:brown"]
    for key, colour, name in M.series():
        r = M.r[key]
        t = np.concatenate([_sample_times(pr, k) for k in raw])
        x = np.concatenate([r[offs[k]:offs[k + 1]] for k in raw])
        edges = np.linspace(t.min(), t.max(), 129)
        b = np.clip(np.searchsorted(edges, t, side="right") - 1, 0, 127)
        rms = np.sqrt(np.bincount(b, x * x, minlength=128) / np.maximum(np.bincount(b, minlength=128), 1))
        ax.step(edges[:-1], rms, where="post", color=colour, lw=1.4, label=name)
        nps = min(1024, max(64, len(x) // 8))
        f, P = welch(x, fs=pr.ctx.pieces[raw[0]].rate_hz, nperseg=nps)
        ax2.semilogy(f[1:], P[1:], color=colour, lw=1.2, label=name)
    for i, fnd in enumerate(d.get("findings", [])):
        w = fnd["where"]
        c = colours[i % len(colours)]
        for j, (a, b_) in enumerate(w.get("time_spans_s", [])):
            ax.axvspan(a, b_, color=c, alpha=0.18, lw=0, label=f"{fnd['physics']}: where the improvement lies"
                       if j == 0 else None)
        if w.get("frequency_range_hz"):
            lo, hi = w["frequency_range_hz"]
            ax2.axvspan(lo, hi, color=c, alpha=0.18, lw=0,
                        label=f"{fnd['physics']}: {w.get('frequency_basis', '')}")
    ax.set_xlabel("time [s]")
    ax.set_ylabel(f"RMS residual [{lab['f_unit']}] (1/128 of the record)")
    ax.set_title("residual along the record; shaded: the spans that hold half of each finding's improvement",
                 fontsize=10, loc="left")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=9, loc="upper right")
    ax2.set_xlabel("frequency [Hz]")
    ax2.set_ylabel(f"residual PSD [({lab['f_unit']})$^2$/Hz]")
    ax2.set_title("residual spectrum; shaded: the excitation frequencies (sweep) or the band where each "
                  "finding removes residual", fontsize=10, loc="left")
    ax2.grid(True, alpha=0.3, which="both")
    ax2.legend(fontsize=9, loc="upper right")
    fig.suptitle(f"Where the findings lie in time and frequency (residual {lab['f_name']})", fontsize=12.5)
    fig.subplots_adjust(left=0.08, right=0.98, top=0.92, bottom=0.07, hspace=0.3)
    return save_figure(fig, path)


def plot_hysteresis_loop(M: _Models, d: dict, path: Path) -> Path:
    """The hysteresis element's moment against position along the record:
    the loop of the form that won, and the measured loop it explains (the
    final model's residual with the element added back)."""
    plt = _plt()
    pr = M.pr
    lab = axis_labels(pr.ctx.rotational)
    fin = M.final
    cols = cat.columns("hysteresis", pr.ctx, fin.nl["hysteresis"])
    (name, col), = cols.items()
    elem = fin.coef[name] * col
    q = pr.ctx.stack("q")
    meas = M.r["after"] + elem
    # The loop is thin beside the element's elastic part: draw it about
    # its secant stiffness, which the linear stiffness trades with anyway.
    k_sec = float(np.dot(elem, q) / max(np.dot(q, q), 1e-300))
    elem = elem - k_sec * q
    meas = meas - k_sec * q
    fig, ax = plt.subplots(1, 1, figsize=(10.5, 7.0))
    n = len(q)
    sel = np.arange(0, n, max(1, n // 6000))
    ax.scatter(q[sel], meas[sel], s=4, color="0.6", alpha=0.4, lw=0,
               label="measured: final-model residual + element")
    ax.plot(q[sel], elem[sel], ".", ms=2.5, color=C_AFTER, label="fitted element")
    f = next((x for x in d.get("findings", []) if x["physics"] == "hysteresis"), None)
    form = f["parameters"].get("form", "dahl") if f else "dahl"
    ax.set_xlabel(lab["theta"])
    ax.set_ylabel(f"hysteretic {lab['f_name']} minus its secant stiffness × position [{lab['f_unit']}]")
    ax.set_title(f"hysteresis loop, form chosen by held-out evidence: {form}", fontsize=11, loc="left")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=9)
    fig.subplots_adjust(left=0.11, right=0.97, top=0.92, bottom=0.1)
    return save_figure(fig, path)


def write_report(rec, result: ex.Result, d: dict, out_dir) -> list[Path]:
    """Write the figures and summary.md into ``out_dir``; return their paths:
    residual map, time, spectrum and response always; where.png for long
    records with findings; hysteresis_loop.png with a hysteresis finding."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    M = _Models(result)
    paths = [plot_residual_map(M, out / "residual_map.png"),
             plot_residual_time(M, out / "residual_time.png"),
             plot_residual_spectrum(M, out / "residual_spectrum.png"),
             plot_response(M, rec, out / "response.png", d)]
    if d.get("findings") and any(not p.periodic for p in M.pr.ctx.pieces):
        paths.append(plot_where(M, d, out / "where.png"))
    if "hysteresis" in M.final.terms and any(f["physics"] == "hysteresis" for f in d.get("findings", [])):
        paths.append(plot_hysteresis_loop(M, d, out / "hysteresis_loop.png"))
    text = summary_markdown(rec, result, d, [p.name for p in paths])
    paths.append(_write_text(out / "summary.md", text))
    return paths
