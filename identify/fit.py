"""The hinge fit of Eq. 3: per excitation frequency, for all sine data, and
the average row, as in the paper's Table 1, with honest uncertainties.

Samples near velocity reversals are set aside: there the sign of a noisy
rate is uncertain and the anti-alias filter smears the friction jump, and
either would pull Fc low and C1 high. What remains fixes Fc from the offset
between the two branches of the force-state map, which neither effect
touches. Uncertainties come from a block bootstrap over excitation cycles
(residuals are correlated within a cycle, and the cost has kinks at s1 and
s2, so a Jacobian covariance would be wrong there).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .breakpoints import BreakpointProblem, Solution
from .conditioning import HingeData, classify_segments, hinge_data
from .errors import RecordingError
from .hinge import PARAMETER_NAMES, ROTATIONAL_UNITS, TRANSLATIONAL_UNITS, HingeParams


@dataclass
class FitRow:
    label: str
    frequency_hz: float
    segments: list[int]
    params: dict
    stderr: dict
    ci95: dict
    nrmse: float
    n_samples: int
    offsets: dict = field(default_factory=dict)

    def hinge(self) -> HingeParams:
        return HingeParams.from_dict(self.params)

    def as_json(self) -> dict:
        d = {"frequency_hz": self.frequency_hz, "segments": self.segments}
        d.update(self.params)
        d.update(nrmse=self.nrmse, n_samples=self.n_samples, stderr=self.stderr, ci95=self.ci95)
        if self.offsets:
            d["segment_offsets"] = self.offsets
        return d


#: Samples set aside on each side of a velocity reversal, in periods of the
#: analysis band's edge (the Gaussian band filter has settled to 1e-3 by
#: then), plus three samples for the recording's own anti-alias filter.
GUARD_PERIODS = 1.0


def fit_mask(data: HingeData, segments, *, rel_rate=0.02, n_sigma=4.0):
    """Samples fit for the Eq. 3 fit within ``segments``: the rate is clearly
    away from zero and no reversal lies within the filters' reach."""
    n = data.n
    keep = np.zeros(n, dtype=bool)
    near = np.zeros(n, dtype=bool)
    for s in segments:
        sl = s.slice()
        qd = data.qd[sl]
        thr = max(n_sigma * data.noise.get("qd", 0.0), rel_rate * np.sqrt(np.mean(qd ** 2)))
        keep[sl] = True
        near[sl] = np.abs(qd) < thr
        # A sign change between samples is a reversal even if both sit above
        # the threshold (fast reversals at high frequency).
        sc = np.flatnonzero(np.signbit(qd[:-1]) != np.signbit(qd[1:]))
        near[s.first + sc] = True
    guard = int(np.ceil(GUARD_PERIODS * data.fs / data.band_hz)) + 3
    if guard > 0:
        near = np.convolve(near.astype(float), np.ones(2 * guard + 1), mode="same") > 0
    edge = max(10 * guard, int(0.002 * n))
    keep[:edge] = keep[n - edge:] = False
    return keep & ~near


def group_by_frequency(segments, rel_tol=0.03):
    """Sine segments grouped by excitation frequency (within ``rel_tol``)."""
    sines = sorted((s for s in segments if s.kind == "sine" and np.isfinite(s.frequency_hz)),
                   key=lambda s: s.frequency_hz)
    groups = []
    for s in sines:
        if groups and s.frequency_hz <= groups[-1][-1].frequency_hz * (1 + rel_tol):
            groups[-1].append(s)
        else:
            groups.append([s])
    return groups


def _blocks(data, segments, mask):
    """Block id per kept sample: one block per excitation cycle per segment."""
    block = np.full(data.n, -1)
    nb = 0
    for s in segments:
        i = np.arange(s.first, s.last + 1)
        cyc = np.floor((i - s.first) * s.frequency_hz / data.fs).astype(int)
        block[i] = nb + cyc
        nb += cyc.max() + 1
    block[~mask] = -1
    return block, nb


def _rows_params(sol: Solution):
    d = sol.as_dict()
    return {k: d[k] for k in PARAMETER_NAMES}


def _nrmse(problem: BreakpointProblem, sol: Solution) -> float:
    """RMS of the restoring-force residual over the std of the measured
    restoring force, on the samples used in the fit."""
    w = problem.w > 0
    J = sol.theta[0]
    G = problem.G[w]
    x = problem.x[w]
    y = problem.y[w] + (problem.fixed_J or 0.0) * G[:, 0]
    f_meas = y - J * G[:, 0]
    a = np.minimum(x - sol.s1, 0)
    b = np.clip(x, sol.s1, sol.s2) - sol.s1
    c = np.maximum(x - sol.s2, 0)
    _, P, C1, Fc, K1, K2, K3 = sol.theta
    f_mod = P + C1 * G[:, 2] + Fc * G[:, 3] + K1 * a + K2 * b + K3 * c
    r = f_meas - f_mod
    return float(np.sqrt(np.mean(r ** 2)) / max(np.std(f_meas), 1e-300))


#: Analysis band per frequency group, in harmonics of the excitation: wide
#: enough for the kinks of the stiffness law, narrow enough to keep
#: differentiation noise off the rate.
BAND_HARMONICS = 20


def condition_group(rec, group, **kw) -> HingeData:
    """Hinge states for one frequency group, filtered in a band tied to its
    excitation frequency and with drift removed just below it."""
    f_lo = min(s.frequency_hz for s in group)
    f_hi = max(s.frequency_hz for s in group)
    return hinge_data(rec, segments=group, highpass_hz=0.5 * f_lo,
                      min_band_hz=BAND_HARMONICS * f_hi, **kw)


def fit_parts(parts, *, label="", n_boot=100, seed=0, fixed_J=None) -> FitRow:
    """Fit Eq. 3 to the sine segments of one or more conditioned groups.

    ``parts`` is a list of (HingeData, segments) pairs; their usable samples
    are pooled into one least-squares problem.
    """
    cols = {k: [] for k in ("q", "qd", "qdd", "load", "block", "seg")}
    nb = 0
    all_segs = []
    offsets = {}
    for data, segs in parts:
        mask = fit_mask(data, segs)
        idx = np.flatnonzero(mask)
        q = data.q[idx]
        if not data.position_absolute:
            q, off = _align_offsets(data, segs, idx, fixed_J)
            offsets.update(off)
        block, n_blocks = _blocks(data, segs, mask)
        seg_id = np.full(data.n, -1)
        for k, s in enumerate(segs):
            seg_id[s.slice()] = len(all_segs) + k
        cols["q"].append(q)
        cols["qd"].append(data.qd[idx])
        cols["qdd"].append(data.qdd[idx])
        cols["load"].append(data.load[idx])
        cols["block"].append(block[idx] + nb)
        cols["seg"].append(seg_id[idx])
        nb += n_blocks
        all_segs += segs
    c = {k: np.concatenate(v) for k, v in cols.items()}
    source = parts[0][0].source
    if len(c["q"]) < 200:
        raise RecordingError(source, f"{label or 'segments'}: only {len(c['q'])} usable samples "
                             "after setting aside velocity reversals; need longer or stronger excitation")
    problem = BreakpointProblem(c["q"], c["qd"], c["qdd"], c["load"], fixed_J=fixed_J)
    try:
        sol = problem.search()
    except ValueError as e:
        raise RecordingError(source, f"{label or 'segments'}: {e}") from None
    params = _rows_params(sol)
    nrmse = _nrmse(problem, sol)
    boots = _bootstrap(problem, sol, c["block"], c["seg"], n_boot, seed)
    stderr, ci = {}, {}
    if len(boots) > 1:
        for j, k in enumerate(PARAMETER_NAMES):
            stderr[k] = float(np.std(boots[:, j], ddof=1))
            lo, hi = np.quantile(boots[:, j], [0.025, 0.975])
            # Basic (reflected) interval: corrects for the bootstrap's own bias.
            ci[k] = [float(2 * params[k] - hi), float(2 * params[k] - lo)]
    freq = float(np.mean([s.frequency_hz for s in all_segs]))
    return FitRow(label=label, frequency_hz=freq, segments=sorted({int(s.index) for s in all_segs}),
                  params=params, stderr=stderr, ci95=ci, nrmse=nrmse, n_samples=len(c["q"]),
                  offsets=offsets)


def _bootstrap(problem, sol, block, seg, n_boot, seed):
    """Resample excitation cycles with replacement, within each segment so the
    design (levels, frequencies) is kept, and refit around the estimate."""
    if n_boot <= 0:
        return np.empty((0, len(PARAMETER_NAMES)))
    rng = np.random.default_rng(seed)
    strata = [np.unique(block[seg == k]) for k in np.unique(seg)]
    nb_total = int(block.max()) + 1
    hw = 0.15 * (sol.s2 - sol.s1) + 1e-12
    out = []
    for _ in range(n_boot):
        mult = np.zeros(nb_total)
        for st in strata:
            np.add.at(mult, rng.choice(st, size=len(st), replace=True), 1.0)
        problem.set_weights(mult[block])
        try:
            b = problem.search(window=(sol.s1, sol.s2, hw), refine=3)
        except ValueError:
            continue
        out.append([b.as_dict()[k] for k in PARAMETER_NAMES])
    problem.set_weights(None)
    return np.array(out)


def _align_offsets(data, segments, idx, fixed_J):
    """Position offsets per segment when position came from integrated
    acceleration (each segment's mean is lost). All segments share one
    force-position law, so each segment's offset is found by sliding it
    until it lies on the law the others define; a common shift remains
    unknown and is fixed by giving the offsets a zero mean."""
    q = data.q[idx].copy()
    seg_id = np.full(len(idx), -1)
    for k, s in enumerate(segments):
        seg_id[(idx >= s.first) & (idx <= s.last)] = k
    off = np.zeros(len(segments))
    qd, qdd, load = data.qd[idx], data.qdd[idx], data.load[idx]
    span = np.ptp(q)
    for it in range(6):
        qq = q + off[seg_id]
        sol = BreakpointProblem(qq, qd, qdd, load, fixed_J=fixed_J).search(n_grid=60, refine=2)
        hp = HingeParams.from_dict(sol.as_dict())
        moved = 0.0
        for k in range(len(segments)):
            m = seg_id == k
            if not m.any():
                continue
            grid = off[k] + np.linspace(-0.25 * span, 0.25 * span, 81) / (it + 1)
            best, bc = off[k], np.inf
            from .hinge import restoring_force
            base = load[m] - hp.J * qdd[m]
            for c in grid:
                r = base - restoring_force(hp, q[m] + c, qd[m])
                cc = r @ r
                if cc < bc:
                    best, bc = c, cc
            moved = max(moved, abs(best - off[k]))
            off[k] = best
        off -= np.mean(off)
        if moved < 1e-4 * span:
            break
    return q + off[seg_id], {int(s.index): float(o) for s, o in zip(segments, off)}


@dataclass
class FitReport:
    source: str
    rotational: bool
    derived: list[str]
    warnings: list[str]
    per_frequency: list[FitRow]
    all_sine: FitRow
    average: dict
    average_stderr: dict
    position_absolute: bool

    @property
    def units(self):
        return ROTATIONAL_UNITS if self.rotational else TRANSLATIONAL_UNITS

    def as_json(self) -> dict:
        return {
            "source": self.source,
            "units": dict(self.units),
            "derived_channels": self.derived,
            "warnings": self.warnings,
            "position_absolute": self.position_absolute,
            "per_frequency": [r.as_json() for r in self.per_frequency],
            "all_sine": self.all_sine.as_json(),
            "average": dict(self.average, stderr=self.average_stderr),
        }


def fit_recording(rec, *, n_boot=100, seed=0, fixed_J=None, warnings=()) -> FitReport:
    """Table 1 for a recording: a fit per excitation frequency, one for all
    sine data together and the average of the per-frequency rows."""
    segments = classify_segments(rec)
    segments = [s for s in segments if s.kind != "sine" or s.n_samples * s.frequency_hz / rec.sample_rate_hz >= 1.0]
    groups = group_by_frequency(segments)
    if not groups:
        raise RecordingError(rec.source, "holds no sine segment of at least one full cycle "
                             "to fit Eq. 3 to")
    parts = [(condition_group(rec, g), g) for g in groups]
    data = parts[0][0]
    rows = [fit_parts([p], label=f"{np.mean([s.frequency_hz for s in p[1]]):.4g} Hz",
                      n_boot=n_boot, seed=seed + i, fixed_J=fixed_J)
            for i, p in enumerate(parts)]
    all_row = fit_parts(parts, label="all sine", n_boot=n_boot, seed=seed + 99, fixed_J=fixed_J)
    avg = {k: float(np.mean([r.params[k] for r in rows])) for k in PARAMETER_NAMES}
    avg_se = {k: float(np.sqrt(np.sum([r.stderr.get(k, np.nan) ** 2 for r in rows])) / len(rows))
              for k in PARAMETER_NAMES}
    w = list(warnings) + list(data.warnings)
    for name, frac in rec.clipped.items():
        w.append(f"channel '{name}' is clipped on {100 * frac:.2f} % of samples")
    if data.derived:
        w.append("derived channels: " + ", ".join(data.derived))
    if not data.position_absolute:
        w.append("position came from integrated acceleration: s1 and s2 are relative to the "
                 "recording's mean position (only the gap width s2 - s1 is absolute), and P is "
                 "the restoring moment at the lower break point s1")
    return FitReport(source=data.source, rotational=data.rotational, derived=data.derived,
                     warnings=w, per_frequency=rows, all_sine=all_row, average=avg,
                     average_stderr=avg_se, position_absolute=data.position_absolute)
