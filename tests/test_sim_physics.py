"""The simulated rig's physics against known truth.

The identification here is a small test-side estimator (harmonic averaging,
fused velocity, grid + least squares on Eq. 3); it checks that the
simulated recordings carry the hinge law, not how ``identify`` fits it.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.optimize import least_squares

from identify.hinge import elastic_force, paper_hinge, restoring_force, stiffness_basis
from identify.recording import Recording
from rigctl.sim import RigConfig, RigPhysics
from rigctl.sim.record import PAPER_LEVELS_VPP, SineStep, paper_stepped_sine_plan, simulate_recording

FS = 51200
P = paper_hinge()


def rig(config=None, f=30.0, vpp=1.0, offset=0.0, enable=True):
    ph = RigPhysics(config)
    if enable:
        ph.set_amplifier(True, 10.0)
    ph.set_drive("SIN", f, vpp, offset)
    return ph


def eq3_residual(tr, p=P):
    """Measured hinge moment minus Eq. 3 on slipping samples."""
    f = tr["moment"] - p.J * tr["theta_ddot"]
    slip = ~tr["stuck"]
    return (f - restoring_force(p, tr["theta"], tr["theta_dot"]))[slip]


# --------------------------------------------------------------- the law

def test_every_slipping_sample_obeys_eq3_exactly():
    ph = rig(f=30.0, vpp=2.0)
    tr = ph.advance(FS // 2, with_truth=True)
    assert tr["theta"].min() < P.s1 - 0.005 and tr["theta"].max() > P.s2 + 0.005   # both stops visited
    res = eq3_residual(tr)
    assert np.abs(res).max() < 1e-9


def test_sticking_is_true_sticking_at_low_level():
    ph = rig(f=5.0, vpp=0.2)
    tr = ph.advance(FS // 2, with_truth=True)
    stuck = tr["stuck"]
    assert 0.05 < stuck.mean() < 0.8
    # theta_dot and theta_ddot exactly zero and theta frozen over each stuck run.
    assert np.all(tr["theta_dot"][stuck] == 0.0)
    assert np.all(tr["theta_ddot"][stuck] == 0.0)
    edges = np.flatnonzero(np.diff(stuck.astype(int)))
    runs = np.split(np.arange(stuck.size), edges + 1)
    long_runs = [r for r in runs if stuck[r[0]] and r.size > 100]
    assert len(long_runs) >= 4
    for r in long_runs:
        assert np.ptp(tr["theta"][r]) == 0.0
    # Held by friction: |applied - elastic| <= Fc while stuck.
    net = tr["moment"][stuck] - elastic_force(P, tr["theta"][stuck])
    assert np.abs(net).max() <= P.Fc * (1 + 1e-9)
    assert np.abs(net).max() > 0.5 * P.Fc       # and it did get loaded


def test_matches_an_independent_ode_solver_through_stick_slip():
    """solve_ivp (DOP853, event-located stick/slip) on the same equations."""
    cfg = RigConfig()
    ph = rig(cfg, f=30.0, vpp=1.0)
    n = int(0.02 * FS)
    tr = ph.advance(n, with_truth=True)
    assert tr["stuck"].any() and (~tr["stuck"]).any()
    t_s = np.arange(n) / FS
    ref_t, ref_y = _reference(cfg, t_s, tr["amplifier_v"])
    k = np.searchsorted(t_s, ref_t)
    assert np.abs(ref_y[3] - tr["theta"][k]).max() < 1e-8          # of ~0.01 rad
    assert np.abs(ref_y[4] - tr["theta_dot"][k]).max() < 1e-5
    assert np.abs(ref_y[0] - tr["coil_current_a"][k]).max() < 1e-5


def _reference(cfg, t_s, V_s):
    sh, p, L = cfg.shaker, cfg.hinge, cfg.arm_length_m
    R, Lc, Bl, ma = sh.coil_resistance_ohm, sh.coil_inductance_h, sh.force_factor_n_per_a, sh.armature_mass_kg
    ksu, csu = sh.suspension_stiffness_n_per_m, sh.suspension_damping_n_s_per_m
    kst, cst = sh.stinger_stiffness_n_per_m, sh.stinger_damping_n_s_per_m

    def force(y):
        return kst * (y[1] - L * y[3]) + cst * (y[2] - L * y[4])

    def rhs(t, y, mode):
        i, xa, va, th, om = y
        F = force(y)
        di = (np.interp(t, t_s, V_s) - R * i - Bl * va) / Lc
        dva = (Bl * i - ksu * xa - csu * va - F) / ma
        if mode == 0:
            return [di, va, dva, 0.0, 0.0]
        return [di, va, dva, om, (L * F - elastic_force(p, th) - p.C1 * om - p.Fc * mode) / p.J]

    def net(y):
        return L * force(y) - elastic_force(p, y[3])

    t, y, mode = t_s[0], np.zeros(5), 0
    out_t, out_y = [], []
    while t < t_s[-1]:
        if mode == 0:
            up = lambda t, y, m: net(y) - p.Fc          # noqa: E731
            dn = lambda t, y, m: net(y) + p.Fc          # noqa: E731
            up.terminal = dn.terminal = True
            up.direction, dn.direction = 1, -1
            events = [up, dn]
        else:
            rev = lambda t, y, m: y[4]                  # noqa: E731
            rev.terminal, rev.direction = True, -mode
            events = [rev]
        sol = solve_ivp(rhs, (t, t_s[-1]), y, method="DOP853", rtol=1e-9, atol=1e-12, args=(mode,),
                        events=events, dense_output=True, max_step=2e-4)
        grid = t_s[(t_s >= t) & (t_s <= sol.t[-1])]
        out_t.append(grid)
        out_y.append(sol.sol(grid))
        if sol.status != 1:
            break
        y, t = sol.y[:, -1].copy(), sol.t[-1] + 1e-13
        hit = [k for k, te in enumerate(sol.t_events) if te.size][0]
        if mode == 0:
            mode = 1 if hit == 0 else -1
        else:
            y[4] = 0.0
            n_ = net(y)
            mode = 0 if abs(n_) <= p.Fc else int(np.sign(n_))
    tt = np.concatenate(out_t)
    yy = np.concatenate(out_y, axis=1)
    tt, idx = np.unique(tt, return_index=True)
    return tt, yy[:, idx]


def test_block_size_does_not_change_the_result():
    a, b = rig(f=50.0, vpp=2.0), rig(f=50.0, vpp=2.0)
    parts = [a.advance(n, with_truth=True) for n in (1, 999, 3000, 4192)]
    whole = b.advance(8192, with_truth=True)
    for key in ("force", "displacement", "acceleration", "theta"):
        joined = np.concatenate([p[key] for p in parts])
        assert np.allclose(joined, whole[key], rtol=0, atol=1e-12 * max(1.0, np.abs(whole[key]).max()))
    assert a.sample_index == b.sample_index == 8192
    assert a.time_s == pytest.approx(8192 / FS)


# ----------------------------------------------------------- generator

def test_output_off_is_exactly_zero_volts():
    ph = rig(f=30.0, vpp=2.0)
    ph.advance(2048)
    ph.set_drive("SIN", 30.0, 2.0, 0.5, output_on=False)
    out = ph.advance(4096, with_truth=True)
    assert np.all(out["generator_v"] == 0.0)
    # The digitized drive follows once the anti-alias FIR has flushed.
    taps = ph.config.digitizer.fir_taps
    assert np.all(out["drive"][taps:] == 0.0) and np.any(out["drive"][:taps] != 0.0)
    assert np.all(out["amplifier_v"] == 0.0)


def test_generator_is_phase_continuous_across_setting_changes():
    ph = rig(f=40.0, vpp=2.0)
    a = ph.advance(1000, with_truth=True)["generator_v"]
    ph.set_drive("SIN", 55.0, 2.0)
    b = ph.advance(1000, with_truth=True)["generator_v"]
    ph.set_drive("SIN", 55.0, 1.0)
    c = ph.advance(1000, with_truth=True)["generator_v"]
    u = np.concatenate([a, b, c])
    step = np.abs(np.diff(u))
    max_slope = 2 * np.pi * 55.0 * 1.0 / FS          # amplitude 1 V, 55 Hz
    assert step[:1999].max() < 1.01 * max_slope
    # The amplitude change keeps the phase: c continues b's sine at half size.
    k = np.arange(1, 1001)
    phase = np.arcsin(np.clip(b[-1] / 1.0, -1, 1))
    cand = [0.5 * np.sin(phase + 2 * np.pi * 55.0 * k / FS), 0.5 * np.sin(np.pi - phase + 2 * np.pi * 55.0 * k / FS)]
    assert min(np.abs(c[:] - x[:]).max() for x in cand) < 1e-3


def test_linear_sweep_frequency_and_square_and_dc():
    ph = rig(enable=False)
    ph.set_drive("SIN", 10.0, 2.0, sweep=dict(start_hz=10.0, stop_hz=110.0, time_s=1.0, spacing="LIN"))
    u = ph.advance(FS, with_truth=True)["generator_v"]
    zc = np.flatnonzero((u[:-1] < 0) & (u[1:] >= 0)) / FS
    f_inst = 1.0 / np.diff(zc)
    t_mid = 0.5 * (zc[1:] + zc[:-1])
    assert np.abs(f_inst - (10.0 + 100.0 * t_mid)).max() < 1.5
    ph.set_drive("SQU", 100.0, 2.0, 0.25)
    sq = ph.advance(FS // 10, with_truth=True)["generator_v"]
    assert set(np.unique(sq)) == {-0.75, 1.25}
    assert np.mean(sq > 0.25) == pytest.approx(0.5, abs=0.01)
    ph.set_drive("DC", 0.0, 0.0, -0.3)
    assert np.all(ph.advance(100, with_truth=True)["generator_v"] == -0.3)


def test_noise_drive_rms_and_bandwidth():
    ph = rig(enable=False)
    ph.set_drive("NOIS", 0.0, 1.2, noise_bandwidth_hz=500.0)
    u = ph.advance(4 * FS, with_truth=True)["generator_v"]
    assert np.std(u) == pytest.approx(1.2 / 6.0, rel=0.05)
    spec = np.abs(np.fft.rfft(u)) ** 2
    fr = np.fft.rfftfreq(u.size, 1 / FS)
    assert spec[fr > 2000].sum() < 1e-3 * spec[fr < 500].sum()


# ----------------------------------------------------------- amplifier

def test_current_limit_then_latched_over_current_trip_and_reset():
    ph = rig(f=5.0, vpp=6.4)                 # 32 V / 2 ohm would be 16 A
    tr = ph.advance(FS // 4, with_truth=True)
    i = tr["coil_current_a"]
    lim = ph.config.amplifier.current_limit_a
    assert np.abs(i).max() <= lim * (1 + 1e-12)
    at_limit = np.flatnonzero(np.abs(i) >= lim * (1 - 1e-9))
    assert at_limit.size > 0
    st = ph.amplifier_state()
    assert st["fault"] == "over_current" and st["enabled"] is False
    # Limited for the trip time, then the output is off (current exactly 0).
    trip_samples = int(round(ph.config.amplifier.overcurrent_trip_s * FS))
    first = at_limit[0]
    assert np.all(i[first + trip_samples + 1:] == 0.0)
    assert np.abs(i[first:first + trip_samples - 5]).min() >= lim * (1 - 1e-9)
    ph.set_amplifier(True, 10.0)             # latched: enabling does nothing
    assert ph.amplifier_state()["enabled"] is False
    ph.reset_amplifier_fault()
    assert ph.amplifier_state()["fault"] is None and ph.amplifier_state()["enabled"] is False
    ph.set_drive("SIN", 5.0, 0.5)
    ph.set_amplifier(True, 10.0)
    tr = ph.advance(FS // 10, with_truth=True)
    assert ph.amplifier_state()["enabled"] and np.abs(tr["coil_current_a"]).max() > 0.5


def test_current_limit_regime_releases_and_keeps_the_hinge_law():
    cfg = RigConfig.from_dict({"amplifier": {"current_limit_a": 1.5, "overcurrent_trip_s": 1.0}})
    ph = rig(cfg, f=30.0, vpp=1.6)               # ~2 A wanted at the peaks
    tr = ph.advance(FS // 2, with_truth=True)
    i = tr["coil_current_a"]
    limited = np.abs(i) >= 1.5 * (1 - 1e-12)
    assert 0.1 < limited.mean() < 0.6 and np.abs(i).max() <= 1.5 * (1 + 1e-12)
    assert ph.event_counts["release"] >= 20 and ph.amplifier_state()["fault"] is None
    # While limited the amplifier is a current source: its voltage is R*i + Bl*v.
    assert np.abs(eq3_residual(tr)).max() < 1e-9


def test_thermal_model_latches_over_temperature():
    cfg = RigConfig.from_dict({"amplifier": {"continuous_current_a_rms": 1.0, "thermal_time_constant_s": 0.5}})
    ph = rig(cfg, f=30.0, vpp=2.0)               # ~1.9 A rms against a 1 A rating
    for _ in range(40):
        ph.advance(FS // 20)
        if ph.amplifier_state()["fault"]:
            break
    st = ph.amplifier_state()
    assert st["fault"] == "over_temperature" and not st["enabled"] and st["current_a"] == 0.0
    assert 0.1 < ph.time_s < 1.0                  # ~0.5 s * ln(3.6/2.6)
    ph.reset_amplifier_fault()
    assert ph.amplifier_state()["fault"] == "over_temperature"      # still hot


def test_interlock_trips_and_blocks_enable():
    ph = rig(f=20.0, vpp=1.0)
    ph.advance(1000)
    ph.set_interlock(False)
    assert ph.amplifier_state()["fault"] == "interlock_open"
    out = ph.advance(1000, with_truth=True)
    assert np.all(out["coil_current_a"] == 0.0)
    ph.reset_amplifier_fault()
    assert ph.amplifier_state()["fault"] == "interlock_open"   # cause persists
    ph.set_interlock(True)
    ph.reset_amplifier_fault()
    ph.set_amplifier(True, 10.0)
    assert ph.amplifier_state()["enabled"]


# ------------------------------------------------- recordings and levels

def test_paper_plan_spans_the_gap_at_every_frequency():
    plan = paper_stepped_sine_plan(duration_s=0.2)
    assert len(plan) == 32
    low_high = [s for s in plan if s.amplitude_vpp in {v for lo_hi in PAPER_LEVELS_VPP.values() for v in lo_hi}]
    rec, tr = simulate_recording(None, low_high, rest_s=0.02, settle_s=0.25, with_truth=True)
    assert isinstance(rec, Recording)
    sines = [s for s in rec.segments if s.kind == "sine"]
    assert len(sines) == 8
    gap = P.s2 - P.s1
    for seg in sines:
        th = tr["theta"][seg.slice()]
        lo, hi = PAPER_LEVELS_VPP[seg.frequency_hz]
        if seg.target_level == lo:
            assert np.ptp(th) < 0.6 * gap                 # stays (nearly) inside the free play
            assert th.max() < P.s2 and th.min() > P.s1 - 0.05 * gap
        else:
            assert th.max() > P.s2 + 0.25 * gap and th.min() < P.s1 + -0.5 * gap   # well out on both sides
        if seg.frequency_hz == 5.0:
            m_amp = 0.5 * np.ptp(tr["moment"][seg.slice()])
            assert (0.35 < m_amp < 0.8) if seg.target_level == lo else (5.0 < m_amp < 7.0)


def _harmonic(y, periods):
    Y = np.fft.rfft(y)
    keep = np.zeros(Y.size, bool)
    keep[::periods] = True
    return Y * keep


def _segment_states(rec, seg, latency_s, f_cross=100.0):
    """theta from the laser (latency undone), theta_dot from the laser below
    f_cross and from the integrated accelerometer above; drive harmonics only."""
    fs, L, sl, n = rec.sample_rate_hz, rec.arm_length_m, seg.slice(), seg.n_samples
    periods = int(round(n * seg.frequency_hz / fs))
    fr = np.fft.rfftfreq(n, 1 / fs)
    w = 2 * np.pi * fr
    Th = _harmonic(rec.channels["displacement"][sl] / L, periods) * np.exp(1j * w * latency_s)
    A = _harmonic(rec.channels["acceleration"][sl] / L, periods)
    F = _harmonic(rec.channels["force"][sl], periods)
    hi = fr > f_cross
    Thd = 1j * w * Th
    Thd[hi] = A[hi] / (1j * w[hi])
    return (np.fft.irfft(Th, n), np.fft.irfft(Thd, n), np.fft.irfft(A, n), L * np.fft.irfft(F, n))


def _fit_eq3(th, thd, f):
    best = None
    for s1 in np.arange(-0.0078, -0.0017, 0.001):
        for s2 in np.arange(0.0164, 0.0225, 0.001):
            a, b, c = stiffness_basis(th, s1, s2)
            X = np.column_stack([a, b, c, thd, np.sign(thd), np.ones_like(th)])
            coef = np.linalg.lstsq(X, f, rcond=None)[0]
            r = np.sum((X @ coef - f) ** 2)
            if best is None or r < best[0]:
                best = (r, s1, s2, coef)
    _, s1, s2, c = best

    def resid(q):
        a, b, cc = stiffness_basis(th, q[3], q[4])
        return q[0] * a + q[1] * b + q[2] * cc + q[5] * thd + q[6] * np.sign(thd) + q[7] - f

    q = least_squares(resid, [c[0], c[1], c[2], s1, s2, c[3], c[4], c[5]],
                      x_scale=[100, 10, 100, 1e-3, 1e-3, 0.1, 0.1, 0.1]).x
    return dict(K1=q[0], K2=q[1], K3=q[2], s1=q[3], s2=q[4], C1=q[5], Fc=q[6], P=q[7])


@pytest.fixture(scope="module")
def paper_recording():
    return simulate_recording(None, paper_stepped_sine_plan(duration_s=0.2), rest_s=0.02, settle_s=0.25)


def _stacked(rec, latency_s):
    cols = []
    for seg in rec.segments:
        if seg.kind != "sine":
            continue
        th, thd, thdd, M = _segment_states(rec, seg, latency_s)
        keep = np.flatnonzero(np.abs(thd) > 0.05 * np.abs(thd).max())[::9]
        cols.append((th[keep], thd[keep], (M - P.J * thdd)[keep]))
    return (np.concatenate(c) for c in zip(*cols))


def test_stepped_sine_recording_identifies_eq3_within_tolerance(paper_recording):
    rec = paper_recording
    assert rec.arm_length_m == 0.1 and rec.sample_rate_hz == FS
    assert sum(s.kind == "sine" for s in rec.segments) == 32
    assert sum(s.kind == "rest" for s in rec.segments) == 33
    assert not rec.clipped
    for seg in rec.segments:
        if seg.kind == "sine":
            assert seg.achieved_level == pytest.approx(seg.target_level, rel=0.01)
    est = _fit_eq3(*_stacked(rec, rec.calibration["displacement"]["latency_s"]))
    gap = P.s2 - P.s1
    for k in ("K1", "K3"):
        assert est[k] == pytest.approx(getattr(P, k), rel=0.03)
    assert est["K2"] == pytest.approx(P.K2, rel=0.05)
    assert abs(est["s1"] - P.s1) < 0.03 * gap and abs(est["s2"] - P.s2) < 0.03 * gap
    assert est["Fc"] == pytest.approx(P.Fc, rel=0.10)
    assert est["C1"] == pytest.approx(P.C1, rel=0.20)


def test_laser_latency_is_real_and_biases_damping_if_ignored(paper_recording):
    est = _fit_eq3(*_stacked(paper_recording, 0.0))                 # latency NOT undone
    assert est["C1"] > P.C1 * 1.15                                   # delay acts like K_local * tau


def _dynamic_stiffness(rec):
    """First-harmonic M/theta per sine segment (laser latency undone)."""
    lat = rec.calibration["displacement"]["latency_s"]
    out = []
    for seg in rec.segments:
        if seg.kind != "sine":
            continue
        sl, n = seg.slice(), seg.n_samples
        per = int(round(n * seg.frequency_hz / rec.sample_rate_hz))
        X = np.fft.rfft(rec.channels["displacement"][sl] / rec.arm_length_m)[per]
        X *= np.exp(1j * 2 * np.pi * seg.frequency_hz * lat)
        M = np.fft.rfft(rec.channels["force"][sl] * rec.arm_length_m)[per]
        out.append((2 * np.pi * seg.frequency_hz, M / X))
    w, k = map(np.array, zip(*out))
    return w, k


def test_in_gap_resonance_near_61_hz_and_stiffer_out_of_gap():
    freqs = (40.0, 50.0, 56.0, 62.0, 68.0, 75.0, 85.0)
    # Small level, DC offset to park the fin mid-gap (0.1 V -> ~0.78 N*m).
    small, tr = simulate_recording(None, [SineStep(f, 1.0, 0.2, 0.104) for f in freqs], rest_s=0.0,
                                   settle_s=0.2, with_truth=True)
    for seg in small.segments:
        th = tr["theta"][seg.slice()]
        assert th.min() > P.s1 and th.max() < P.s2                  # all in the free play
    w, k = _dynamic_stiffness(small)
    K, J = np.linalg.lstsq(np.column_stack([np.ones_like(w), -w ** 2]), k.real, rcond=None)[0]
    assert K == pytest.approx(P.K2, rel=0.05)
    assert np.sqrt(K / J) / (2 * np.pi) == pytest.approx(np.sqrt(P.K2 / P.J) / (2 * np.pi), rel=0.03)
    large = simulate_recording(None, [SineStep(f, 3.0, 0.2) for f in freqs[:3]], rest_s=0.0, settle_s=0.2)
    w2, k2 = _dynamic_stiffness(large)
    assert np.all(k2.real + P.J * w2 ** 2 > 3.0 * P.K2)


# -------------------------------------------------------- extra physics

def _extra(extra, f=30.0, vpp=1.5, n=FS // 5):
    ph = rig(RigConfig.from_dict({"extra": extra}), f=f, vpp=vpp)
    ph.advance(2048)
    return ph, ph.advance(n, with_truth=True)


@pytest.mark.parametrize("extra, injected", [
    ({"cubic_stiffness": {"enabled": True, "k3": 2e5}}, lambda tr: 2e5 * tr["theta"] ** 3),
    ({"quadratic_damping": {"enabled": True, "c2": 0.01}},
     lambda tr: 0.01 * tr["theta_dot"] * np.abs(tr["theta_dot"])),
    ({"hysteresis": {"enabled": True, "stiffness_nm_per_rad": 20.0}}, lambda tr: 20.0 * tr["z_hysteresis"]),
])
def test_extra_moments_are_exactly_what_eq3_misses(extra, injected):
    ph, tr = _extra(extra)
    miss = eq3_residual(tr)
    assert np.sqrt(np.mean(miss ** 2)) > 0.02                      # a visible effect
    assert np.abs(miss - injected(tr)[~tr["stuck"]]).max() < 1e-7
    assert ph.event_counts.get("extras_not_converged", 0) == 0


def test_bouc_wen_saturates_at_yield_and_loops():
    _, tr = _extra({"hysteresis": {"enabled": True, "yield_rad": 0.003}})
    z = tr["z_hysteresis"]
    assert np.abs(z).max() <= 0.003 * (1 + 1e-6) and np.abs(z).max() > 0.0029
    # A loop: at the same theta, z differs between the rising and falling half.
    th, td = tr["theta"], tr["theta_dot"]
    near = np.abs(th - 0.0) < 2e-4
    assert z[near & (td > 0)].mean() - z[near & (td < 0)].mean() > 0.005


def test_wing_mode_adds_a_second_dof_at_its_frequency():
    _, tr = _extra({"wing_mode": {"enabled": True, "frequency_hz": 220.0, "modal_mass_kg": 0.008}})
    miss = eq3_residual(tr)
    wing_moment = 0.1 * tr["wing_force_n"][~tr["stuck"]]
    assert np.abs(miss - wing_moment).max() < 1e-9 and np.abs(wing_moment).max() > 0.05


def test_stiffness_drift_changes_stiffness_as_stated():
    ph, tr = _extra({"stiffness_drift": {"enabled": True, "stiffness_change": -0.1, "duration_s": 0.5}},
                    n=FS // 2)
    assert ph.state["stiffness_scale"] == pytest.approx(0.9, abs=2e-3)
    p_end = P.replace(K1=0.9 * P.K1, K2=0.9 * P.K2, K3=0.9 * P.K3)
    last = slice(-FS // 50, None)
    sub = {k: v[last] for k, v in tr.items() if isinstance(v, np.ndarray) and v.shape == tr["theta"].shape}
    assert np.abs(eq3_residual(sub, p_end)).max() < 2e-3 * 6      # staircase steps of <= 1e-3 K
    assert np.abs(eq3_residual(sub)).max() > 0.2


def test_extra_sensor_delay_delays_only_that_channel():
    base = rig(f=30.0, vpp=1.5).advance(FS // 5)
    cfg = RigConfig.from_dict({"extra": {"sensor_delay": {"enabled": True, "channel": "acceleration",
                                                           "delay_s": 0.25e-3}}})
    late = rig(cfg, f=30.0, vpp=1.5).advance(FS // 5)
    assert np.allclose(late["force"], base["force"], atol=1e-4)
    k = np.arange(200, FS // 5)
    shifted = np.interp(k - 0.25e-3 * FS, np.arange(FS // 5), base["acceleration"])   # 12.8 samples
    assert np.abs(late["acceleration"][k] - shifted).max() < 0.02 * np.abs(base["acceleration"]).max()


# --------------------------------------------------------------- config

def test_config_from_dict_rejects_unknown_keys_by_name():
    with pytest.raises(ValueError, match="shaker.coil_res"):
        RigConfig.from_dict({"shaker": {"coil_res": 2.0}})
    with pytest.raises(ValueError, match="Kx"):
        RigConfig.from_dict({"hinge": {"Kx": 1.0}})
    with pytest.raises(ValueError, match="bogus"):
        RigConfig.from_dict({"bogus": 1})


def test_config_from_toml_keeps_nested_defaults(tmp_path):
    path = tmp_path / "rig.toml"
    path.write_text('seed = 7\n[sensors.force]\nnoise_v_rms = 1e-4\n[hinge]\nK2 = 70.0\n'
                    '[extra.cubic_stiffness]\nenabled = true\n')
    cfg = RigConfig.from_toml(path)
    assert cfg.seed == 7 and cfg.hinge.K2 == 70.0 and cfg.hinge.K1 == P.K1
    assert cfg.sensors.force.noise_v_rms == 1e-4
    assert cfg.sensors.force.sensitivity == RigConfig().sensors.force.sensitivity
    assert cfg.extra.cubic_stiffness.enabled and not cfg.extra.hysteresis.enabled
    assert RigConfig.from_dict(cfg.to_dict()) == cfg
    (tmp_path / "bad.toml").write_text("[amplifier]\ngain = 3\n")
    with pytest.raises(ValueError, match="bad.toml.*amplifier.gain"):
        RigConfig.from_toml(tmp_path / "bad.toml")
