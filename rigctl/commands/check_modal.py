"""``rigctl check --plan IMPACT``: the pre-test check of the modal set-up.

The same drivers and the same first steps as the shaker rig's check
(:mod:`rigctl.commands.check`: identities, error queues, status, the
generator's power-on state; the digitizer configured as for the run and
0.5 s at rest, every input free of overload, its bias away from the rails,
its noise below the sensor's limit, the hammer's load cell and the response
sensor live), then, instead of the shaker's loop check, a **hit check**: the
operator hits the structure once where the plan's first point says (on the
simulated rig the simulated operator does), and

* a hit must come through the trigger (``trigger_n``) within
  ``hit_timeout_s``;
* it must pass the run's own hit checks (no overload of the force or the
  response, no double hit: :func:`identify.modal.impact.check_hit`), and
  every block goes through the run's block path (the plan's abort limits,
  e.g. ``limits.force_n``);
* the response must rise well above its noise floor at rest (peak ≥ 20 ×
  the rest noise: the LDV points at the structure, its decoder is on);
* the hammer tip must excite the plan's band: the force spectrum of the hit
  may drop at most 20 dB from its first line to ``frf_max_hz`` (the usual
  rule for choosing a tip: above that the FRF at the band's top is noise).

One line per test (``ok`` / ``FAIL: reason``), the verdict and the exit
status as for the shaker rig.
"""

from __future__ import annotations

import math

import numpy as np

from .check import Rest, _acquire, _Report

#: The hit's force spectrum may fall at most this much over the plan's band [dB].
MAX_FORCE_DROP_DB = 20.0
#: The response's peak must be this many times its noise floor at rest.
MIN_RESPONSE_SNR = 20.0

__all__ = ["hit_check", "force_drop_db", "MAX_FORCE_DROP_DB", "MIN_RESPONSE_SNR"]


def force_drop_db(force: np.ndarray, fs: float, f_max_hz: float) -> float:
    """How far the force spectrum of one record falls from its first line
    above 0 Hz to its lowest line up to ``f_max_hz`` [dB]."""
    spec = np.abs(np.fft.rfft(np.asarray(force, dtype=float)))
    f = np.fft.rfftfreq(len(force), 1.0 / fs)
    band = spec[(f > 0) & (f <= f_max_hz)]
    if band.size == 0 or band[0] <= 0:
        return math.inf
    return float(20 * np.log10(band[0] / max(float(band.min()), 1e-300)))


def _pulse_ms(force: np.ndarray, fs: float) -> float:
    """Time the first pulse stays above half its peak [ms]."""
    k = int(np.argmax(force))
    half = 0.5 * force[k]
    a = k
    while a > 0 and force[a - 1] >= half:
        a -= 1
    b = k
    while b + 1 < len(force) and force[b + 1] >= half:
        b += 1
    return 1e3 * (b - a + 1) / fs


def hit_check(rig, plan, rep: _Report, stopper, rest: Rest) -> None:
    """Step 4 of the modal set-up's check (the module docstring)."""
    from identify.modal.impact import check_hit, find_trigger

    from ..acquisition import BlockPath, Conditioner
    from ..rig_setup import AC_CORNER_HZ

    dig, labels, sens, fs, block = rest.dig, rest.labels, rest.sens, rest.fs, rest.block
    resp_label = plan.response_channel
    fi, ri = labels.index("force"), labels.index(resp_label)
    c = sens["force"]
    s = plan.settings(fs, float(c.range_v) / float(c.sensitivity))
    name, resp, ref = plan.visits()[0]
    rep.out(f"hit check: hit once at node {ref[0]} component {ref[1]}, the LDV at node "
            f"{resp[0]} component {resp[1]} (point {name}); waiting up to "
            f"{plan.hit_timeout_s:g} s")
    physics = getattr(getattr(rig, "sim", None), "physics", None)
    if physics is not None and hasattr(physics, "operator_hits"):
        physics.operator_point(response=resp, reference=ref)   # the simulated operator
        physics.operator_hits(1)

    path = BlockPath(labels, sens, Conditioner(labels, sens, fs, AC_CORNER_HZ), rest.watchdog)
    parts: list[np.ndarray] = []
    _seen: list[np.ndarray] = []     # the parts already searched for a trigger
    broken: list[str] = []

    def on_block(v, blk):
        fed = path.feed(blk)
        if fed.broken and not broken:
            broken.append(fed.broken)
        parts.append(np.asarray(fed.si, dtype=float))

    limit = int(plan.hit_timeout_s * fs)
    got, trig, searched = 0, None, 1
    force = np.zeros(0)
    while not broken:
        _acquire(dig, block, labels, fs, on_block, stopper, block)
        got += block
        if trig is None:
            force = np.concatenate([force] + [p[:, fi] for p in parts[len(_seen):]])
            _seen[:] = parts
            trig = find_trigger(force, s.trigger_n, searched) if len(force) > 1 else None
            searched = max(1, len(force) - 1)     # the next search starts where this one ended
            if trig is None and got > limit:
                break
        if trig is not None and sum(len(p) for p in parts) >= trig - s.n_pre + s.n_record:
            break
    if broken:
        rep.fail("hit check", f"abort limit broken: {broken[0]}")
        return
    if trig is None:
        rep.fail("hammer hit", f"no hit through the trigger level {s.trigger_n:g} N within "
                               f"{plan.hit_timeout_s:g} s (hammer cable, IEPE supply, or "
                               f"trigger_n too high)")
        return
    x = np.vstack(parts)
    a = max(0, trig - s.n_pre)
    f = x[a:a + s.n_record, fi]
    v = x[a:a + s.n_record, ri]
    peak = float(np.max(np.abs(f)))
    rep.ok("hammer hit", f"peak {peak:.4g} N, pulse {_pulse_ms(f, fs):.2g} ms above half its peak")
    chk = check_hit(f, v, s)
    rep.test("hit accepted", chk.accepted, "no overload, no double hit", chk.reason)
    floor = max(rest.noise[resp_label], 1e-12)
    vpk = float(np.max(np.abs(v)))
    units = sens[resp_label].units
    rep.test(f"{resp_label} response", vpk >= MIN_RESPONSE_SNR * floor,
             f"peak {vpk:.4g} {units} ({vpk / floor:.0f} x its noise floor)",
             f"peak {vpk:.3g} {units} is only {vpk / floor:.1f} x its noise floor {floor:.3g}: "
             "no response (LDV not on the structure, decoder off, or cable)")
    drop = force_drop_db(f, fs, plan.frf_max_hz)
    rep.test("force spectrum", drop <= MAX_FORCE_DROP_DB,
             f"falls {drop:.1f} dB up to frf_max_hz = {plan.frf_max_hz:g} Hz "
             f"(at most {MAX_FORCE_DROP_DB:g})",
             f"falls {drop:.1f} dB up to frf_max_hz = {plan.frf_max_hz:g} Hz (at most "
             f"{MAX_FORCE_DROP_DB:g}): use a harder hammer tip or lower frf_max_hz")
