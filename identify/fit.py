"""The hinge fit of Eq. 3: per excitation frequency, for all sine data, and
the average row, as in the paper's Table 1, with honest uncertainties.

Each sine segment is cycle-averaged (see :mod:`identify.cycles`) and turned
into hinge states (:mod:`identify.cyclestates`). Samples near velocity
reversals are set aside: there the sign of a noisy rate is uncertain and the
anti-alias filter smears the friction jump, and either would pull Fc low
and C1 high. What remains fixes Fc from the offset between the two branches
of the force-state map, which neither effect touches.

Uncertainties come from a block bootstrap over excitation cycles, resampled
within each segment (residuals are correlated within a cycle, and the cost
has kinks at s1 and s2, so a Jacobian covariance would be wrong there).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .bandfit import BandProblem, shift
from .blas import single_threaded_blas
from .breakpoints import BreakpointProblem, Solution
from .conditioning import classify_segments, hinge_channels
from .cycles import stack_cycles
from .cyclestates import Deriver, keep_away_from_reversals
from .errors import RecordingError
from .hinge import (
    PARAMETER_NAMES,
    ROTATIONAL_UNITS,
    TRANSLATIONAL_UNITS,
    HingeParams,
    restoring_force,
)
from .spectral import noise_floor

#: Fewest samples per excitation cycle a sine segment needs to be fitted.
MIN_SAMPLES_PER_CYCLE = 8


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
    n_cycles: int
    offsets: dict = field(default_factory=dict)

    def hinge(self) -> HingeParams:
        return HingeParams.from_fit(self.params)

    def as_json(self) -> dict:
        d = {"frequency_hz": self.frequency_hz, "segments": self.segments}
        d.update(self.params)
        d.update(nrmse=self.nrmse, n_samples=self.n_samples, n_cycles=self.n_cycles,
                 stderr=self.stderr, ci95=self.ci95)
        if self.offsets:
            d["segment_offsets"] = self.offsets
        return d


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


@dataclass
class GroupData:
    """Everything the fit of one set of segments needs, point estimate and
    bootstrap alike."""

    derivers: list
    masks: list
    absolute: bool
    _kept: list | None = field(default=None, repr=False, compare=False)

    def noise(self):
        """Per-sample regressor noise (co)variances, for bias compensation."""
        out = {k: [] for k in ("qdd", "qd", "q", "q_qdd")}
        for d, m in zip(self.derivers, self.masks):
            for k in out:
                out[k].append(np.full(m.sum(), d.cov[k]))
        return {k: np.concatenate(v) for k, v in out.items()}

    def kept_cycles(self) -> list:
        """Per segment, the states q, qd, qdd, load of every single cycle at
        the samples the fit keeps, side by side: (n_cycles, 4 * n_kept). The
        states are linear in the cycles, so a bootstrap replicate's states
        are one weighted sum of these rows per segment."""
        if self._kept is None:
            self._kept = [np.hstack([d.cycle_states()[k][:, m] for k in _STATE_KEYS])
                          for d, m in zip(self.derivers, self.masks)]
        return self._kept

    def arrays(self, weights=None, offsets=None):
        """Pooled states q, qd, qdd, load and each sample's segment index, of
        the averaged cycles or (``weights``: per segment, a weight per
        cycle) of one bootstrap replicate."""
        if weights is not None:
            return self.replicate_arrays([weights], offsets)[0]
        parts = []
        for k, (d, m) in enumerate(zip(self.derivers, self.masks)):
            s = d.states()
            off = 0.0 if offsets is None else offsets[k]
            parts.append((s.q[m] + off, s.qd[m], s.qdd[m], s.load[m], np.full(m.sum(), k)))
        return tuple(np.concatenate(v) for v in zip(*parts))

    def replicate_arrays(self, replicates, offsets=None) -> list[tuple]:
        """``arrays(weights=w)`` for each ``w`` in ``replicates``, in one
        matrix product per segment (each segment's cycle states are read
        once for all replicates, not once per replicate)."""
        if not replicates:
            return []
        per_seg = []
        for k, C in enumerate(self.kept_cycles()):
            W = np.array([np.asarray(w[k], float) for w in replicates])
            X = (W / W.sum(axis=1, keepdims=True)) @ C
            per_seg.append(np.split(X, 4, axis=1))
        seg = np.concatenate([np.full(C.shape[1] // 4, k) for k, C in enumerate(self.kept_cycles())])
        off = 0.0 if offsets is None else np.asarray(offsets, float)[seg]
        out = []
        for r in range(len(replicates)):
            q, qd, qdd, load = (np.concatenate([p[j][r] for p in per_seg]) for j in range(4))
            out.append((q + off, qd, qdd, load, seg))
        return out


#: Keys of Deriver.cycle_states in the order GroupData.arrays returns them.
_STATE_KEYS = ("q_wide", "qd", "qdd", "load")


#: Analysis band edge of the fit, as a fraction of the sample rate. The
#: recording's own anti-alias chain is not modelled (a sigma-delta's sinc^3
#: droop, an analog filter's phase, a FIR's transition band: 1-3 % at
#: 0.3-0.4 fs), and near the band edge the harmonics of friction jumps and
#: stiffness kinks are what fixes J and C1: with the edge at 0.4 fs they came
#: out 2 % off at frequencies whose harmonics fall there. At 0.25 fs every
#: chain tried is flat to a fraction of a percent. The band keeps at least
#: FIT_HARMONICS harmonics of the excitation (up to 0.4 fs): with fewer, the
#: kinks are too smooth to place (50 Hz at 2.5 kS/s: K3 -3.5 % at 0.25 fs,
#: -2.5 % at 0.4 fs).
FIT_BAND = 0.25
FIT_HARMONICS = 20


def fit_edge_hz(rate_hz, f0_hz):
    """The fit's analysis band edge for one averaged cycle (see FIT_BAND)."""
    return float(min(0.4 * rate_hz, max(FIT_BAND * rate_hz, FIT_HARMONICS * f0_hz)))


def prepare(rec, segments, channels=None) -> GroupData:
    """Cycle stacks and state derivers of ``segments``; ``channels``: the
    recording's hinge channels when the caller has them already (one fit
    prepares every frequency group from the same ones)."""
    ch = channels if channels is not None else hinge_channels(rec)[0]
    derivers, masks = [], []
    for seg in segments:
        stack = stack_cycles(ch, rec.sample_rate_hz, seg, seg.frequency_hz)
        if stack is None:
            continue
        # Noise floors per segment: ranges, gains and sensor noise can differ
        # between dwells, and a record-wide figure would misjudge them all.
        floors = {k: noise_floor(v[seg.slice()]) for k, v in ch.items()}
        d = Deriver(stack, floors, edge_hz=fit_edge_hz(stack.rate_hz, stack.frequency_hz))
        derivers.append(d)
        masks.append(keep_away_from_reversals(d.states()))
    absolute = "angle" in ch
    return GroupData(derivers=derivers, masks=masks, absolute=absolute)


def _nrmse(sol: Solution, q, qd, qdd, load) -> float:
    """RMS of the restoring-moment residual over the std of the measured
    restoring moment, on the averaged samples used in the fit."""
    p = HingeParams.from_fit(sol.as_dict())
    f_meas = load - p.J * qdd
    r = f_meas - restoring_force(p, q, qd)
    return float(np.sqrt(np.mean(r ** 2)) / max(np.std(f_meas), 1e-300))


@dataclass
class _Point:
    """A group's point estimate: stage 1 (which the bootstrap refits around),
    the in-band stage 2 and the segment offsets."""

    sol1: Solution
    sol: Solution
    offsets: np.ndarray | None


def _point(gd: GroupData, source, label, fixed_J) -> _Point:
    if not gd.derivers:
        raise RecordingError(source, f"{label}: no sine segment holds two whole cycles")
    q, qd, qdd, load, seg = gd.arrays()
    # Nine parameters need a few samples each (one averaged 50 Hz cycle at
    # 2.5 kS/s holds 50).
    if len(q) < 40:
        raise RecordingError(source, f"{label or 'segments'}: only {len(q)} usable samples after "
                             "setting aside velocity reversals; need longer or stronger excitation")
    offsets = None
    if not gd.absolute:
        offsets = _align_offsets(q, qd, qdd, load, seg, len(gd.derivers), fixed_J)
        q = q + offsets[seg]
    noise = gd.noise()
    problem = BreakpointProblem(q, qd, qdd, load, fixed_J=fixed_J, noise=noise)
    try:
        sol1 = problem.search()
    except ValueError as e:
        raise RecordingError(source, f"{label or 'segments'}: {e}") from None
    states = [d.states() for d in gd.derivers]
    sol = BandProblem(states, gd.masks, fixed_J=fixed_J, offsets=offsets, noise=noise).refine(sol1)
    return _Point(sol1=sol1, sol=sol, offsets=offsets)


def _row(gd: GroupData, pt: _Point, boots, label) -> FitRow:
    q, qd, qdd, load, seg = gd.arrays()
    offsets, sol = pt.offsets, pt.sol
    if offsets is not None:
        q = q + offsets[seg]
    params = {k: sol.as_dict()[k] for k in PARAMETER_NAMES}
    stderr, ci = {}, {}
    if len(boots) > 1:
        for j, k in enumerate(PARAMETER_NAMES):
            stderr[k] = float(np.std(boots[:, j], ddof=1))
            lo, hi = np.quantile(boots[:, j], [0.025, 0.975])
            ci[k] = [float(lo), float(hi)]
    segs = [d.stack.segment for d in gd.derivers]
    return FitRow(label=label, frequency_hz=float(np.mean([d.stack.frequency_hz for d in gd.derivers])),
                  segments=sorted({int(s.index) for s in segs}), params=params, stderr=stderr,
                  ci95=ci, nrmse=_nrmse(sol, q, qd, qdd, load), n_samples=len(q),
                  n_cycles=int(sum(d.stack.n_cycles for d in gd.derivers)),
                  offsets=({} if offsets is None else
                           {int(s.index): float(o) for s, o in zip(segs, offsets)}))


def fit_group(gd: GroupData, source, *, label="", n_boot=100, seed=0, fixed_J=None,
              workers=None) -> FitRow:
    pt = _point(gd, source, label, fixed_J)
    boots = _bootstraps([(gd, pt, n_boot, seed, fixed_J)], workers)[0]
    return _row(gd, pt, boots, label)


#: Records shorter than this are classified and cycle-stacked in one process
#: (forking and pickling the stacks back would cost more than it saves).
PARALLEL_MIN_SAMPLES = 200_000
#: Grid refinements of a bootstrap replicate's break points (each narrows
#: the grid step by 3/14; no simplex polish).
REPLICATE_REFINE = 6
#: Bootstrap replicates per task handed to a worker process.
_CHUNK = 10
#: What forked workers read: per job (GroupData, fixed_J, noise).
_SHARED: list = []


def default_workers() -> int:
    """Worker processes for the bootstrap: the cores this process may use
    (``IDENTIFY_WORKERS`` overrides; 1 = serial). Serial inside a worker
    process of its own (no pools within pools) and where fork is missing."""
    import multiprocessing as mp
    import os

    env = os.environ.get("IDENTIFY_WORKERS", "").strip()
    if env:
        try:
            return max(1, int(env))
        except ValueError:
            pass
    if mp.current_process().name != "MainProcess" or "fork" not in mp.get_all_start_methods():
        return 1
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:
        return max(1, os.cpu_count() or 1)


class _forked_pool:
    """A process pool whose forked workers inherit ``shared`` (the groups'
    cycle stacks are never pickled)."""

    def __init__(self, n_workers, shared):
        self.n, self.shared = n_workers, shared

    def __enter__(self):
        import multiprocessing as mp
        from concurrent.futures import ProcessPoolExecutor

        global _SHARED
        _SHARED = self.shared
        self.pool = ProcessPoolExecutor(self.n, mp_context=mp.get_context("fork"))
        return self.pool

    def __exit__(self, *exc):
        global _SHARED
        self.pool.shutdown(wait=True, cancel_futures=True)
        _SHARED = []
        return False


def _bootstraps(jobs, workers=None, pool=None):
    """Block bootstrap of every job ``(gd, point, n_boot, seed, fixed_J)``.

    Resample whole excitation cycles with replacement within each segment
    (so the design of levels and frequencies is kept), average again and
    refit around the estimate with the first stage; each replicate then gets
    the point estimate's band correction (deterministic, not noise).

    Every replicate's cycle weights are drawn here, in the order one serial
    loop would draw them, and each replicate is a deterministic function of
    its weights: the result is the same for any number of worker processes.
    """
    draws = []
    for gd, _, n_boot, seed, _ in jobs:
        rng = np.random.default_rng(seed)
        draws.append([[rng.multinomial(d.stack.n_cycles, np.full(d.stack.n_cycles, 1.0 / d.stack.n_cycles))
                       for d in gd.derivers] for _ in range(max(n_boot, 0))])
    tasks = [(j, pt, ws[k:k + _CHUNK]) for j, ((_, pt, _, _, _), ws) in enumerate(zip(jobs, draws))
             for k in range(0, len(ws), _CHUNK)]
    if pool is not None:
        results = list(pool.map(_replicate_chunk, tasks))
    else:
        n_workers = min(default_workers() if workers is None else max(1, int(workers)), len(tasks))
        shared = [(gd, fixed_J, gd.noise()) for gd, _, _, _, fixed_J in jobs]
        if n_workers > 1:
            with _forked_pool(n_workers, shared) as pool:
                results = list(pool.map(_replicate_chunk, tasks))
        else:
            results = [_replicates(shared[j], pt, ws) for j, pt, ws in tasks]
    out = [[] for _ in jobs]
    for (j, _, _), res in zip(tasks, results):
        out[j].extend(r for r in res if r is not None)
    return [np.array(o) if o else np.empty((0, len(PARAMETER_NAMES))) for o in out]


def _prepare_groups(rec, groups, ch, n_workers):
    """``prepare`` for every group, in worker processes on long records (the
    cycle stacks come back pickled, which costs far less than the splines)."""
    if (n_workers <= 1 or len(groups) < 2
            or sum(s.n_samples for g in groups for s in g) < PARALLEL_MIN_SAMPLES):
        return [prepare(rec, g, ch) for g in groups]
    with _forked_pool(min(n_workers, len(groups)), [(rec, groups, ch)]) as pool:
        return list(pool.map(_prepare_task, range(len(groups))))


def _prepare_task(k):
    rec, groups, ch = _SHARED[0]
    return prepare(rec, groups[k], ch)


def _replicate_chunk(task):
    j, pt, ws = task
    return _replicates(_SHARED[j], pt, ws)


def _point_task(task):
    """A group's point estimate in a worker; a RecordingError comes back as
    its parts (its constructor does not survive pickling)."""
    j, source, label = task
    gd, fixed_J, _ = _SHARED[j]
    try:
        return _point(gd, source, label, fixed_J)
    except RecordingError as e:
        return ("error", e.source, e.problem)


def _replicates(shared, pt, ws):
    gd, fixed_J, noise = shared
    sol, sol_band, offsets = pt.sol1, pt.sol, pt.offsets
    hw = 0.15 * (sol.s2 - sol.s1) + 1e-12
    out = []
    for q, qd, qdd, load, seg in gd.replicate_arrays(ws, offsets):
        try:
            # Six grid refinements (the step ends ~1e-5 of the window) instead
            # of the simplex polish the point estimate gets: standard errors
            # within 2e-3 relative (median 2e-4) of polished replicates', at a
            # fifth of the cost per replicate.
            b = BreakpointProblem(q, qd, qdd, load, fixed_J=fixed_J, noise=noise).search(
                window=(sol.s1, sol.s2, hw), refine=REPLICATE_REFINE, polish=False)
        except ValueError:
            out.append(None)
            continue
        b = shift(b, sol, sol_band)
        out.append([b.as_dict()[k] for k in PARAMETER_NAMES])
    return out


def _align_offsets(q, qd, qdd, load, seg, n_seg, fixed_J):
    """Mean position of each segment when position came from integrated
    acceleration. All segments share one moment-position law, so each is
    slid until it lies on the law the others define; a common shift stays
    unknown and is fixed by giving the offsets a zero mean."""
    off = np.zeros(n_seg)
    span = float(np.ptp(q))
    for it in range(8):
        sol = BreakpointProblem(q + off[seg], qd, qdd, load, fixed_J=fixed_J).search(n_grid=60, refine=3)
        p = HingeParams.from_fit(sol.as_dict())
        moved = 0.0
        for k in range(n_seg):
            m = seg == k
            base = load[m] - p.J * qdd[m]
            cand = off[k] + np.linspace(-0.3, 0.3, 121) * span / (it + 1)
            r = base[None, :] - restoring_force(p, q[m][None, :] + cand[:, None], qd[m][None, :])
            best = cand[int(np.argmin(np.sum(r * r, axis=1)))]
            moved = max(moved, abs(best - off[k]))
            off[k] = best
        off -= off.mean()
        if moved < 1e-4 * span:
            break
    return off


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


def fit_recording(rec, *, n_boot=100, seed=0, fixed_J=None, warnings=(), workers=None) -> FitReport:
    """Table 1 for a recording: a fit per excitation frequency, one for all
    sine data together and the average of the per-frequency rows.

    ``workers``: processes for the bootstrap (None: :func:`default_workers`);
    the result does not depend on it."""
    with single_threaded_blas():
        return _fit_recording(rec, n_boot=n_boot, seed=seed, fixed_J=fixed_J, warnings=warnings,
                              workers=workers)


def _fit_recording(rec, *, n_boot, seed, fixed_J, warnings, workers) -> FitReport:
    # The hinge channels (latency undone, tip to hinge) are computed once and
    # shared by the classification and every group.
    ch, rotational = hinge_channels(rec)
    n_workers = default_workers() if workers is None else max(1, int(workers))
    segments = classify_segments(rec, ch.get("moment"), workers=n_workers,
                                 min_parallel=PARALLEL_MIN_SAMPLES)
    fs = rec.sample_rate_hz
    short = [s for s in segments if s.kind == "sine" and s.n_samples * s.frequency_hz / fs < 2.0]
    # Cycle-averaged states need a few samples per cycle; near the Nyquist
    # frequency a "sine" is aliased noise or a drive artefact.
    fast = [s for s in segments if s.kind == "sine" and s not in short
            and not s.frequency_hz * MIN_SAMPLES_PER_CYCLE <= fs]
    segments = [s for s in segments if s not in short and s not in fast]
    groups = group_by_frequency(segments)
    if not groups and fast:
        raise RecordingError(rec.source, f"every sine segment has fewer than {MIN_SAMPLES_PER_CYCLE} "
                             f"samples per cycle (excitation at {fast[0].frequency_hz:.6g} Hz, "
                             f"sampled at {fs:.6g} Hz): too close to the Nyquist frequency to fit")
    if not groups:
        raise RecordingError(rec.source, "holds no sine segment of at least two whole cycles "
                             "to fit Eq. 3 to (too short, or no sine excitation found)")
    gds = _prepare_groups(rec, groups, ch, n_workers)
    labels = [f"{np.mean([s.frequency_hz for s in g]):.4g} Hz" for g in groups]
    pooled = GroupData(derivers=[d for gd in gds for d in gd.derivers],
                       masks=[m for gd in gds for m in gd.masks], absolute=gds[0].absolute)
    all_gds = gds + [pooled]
    labels.append("all sine")
    seeds = [seed + i for i in range(len(gds))] + [seed + 99]
    if n_boot > 0:
        # Per-cycle states, once, before any worker forks (each replicate is
        # then a weighted sum of them); the pooled group reuses the groups'.
        pooled._kept = [c for gd in gds for c in gd.kept_cycles()]
    if n_workers > 1:
        # One pool for every group's point estimate, then every replicate.
        shared = [(gd, fixed_J, gd.noise()) for gd in all_gds]
        with _forked_pool(n_workers, shared) as pool:
            # The pooled group is the slowest: first, so the rest fill in.
            order = [len(all_gds) - 1] + list(range(len(all_gds) - 1))
            futs = {j: pool.submit(_point_task, (j, rec.source, labels[j])) for j in order}
            points = []
            for j in range(len(all_gds)):
                pt = futs[j].result()
                if isinstance(pt, tuple):
                    raise RecordingError(pt[1], pt[2])
                points.append(pt)
            boots = _bootstraps([(gd, pt, n_boot, sd, fixed_J)
                                 for gd, pt, sd in zip(all_gds, points, seeds)], pool=pool)
    else:
        points = [_point(gd, rec.source, lab, fixed_J) for gd, lab in zip(all_gds, labels)]
        boots = _bootstraps([(gd, pt, n_boot, sd, fixed_J) for gd, pt, sd in zip(all_gds, points, seeds)],
                            workers=1)
    rows = [_row(gd, pt, bt, lab) for gd, pt, bt, lab in zip(all_gds, points, boots, labels)]
    all_row = rows.pop()
    avg = {k: float(np.mean([r.params[k] for r in rows])) for k in PARAMETER_NAMES}
    avg_se = {k: float(np.sqrt(np.sum([r.stderr.get(k, np.nan) ** 2 for r in rows])) / len(rows))
              for k in PARAMETER_NAMES}
    derived = sorted({n for gd in gds for d in gd.derivers for n in d.derived})
    absolute = gds[0].absolute
    w = list(warnings)
    if fast:
        w.append(f"{len(fast)} sine segment(s) with fewer than {MIN_SAMPLES_PER_CYCLE} samples per "
                 "cycle were left out: " + ", ".join(str(s.index) for s in fast))
    if short:
        w.append(f"{len(short)} sine segment(s) shorter than two cycles were left out: "
                 + ", ".join(str(s.index) for s in short))
    for r in rows + [all_row]:
        if r.params["Fc"] < 0:
            w.append(f"{r.label}: Fc estimate {r.params['Fc']:.3g} is below 0, i.e. no friction "
                     "resolved above the noise; reported as estimated, evaluated as 0")
    for name, frac in rec.clipped.items():
        w.append(f"channel '{name}' is clipped on {100 * frac:.2f} % of samples")
    if derived:
        w.append("derived channels: " + ", ".join(derived))
    if not absolute:
        w.append("no position channel: s1 and s2 are relative to the recording's mean position "
                 "(only the gap width s2 - s1 is absolute), and P is the restoring moment at s1")
    return FitReport(source=rec.source, rotational=rotational, derived=derived, warnings=w,
                     per_frequency=rows, all_sine=all_row, average=avg, average_stderr=avg_se,
                     position_absolute=absolute)
