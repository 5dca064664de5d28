"""The simulated rig running the coupled fin: the resumable stepper, the
fin rig's physics against the reduced model's exact FRF, its concealed
effects, its electrics and its configuration errors."""

import numpy as np
import pytest

from identify.fin.model import build_model
from identify.fin.newmark import simulate
from identify.fin.stepper import HingeStepper
from identify.hinge import paper_hinge
from rigctl.sim.config import RigConfig
from rigctl.sim.fin_physics import FinRigPhysics
from rigctl.sim.fin_structure import point_row
from rigctl.sim.rig import SimConfigError, load_sim_config

FS = 51200.0
K2 = paper_hinge().K2
#: a linear hinge K2 (no free-play, friction or preload) and light hinge damping
LINEAR = {"hinge": {"K1": K2, "K3": K2, "Fc": 0.0, "P": 0.0, "C1": 0.02}}


@pytest.fixture(scope="module")
def model():
    return build_model()


def test_stepper_in_blocks_is_simulate_in_one(model):
    """Cut into uneven blocks, the stepper follows newmark.simulate's
    trajectory (same state, same located events) to round-off."""
    p = paper_hinge().replace(J=0.0)
    h, n = 1 / FS, 12000
    f = lambda t: 20 * np.sin(2 * np.pi * 60 * t + 0.3)
    x0 = simulate(model, p, f, h, 1000).x          # a moving, mid-record state
    g = lambda t: f(t + 1000 * h)
    ref = simulate(model, p, g, h, n, x0=x0)
    st = HingeStepper(model.M, model.C, model.Ks, model.e, model.b_tip, p, h, x0=x0, F_start=g(0.0))
    F = g(h * np.arange(n + 1))
    X = np.vstack([st.run(F[1 + a:1 + min(a + 777, n)]) for a in range(0, n, 777)])
    assert ref.events > 10 and st.events == ref.events
    scale = np.abs(ref.phi).max()
    assert np.abs(X[:, model.n - 1] - ref.phi[1:]).max() < 1e-7 * scale
    assert np.abs(X[:, :model.n] @ model.b_tip - ref.y[1:, 0]).max() < 1e-7 * np.abs(ref.y).max()


def test_stepper_rejects_a_hinge_vector_that_is_not_one_coordinate(model):
    e = model.e.copy()
    e[0] = 0.5
    with pytest.raises(ValueError, match="unit vector"):
        HingeStepper(model.M, model.C, model.Ks, e, model.b_tip, paper_hinge(), 1 / FS)


def _dwell(ph, f_hz, vpp, settle_s=0.6, seconds=0.5):
    ph.set_drive("SIN", f_hz, vpp)
    ph.advance(int(settle_s * FS))
    o = ph.advance(int(seconds * FS), with_truth=True)
    return _phasor(o["tip_a"], f_hz) / _phasor(o["force_n"], f_hz), o


def _phasor(y, f_hz):
    """Complex amplitude at f_hz by a least-squares sine fit (no leakage from a
    record that is not a whole number of periods)."""
    t = np.arange(y.size) / FS
    A = np.column_stack([np.cos(2 * np.pi * f_hz * t), np.sin(2 * np.pi * f_hz * t), np.ones_like(t)])
    c = np.linalg.lstsq(A, y, rcond=None)[0]
    return c[0] - 1j * c[1]


def accelerance(m, C, K, b, f_hz):
    w = 2 * np.pi * f_hz
    return -w * w * (b @ np.linalg.solve(K - w * w * m + 1j * w * C, b))


def test_linear_fin_rig_has_the_models_driving_point_frf():
    """Force sensor -> accelerometer of the rig on a linear hinge = the
    reduced fin's own tip accelerance (the shaker is outside the force
    sensor), within 0.5 % in magnitude and 0.5 degree, across the first mode."""
    cfg = RigConfig.from_dict(LINEAR)
    ph = FinRigPhysics(cfg)
    ph.set_amplifier(True, 10.0)
    fm = ph.rig.model
    C = fm.C + 0.02 * np.outer(fm.e, fm.e)
    for f in (40.0, 61.3, 90.0):
        H, _ = _dwell(ph, f, 0.05)
        ref = accelerance(fm.M, C, fm.K(K2), fm.b_tip, f)
        assert abs(H / ref - 1) < 5e-3, (f, H, ref)


def test_fin_rig_at_rest_stays_at_rest():
    for d in ({}, LINEAR, {"hinge": {"Fc": 0.0}}):       # stuck at 0; linear; free-play, no friction
        ph = FinRigPhysics(RigConfig.from_dict(d))
        o = ph.advance(4096, with_truth=True)
        assert np.abs(o["tip_a"]).max() < 1e-6, d
        assert np.ptp(o["tip_w"]) < 1e-12, d
    assert FinRigPhysics(RigConfig()).state["stuck"]          # friction holds the paper's hinge at 0


def test_default_fin_sticks_at_a_low_level_and_slips_at_a_higher_one():
    ph = FinRigPhysics(RigConfig())
    ph.set_amplifier(True, 10.0)
    _, lo = _dwell(ph, 60.0, 0.004, settle_s=0.2, seconds=0.2)
    _, hi = _dwell(ph, 60.0, 0.4, settle_s=0.2, seconds=0.2)
    assert lo["stuck"].all() and np.ptp(lo["phi"]) < 1e-9
    assert 0.05 < hi["stuck"].mean() < 0.95 and np.ptp(hi["phi"]) > 1e-3
    assert ph.events > 10


def test_amplifier_off_means_no_current_and_no_drive():
    ph = FinRigPhysics(RigConfig.from_dict(LINEAR))
    ph.set_amplifier(True, 10.0)
    ph.set_drive("SIN", 60.0, 0.5)
    on = ph.advance(8192, with_truth=True)
    assert np.abs(on["coil_current_a"]).max() > 0.05
    ph.set_amplifier(False)
    off = ph.advance(8192, with_truth=True)
    assert np.all(off["coil_current_a"] == 0.0) and np.all(off["amplifier_v"] == 0.0)
    # the fin rings down, no longer driven
    assert np.ptp(off["tip_w"][-2000:]) < 0.2 * np.ptp(on["tip_w"])


def test_current_limit_holds_the_current_then_trips():
    """20 V DC on the 2 ohm coil asks 10 A of a 1 A limit (far more than the
    back-EMF of the moving fin takes back): the amplifier holds 1 A (a
    current source) and trips after 20 ms at it, then the current is 0."""
    cfg = RigConfig.from_dict({**LINEAR, "amplifier": {"current_limit_a": 1.0}})
    ph = FinRigPhysics(cfg)
    ph.set_amplifier(True, 10.0)
    ph.set_drive("DC", 0.0, 0.0, offset_v=2.0)
    o = ph.advance(int(0.2 * FS), with_truth=True)
    assert ph.amplifier_state()["fault"] == "over_current"
    I = o["coil_current_a"]
    held = np.flatnonzero(I == 1.0)
    assert held.size and np.all(np.abs(I) <= 1.0)
    i_trip = int(np.flatnonzero(I != 0.0)[-1])
    assert abs((i_trip - held[0]) - 0.02 * FS) <= 2, (held[0], i_trip)
    assert np.all(I[held[0]:i_trip + 1] == 1.0)
    assert np.all(I[i_trip + 1:] == 0.0)
    assert ph.event_counts.get("trip_over_current") == 1


def test_current_limit_releases_on_a_sine():
    """A 60 Hz sine that needs 1.5x the limit at its peaks: held at +limit and
    -limit in turn, free between (the hold ends when the command falls below
    R*I_lim + Bl*v, as on the hinge rig), never tripping (no 20 ms at the limit)."""
    cfg = RigConfig.from_dict({**LINEAR, "amplifier": {"current_limit_a": 0.25}})
    ph = FinRigPhysics(cfg)
    ph.set_amplifier(True, 10.0)
    ph.set_drive("SIN", 60.0, 0.1)
    free = ph.advance(int(0.3 * FS), with_truth=True)
    peak = np.abs(free["coil_current_a"][-5000:]).max()
    ph2 = FinRigPhysics(RigConfig.from_dict({**LINEAR, "amplifier": {"current_limit_a": peak / 1.5}}))
    ph2.set_amplifier(True, 10.0)
    ph2.set_drive("SIN", 60.0, 0.1)
    o = ph2.advance(int(0.3 * FS), with_truth=True)
    I = o["coil_current_a"][-5000:]
    assert ph2.amplifier_state()["fault"] is None
    assert np.abs(I).max() <= peak / 1.5 * (1 + 1e-12)
    at = np.mean(np.abs(I) == peak / 1.5)
    assert 0.05 < at < 0.95, at
    assert np.any(I == peak / 1.5) and np.any(I == -peak / 1.5)
    assert ph2.event_counts.get("clamp+", 0) >= 10 and ph2.event_counts.get("release", 0) >= 10


def test_truncated_mode_is_in_the_rig_not_in_the_model():
    base = FinRigPhysics(RigConfig.from_dict(LINEAR)).rig.model
    rig = FinRigPhysics(RigConfig.from_dict({**LINEAR, "fin": {"extra_modes_b": 2}})).rig.model
    assert rig.n == base.n + 2
    fb, fr = base.frequencies_hz(K2), rig.frequencies_hz(K2)
    # the first modes agree; the rig has modes the model does not (more of B below the top)
    assert abs(fr[0] / fb[0] - 1) < 0.01
    assert np.sum(fr < fb[-1]) > np.sum(fb < fb[-1])


def test_interface_spring_stiffens_the_hinge_mode():
    k = 15.0
    ph = FinRigPhysics(RigConfig.from_dict({**LINEAR, "fin": {"interface_stiffness": {
        "enabled": True, "stiffness_nm_per_rad": k}}}))
    fm = ph.rig.model
    ph.set_amplifier(True, 10.0)
    f_stiff = fm.frequencies_hz(K2 + k)[0]
    assert f_stiff > 1.05 * fm.frequencies_hz(K2)[0]
    C = fm.C + 0.02 * np.outer(fm.e, fm.e)
    H, _ = _dwell(ph, f_stiff, 0.05)
    assert abs(H / accelerance(fm.M, C, fm.K(K2 + k), fm.b_tip, f_stiff) - 1) < 5e-3


def test_point_damper_is_not_modal():
    c = 0.3
    ph = FinRigPhysics(RigConfig.from_dict({**LINEAR, "fin": {"nonproportional_damping": {
        "enabled": True, "damping_n_s_per_m": c, "location": "tip_trailing"}}}))
    fm = ph.rig.model
    _, V = fm.frequencies_hz(K2, n=4, shapes=True)
    r = point_row(fm, "tip_trailing")
    Cd = c * np.outer(r, r)
    Cm = V.T @ (fm.C + Cd) @ V
    off = np.abs(Cm - np.diag(np.diag(Cm))).max()
    assert off > 0.05 * abs(Cm[0, 0])              # couples the modes: not proportional
    ph.set_amplifier(True, 10.0)
    f = fm.frequencies_hz(K2)[0]
    H, _ = _dwell(ph, f, 0.05)
    ref = accelerance(fm.M, fm.C + 0.02 * np.outer(fm.e, fm.e) + Cd, fm.K(K2), fm.b_tip, f)
    assert abs(H / ref - 1) < 5e-3


def test_stiffness_drift_applies_to_the_fin_hinge():
    ph = FinRigPhysics(RigConfig.from_dict({**LINEAR, "extra": {"stiffness_drift": {
        "enabled": True, "stiffness_change": -0.1, "duration_s": 0.01}}}))
    ph.set_amplifier(True, 10.0)
    ph.advance(1024)
    ph.advance(1024)
    assert ph.state["stiffness_scale"] == pytest.approx(0.9)
    assert ph._stepper.hinge.K2 == pytest.approx(0.9 * K2)


def _load(tmp_path, text):
    p = tmp_path / "fin.toml"
    p.write_text(text)
    return load_sim_config(p)


def test_sim_config_chooses_the_fin(tmp_path):
    cfg = _load(tmp_path, '[sim]\nstructure = "fin"\n[fin]\nmodes_b = 4\n')
    assert cfg.sim.structure == "fin" and cfg.rig.fin.modes_b == 4
    assert _load(tmp_path, "").sim.structure == "hinge"


def test_hinge_model_file_is_read_relative_to_the_config(tmp_path):
    import json
    p = paper_hinge().as_dict()
    p.update(K2=50.0)
    (tmp_path / "hinge.json").write_text(json.dumps({"model": "hinge_eq3", "parameters": p}))
    cfg = _load(tmp_path, '[sim]\nstructure = "fin"\n[fin]\nhinge_model = "hinge.json"\n')
    assert FinRigPhysics(cfg.rig).hinge.K2 == 50.0


@pytest.mark.parametrize("text, words", [
    ('[sim]\nstructure = "wing"\n', ["sim.structure", "'wing'", "hinge, fin"]),
    ('[sim]\nstructure = "fin"\n[fin]\nmodes_b = 0\n', ["fin.modes_a", "modes_b", "got 1 and 0"]),
    ('[sim]\nstructure = "fin"\n[fin]\nmode_b = 3\n', ["fin.mode_b", "expected one of"]),
    ('[sim]\nstructure = "fin"\n[fin.nonproportional_damping]\nlocation = "root"\n',
     ["location", "'root'", "tip_trailing"]),
    ('[sim]\nstructure = "fin"\n[fin]\nhinge_model = "nope.json"\n', ["fin.hinge_model", "nope.json"]),
    ('[sim]\nstructure = "fin"\n[extra.wing_mode]\nenabled = true\n', ["extra.wing_mode", "fin"]),
])
def test_bad_fin_config_is_one_line_naming_the_key(tmp_path, text, words):
    with pytest.raises(SimConfigError) as err:
        _load(tmp_path, text)
    msg = str(err.value)
    assert "\n" not in msg and str(tmp_path / "fin.toml") in msg
    for w in words:
        assert w in msg, msg


@pytest.mark.parametrize("d, vpp", [({}, 0.4), ({"hinge": {"Fc": 0.0}}, 2.0)])
def test_the_models_simulation_under_the_measured_force_is_the_rigs_response(d, vpp):
    """What ``explain --baseline FIN_MODEL`` relies on: the force sensor's
    force fed to ``newmark.simulate`` on the reduced model (the shaker left
    out) gives the rig's hinge rotation to 1e-5 and its tip acceleration to
    1 % of its peak, through stick-slip (paper hinge) and the stops (Fc = 0).
    Here both take one step per sample, so the trajectories are the same
    recurrence (the rig's default 8 steps are test_sampling_*)."""
    from rigctl.sim.fin_structure import rest_state
    ph = FinRigPhysics(RigConfig.from_dict({**d, "fin": {"steps_per_sample": 1}}))
    ph.set_amplifier(True, 10.0)
    ph.set_drive("SIN", 60.0, vpp)
    n = int(0.3 * FS)
    o = ph.advance(n, with_truth=True)
    m, N = ph.rig.model, ph.rig.n
    xr = rest_state(ph.rig, ph.hinge)
    x0 = np.concatenate([xr[:m.n], xr[N:N + m.n], xr[2 * N:2 * N + m.n]])
    t = np.arange(n) / FS
    r = simulate(m, ph.hinge, lambda tt: np.interp(tt, t, o["force_n"]), 1 / FS, n - 1, x0=x0)
    assert r.events > 20 and r.events == ph.events
    assert np.abs(r.phi - o["phi"]).max() < 1e-5 * np.abs(o["phi"]).max()
    assert np.abs(r.ydd[:, 0] - o["tip_a"]).max() < 0.01 * np.abs(o["tip_a"]).max()


def test_free_fin_hangs_on_its_suspension_with_its_own_modes():
    """fixed = false: the three rigid-body modes at suspension_hz, the elastic
    ones the free model's; the dwell FRF is the free fin's accelerance."""
    from rigctl.sim.fin_structure import suspension
    ph = FinRigPhysics(RigConfig.from_dict({**LINEAR, "fin": {"fixed": False, "suspension_hz": 2.0}}))
    fm = ph.rig.model
    Ks = fm.K(K2) + suspension(fm, K2, 2.0)
    import scipy.linalg as la
    f = np.sqrt(np.abs(la.eigh(Ks, fm.M, eigvals_only=True)[:5])) / (2 * np.pi)
    assert np.allclose(f[:3], 2.0, rtol=1e-5)
    assert np.allclose(f[3:5], fm.frequencies_hz(K2, 2), rtol=1e-9)
    ph.set_amplifier(True, 10.0)
    fz = float(f[3])
    H, _ = _dwell(ph, fz, 0.05, settle_s=0.8)
    C = fm.C + 0.02 * np.outer(fm.e, fm.e)
    assert abs(H / accelerance(fm.M, C, Ks, fm.b_tip, fz) - 1) < 5e-3


def test_sampling_filter_is_flat_in_band_and_the_rig_delays_every_channel_alike():
    """identify.fin.sampling: band-limited interpolation and zero-phase
    decimation within 1e-3 of a sine up to 0.4·fs; the causal front end is
    the same filter delayed by DELAY_SAMPLES exactly; steps from the rate."""
    from identify.fin.sampling import (
        DELAY_SAMPLES,
        CausalDecimator,
        decimate,
        interpolate,
        steps_for,
    )
    fs, S, n = 10240.0, 4, 4000
    assert (steps_for(10240.0), steps_for(51200.0), steps_for(1e4)) == (4, 1, 5)
    t, ts = np.arange(n) / fs, np.arange((n - 1) * S + 1) / (S * fs)
    inner = slice(400, -400)
    for f in (50.0, 1000.0, 4000.0):
        x, xs = np.sin(2 * np.pi * f * t), np.sin(2 * np.pi * f * ts)
        assert np.abs(interpolate(x, S) - xs)[S * 400:-S * 400].max() < 1e-3
        assert np.abs(decimate(xs, S) - x)[inner].max() < 1e-3
        c = CausalDecimator(S, 1)
        y = np.concatenate([c.process(xs[:1, None]), c.process(xs[1:777, None]), c.process(xs[777:, None])])[:, 0]
        assert np.abs(y[DELAY_SAMPLES:] - x[:-DELAY_SAMPLES])[inner].max() < 1e-3
    # a mode far above Nyquist (the stiff ringing) is suppressed, not aliased
    assert np.abs(decimate(np.sin(2 * np.pi * 9000.0 * ts), S))[inner].max() < 0.01


def test_bad_steps_per_sample_is_a_one_line_config_error():
    with pytest.raises(ValueError, match="fin.steps_per_sample"):
        RigConfig.from_dict({"fin": {"steps_per_sample": 100}})
