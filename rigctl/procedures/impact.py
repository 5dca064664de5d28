"""Plan kind ``impact``: a roving-hammer or roving-LDV modal test.

One segment per measurement point, in the plan's order (``point_order``
scripts it).  At each point the operator is told where the LDV points and
where the hammer hits (``prompt = "enter"`` waits for Enter; ``"none"``, or
``rigctl run --yes``, runs unattended); on the simulated rig the simulated
operator then moves them and hits.  Hits are found on the force channel (trigger
with pre-trigger), checked (overload, double hit: rejected with the reason,
as an ``impact`` event and a status line) until ``averages`` are accepted;
H1, H2 and the coherence (:mod:`identify.modal.impact`, pyFRF) are then
computed, written into ``/runs/<name>/frf/<point>`` (docs/runfile.md)
and announced (``frf`` event).  The samples stream in HDF5's single-writer/
multiple-reader mode, which cannot create datasets: so every planned
point's datasets are created before the stream starts
(:meth:`ImpactPlan.prepare_run_group`) and each finished point is written
into them through the run writer's queue and flushed
(:func:`identify.modal.frf_points.write_frf_point`): a reader sees a point
as soon as it is done, and a crash keeps every finished point.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import partial
from typing import TYPE_CHECKING, Any

import numpy as np

from ..plans import Limits, PlanBase, PlanError, PlannedSegment, check_positive, plan_kind
from .base import RunContext, SegmentResult, procedure

if TYPE_CHECKING:
    from identify.modal.impact import ImpactSettings

__all__ = ["ImpactPlan", "run_impact", "write_frfs"]

ROVING = ("response", "reference")
PROMPTS = ("enter", "none")
QUANTITIES = ("receptance", "mobility", "accelerance")
#: response input -> pyFRF's response type
RESPONSES = {"velocity": "v", "displacement": "d", "acceleration": "a"}


def _whole(key: str, v: float, source) -> int:
    if not float(v).is_integer() or v < 1:
        raise PlanError(f"{key} = {v!r}: expected a node id (a whole number >= 1)", source)
    return int(v)


#: The built-in ``impact`` plan: the hammer at node 9 (w) of the built-in
#: plate, the LDV at 21 of its 35 nodes (20 % of the 105 DOF, as in the
#: paper), 3 accepted hits per point.
BUILTIN_PLATE_TEST: dict[str, Any] = {
    "kind": "impact", "name": "impact",
    "description": "free-free plate, roving LDV, hammer at node 9",
    "sample_rate_hz": 12800.0,
    "points": [1, 3, 5, 7, 9, 11, 13, 15, 17, 19, 21, 23, 25, 27, 29, 31, 33, 35, 2, 6, 16],
    "component": 3, "reference_node": 9, "reference_component": 3, "roving": "response",
    "prompt": "enter", "levels": [20.0], "averages": 3, "max_rejects": 10, "record_s": 2.0,
    "pre_trigger_s": 0.01, "trigger_n": 5.0, "force_window_s": 0.005, "exponential_end": 1.0,
    "double_hit_fraction": 0.1, "quantity": "mobility", "frf_max_hz": 1000.0,
    "limits": {"force_n": 250.0},
}


@plan_kind
@dataclass(kw_only=True)
class ImpactPlan(PlanBase):
    """Keys: the README's "rigctl run impact" section."""

    kind = "impact"
    sample_rate_hz: float = 12800.0
    rest_s: float = 0.0
    levels: list[float] = field(default_factory=lambda: [20.0])   # nominal hit peak [N]
    limits: Limits = field(default_factory=lambda: Limits(force_n=250.0))
    points: list[float] = field(default_factory=list)             # node ids
    component: int = 3                                            # LDV / hammer direction
    reference_node: int = 0
    reference_component: int = 3
    roving: str = "response"
    point_order: list[float] = field(default_factory=list)        # node ids, default `points`
    prompt: str = "enter"
    averages: int = 5
    max_rejects: int = 10
    record_s: float = 2.0
    pre_trigger_s: float = 0.01
    trigger_n: float = 5.0
    force_window_s: float = 0.005
    exponential_end: float = 1.0
    double_hit_fraction: float = 0.1
    force_overload_n: float = 0.0            # 0: 95 % of the force input's range
    response_channel: str = "velocity"
    quantity: str = "mobility"
    frf_max_hz: float = 1000.0
    hit_timeout_s: float = 60.0

    @classmethod
    def builtin(cls) -> "ImpactPlan":
        """``rigctl run impact``: a roving-LDV test of the simulated free–free
        plate (``docs/plans/impact-plate.toml`` is the same plan as a file to
        edit; a test keeps the two equal)."""
        from ..plans import plan_from_dict
        plan = plan_from_dict(dict(BUILTIN_PLATE_TEST, limits=dict(BUILTIN_PLATE_TEST["limits"])),
                              "built-in plan 'impact'")
        assert isinstance(plan, cls)
        return plan

    def check_kind(self, source):
        if not self.points:
            raise PlanError("points is empty: expected the node ids of the measurement points",
                            source)
        nodes = [_whole(f"points[{i}]", v, source) for i, v in enumerate(self.points)]
        if len(set(nodes)) != len(nodes):
            raise PlanError(f"points = {self.points!r}: a node appears twice", source)
        for i, v in enumerate(self.point_order):
            if _whole(f"point_order[{i}]", v, source) not in nodes:
                raise PlanError(f"point_order[{i}] = {v:g}: not one of points", source)
        if sorted(int(v) for v in self.point_order) not in ([], sorted(nodes)):
            raise PlanError("point_order: expected every node of points exactly once", source)
        for key in ("component", "reference_component"):
            if not 1 <= getattr(self, key) <= 6:
                raise PlanError(f"{key} = {getattr(self, key)!r}: expected 1..6", source)
        if self.reference_node < 1:
            raise PlanError("reference_node is not set: expected the node id of the fixed "
                            "point (the hammer's with roving = 'response', the LDV's with "
                            "'reference')", source)
        for key, allowed in (("roving", ROVING), ("prompt", PROMPTS), ("quantity", QUANTITIES),
                             ("response_channel", RESPONSES)):
            if getattr(self, key) not in allowed:
                raise PlanError(f"{key} = {getattr(self, key)!r}: expected one of "
                                f"{', '.join(allowed)}", source)
        if self.averages < 1 or self.max_rejects < 0:
            raise PlanError(f"averages = {self.averages}, max_rejects = {self.max_rejects}: "
                            "expected averages >= 1 and max_rejects >= 0", source)
        for key in ("record_s", "trigger_n", "force_window_s", "frf_max_hz", "hit_timeout_s"):
            check_positive(key, getattr(self, key), source=source)
        for key in ("pre_trigger_s", "force_overload_n"):
            check_positive(key, getattr(self, key), allow_zero=True, source=source)
        if self.pre_trigger_s + self.force_window_s >= self.record_s:
            raise PlanError(f"pre_trigger_s + force_window_s = "
                            f"{self.pre_trigger_s + self.force_window_s:g} s: expected less "
                            f"than record_s = {self.record_s:g} s", source)
        if not 0 < self.exponential_end <= 1:
            raise PlanError(f"exponential_end = {self.exponential_end!r}: expected 0 < e <= 1 "
                            "(1: no exponential window)", source)
        if not 0 < self.double_hit_fraction < 1:
            raise PlanError(f"double_hit_fraction = {self.double_hit_fraction!r}: expected "
                            "0 < fraction < 1", source)
        if self.frf_max_hz > 0.45 * self.sample_rate_hz:
            raise PlanError(f"frf_max_hz = {self.frf_max_hz:g} Hz: expected <= 0.45 × "
                            f"sample_rate_hz = {0.45 * self.sample_rate_hz:g} Hz", source)
        if not float(self.sample_rate_hz).is_integer():
            raise PlanError(f"sample_rate_hz = {self.sample_rate_hz:g}: expected a whole "
                            "number of Hz (pyFRF)", source)
        return 1.0 / self.record_s

    # -- what is visited ----------------------------------------------------------
    def visits(self) -> list[tuple[str, tuple[int, int], tuple[int, int]]]:
        """(point name, response (node, component), reference (node, component)) in order."""
        order = [int(v) for v in (self.point_order or self.points)]
        fixed = (int(self.reference_node), int(self.reference_component))
        out = []
        for node in order:
            moving = (node, int(self.component))
            resp, ref = (moving, fixed) if self.roving == "response" else (fixed, moving)
            out.append((f"p{node:03d}", resp, ref))
        return out

    def segments(self) -> list[PlannedSegment]:
        per_point = self.averages * (self.record_s + 0.5)
        return [PlannedSegment(i, "impact", math.nan, float(self.levels[0]), self.level_units,
                               0.0, per_point, self.rest_s)
                for i in range(len(self.visits()))]

    def settings(self, fs: float, force_range_n: float) -> "ImpactSettings":
        # imported here: pyFRF's import (pydantic, pyExSi) is slow, and every
        # rigctl command imports all plan kinds (a signal's drive-off was late)
        from identify.modal.impact import ImpactSettings
        over = self.force_overload_n or 0.95 * force_range_n
        return ImpactSettings(fs=fs, record_s=self.record_s, pre_trigger_s=self.pre_trigger_s,
                              trigger_n=self.trigger_n, force_window_s=self.force_window_s,
                              exponential_end=self.exponential_end,
                              double_hit_fraction=self.double_hit_fraction,
                              force_overload_n=over)

    # -- the simulated rig and the run file (rigctl.commands.run) --------------------
    def start_sim(self, *, fast: bool, config_path=None):
        """(simulated rig, sensor calibrations) of the modal-test set-up."""
        from ..sim.modal_rig import (
            ModalRigConfig,
            load_modal_config,
            modal_sensors,
            start_modal_rig,
        )
        cfg = load_modal_config(config_path) if config_path else ModalRigConfig()
        cfg.sample_rate_hz = max(cfg.sample_rate_hz, self.sample_rate_hz)
        return start_modal_rig(cfg, fast=fast), modal_sensors(cfg)

    def frequency_axis(self, fs: float) -> np.ndarray:
        """The FRF lines every point gets (known before the first hit)."""
        from identify.modal.frf_points import frequency_axis
        return frequency_axis(fs, int(round(self.record_s * fs)), self.frf_max_hz)

    def prepare_run_group(self, group, fs: float) -> None:
        """Create every planned point's FRF datasets (the writer calls this
        before the file switches to SWMR, docs/runfile.md)."""
        from identify.modal.frf_points import FrfPointSpec, create_frf_points
        window = window_text(self.settings(fs, math.inf))
        points = [FrfPointSpec(name, resp, ref, self.quantity, window)
                  for name, resp, ref in self.visits()]
        create_frf_points(group, points, self.frequency_axis(fs), self.averages)

    def finish_run_file(self, path, engine) -> int:
        """The FRFs are in the file already (written per point): how many points."""
        return len(engine.memory.get("impact", {}))


def window_text(s: "ImpactSettings") -> str:
    return f"force {s.window[0].split(':')[1]} of the record, response {s.window[1]}"


def write_frfs(path, run: str, results: dict[str, dict[str, Any]]) -> int:
    """``/runs/<run>/frf/<point>`` in the *closed* layout (docs/runfile.md) for a
    set of results at once, into a closed run file that has no ``frf`` group
    yet: for converters and tests of readers of files written before the
    FRFs were streamed.  ``rigctl run`` streams them instead."""
    import h5py
    if not results:
        return 0
    with h5py.File(path, "r+") as f:
        g = f["runs"][run].require_group("frf")
        for name, r in results.items():
            p = g.create_group(name)
            for key in ("response_node", "response_component", "reference_node",
                        "reference_component", "averages", "rejected"):
                p.attrs[key] = int(r[key])
            p.attrs["quantity"] = r["quantity"]
            p.attrs["window"] = r["window"]
            p.attrs["rejections"] = "; ".join(r["reasons"])
            p.create_dataset("frequency_hz", data=np.asarray(r["frequency_hz"], np.float64))
            p.create_dataset("H1", data=np.asarray(r["H1"], np.complex128))
            p.create_dataset("H2", data=np.asarray(r["H2"], np.complex128))
            p.create_dataset("coherence", data=np.asarray(r["coherence"], np.float64))
    return len(results)


def _force_range_n(run: RunContext) -> float:
    cal = getattr(run, "sensors", {}).get("force") if hasattr(run, "sensors") else None
    if cal is None:
        return math.inf
    return float(cal.range_v) / float(cal.sensitivity)


@procedure("impact")
def run_impact(run: RunContext, seg: PlannedSegment, n_segs: int) -> None:
    from identify.modal.frf_points import check_frf_point, write_frf_point
    from identify.modal.impact import check_hit, estimate_frf, find_trigger
    plan: ImpactPlan = run.plan
    name, resp, ref = plan.visits()[seg.index]
    s = plan.settings(run.fs, _force_range_n(run))
    if plan.response_channel not in run.labels or "force" not in run.labels:
        raise RuntimeError(f"the digitizer has no {plan.response_channel!r} or 'force' input "
                           f"(inputs: {', '.join(run.labels)})")
    operator = getattr(getattr(getattr(run.rig, "sim", None), "physics", None),
                       "operator_hits", None) and run.rig.sim.physics
    where = (f"point {name}: LDV at node {resp[0]} component {resp[1]}, hammer at node "
             f"{ref[0]} component {ref[1]}: {plan.averages} hits")
    if plan.prompt == "enter":
        run.status_line(seg.index, n_segs, where + "; press Enter when ready")
        try:
            input()
        except EOFError:
            raise RuntimeError(f"no answer at the prompt for point {name} (standard input is "
                               "closed); give --yes or prompt = 'none' for an unattended "
                               "run") from None
    else:
        run.status_line(seg.index, n_segs, where)
    if operator:
        operator.operator_point(response=resp, reference=ref)
        operator.operator_hits(plan.averages)

    start = run.effective_counter()
    run.writer.begin_segment(seg.index, "impact", target_level=seg.level,
                             level_units=seg.level_units, sample=start)
    chunk = max(run.block, int(0.1 * run.fs))
    timeout = int(plan.hit_timeout_s * run.fs)
    forces: list[np.ndarray] = []
    resps: list[np.ndarray] = []
    firsts: list[int] = []         # counter of each accepted record's first sample
    reasons: list[str] = []
    search, last_event = start + 1, start
    while len(forces) < plan.averages and len(reasons) <= plan.max_rejects:
        end = search + chunk
        run.wait_counter(end)
        x = run.ring.window(search - 1, end, "force")
        trig = None if x is None else find_trigger(x, s.trigger_n, 1)
        if trig is None:
            search = end
            if end - last_event > timeout:
                reasons.append(f"no hit within {plan.hit_timeout_s:g} s")
                run.event("impact", f"{name}: no hit within {plan.hit_timeout_s:g} s")
                break
            continue
        t = search - 1 + trig
        a = t - s.n_pre
        run.wait_counter(a + s.n_record)
        f = run.ring.window(a, a + s.n_record, "force")
        v = run.ring.window(a, a + s.n_record, plan.response_channel)
        search = last_event = a + s.n_record
        if f is None or v is None:
            continue
        hit = len(forces) + len(reasons) + 1
        chk = check_hit(f, v, s)
        if chk.accepted:
            forces.append(f)
            resps.append(v)
            firsts.append(a)
            run.status_line(seg.index, n_segs, f"{name} hit {hit}: accepted, peak "
                                               f"{chk.peak_n:.4g} N ({len(forces)}/{plan.averages})")
            continue
        reasons.append(chk.reason)
        run.event("impact", f"{name} hit {hit}: rejected: {chk.reason}", sample=t)
        run.status_line(seg.index, n_segs, f"{name} hit {hit}: rejected: {chk.reason}")
        if operator and len(reasons) <= plan.max_rejects:
            operator.operator_hits(1)
    last = max(search - 1, start)
    peaks = [float(np.max(np.abs(f))) for f in forces]
    run.writer.end_segment(achieved_level=float(np.mean(peaks)) if peaks else math.nan,
                           sample=last)
    run.results.append(SegmentResult(seg.index, "impact", math.nan, seg.level,
                                     float(np.mean(peaks)) if peaks else math.nan, 0.0,
                                     start, last))
    if not forces:
        run.event("frf", f"{name}: no accepted hit; no FRF")
        run.status_line(seg.index, n_segs, f"{name}: no accepted hit; no FRF")
        return
    est = estimate_frf(np.array(forces), np.array(resps), s, RESPONSES[plan.response_channel],
                       plan.quantity)
    band = est.frequency_hz <= plan.frf_max_hz
    coh = est.coherence[band]
    result = dict(
        response_node=resp[0], response_component=resp[1], reference_node=ref[0],
        reference_component=ref[1], quantity=plan.quantity, averages=est.averages,
        rejected=len(reasons), reasons=reasons, window=window_text(s),
        frequency_hz=est.frequency_hz[band], H1=est.H1[band], H2=est.H2[band], coherence=coh)
    run.memory.setdefault("impact", {})[name] = result
    planned = run.memory.setdefault("impact_axis", plan.frequency_axis(run.fs))
    # checked here, so the writer thread only ever gets values that fit the slots
    check_frf_point(result["frequency_hz"], planned, result["H1"], result["H2"], coh)
    run.writer.write_result(partial(write_frf_point, name=name, H1=result["H1"],
                                    H2=result["H2"], coherence=coh, records=list(firsts),
                                    rejected=len(reasons), reasons=list(reasons)),
                            f"FRF of {name}")
    msg = (f"{name}: {est.averages} averages, {len(reasons)} rejected, coherence min "
           f"{float(np.min(coh)):.3f} mean {float(np.mean(coh)):.4f}")
    run.event("frf", msg)
    run.status_line(seg.index, n_segs, msg)
