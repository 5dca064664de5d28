"""Simulated fin recordings with one concealed effect, for the checks of
``identify explain --baseline FIN_MODEL`` (tests/test_explain_fin.py,
fixtures/make_fin_recordings.py).

The "true" fin is simulated by its own step loop here: the Newmark
operator and the exact per-branch hinge solve of identify.fin (newmark.py,
events.py), with a second load channel that carries an extra hinge moment
m(φ, φ̇) the Eq. 3 simulator cannot (a cubic spring, a quadratic damper),
taken from the previous step's state (explicit: its lag of one 50 µs step
is far below the effect's own time scale). Matrix changes (a hinge-line
spring, a discrete damper, more modes) change the true model itself;
sensor effects act on the channels. Channels are those of the simulated
rig: force = tip force at B's mid-chord tip node [N], displacement = w
there [m] (laser), acceleration = its w acceleration [m/s²].
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from ..recording import Recording, Segment
from .newmark import operator
from .sampling import decimate, interpolate, steps_for

EFFECTS = ("none", "truncated_mode", "interface_stiffness", "nonproportional_damping",
           "cubic_stiffness", "sensor_delay")


@dataclass
class Drive:
    fs: float = 10000.0
    duration_s: float = 2.0
    level_n: float = 30.0             # tip force rms, N
    band_hz: tuple = (10.0, 3000.0)   # band of the random force
    noise: float = 0.003              # sensor noise std, share of each channel's rms
    oversample: int = 0               # Newmark steps per sample; 0: sampling.steps_for(fs)


def random_force(drive: Drive, seed: int) -> np.ndarray:
    """Band-limited Gaussian tip force (a shaker's random drive) at the samples."""
    from scipy.signal import butter, sosfiltfilt
    n = int(round(drive.duration_s * drive.fs))
    x = np.random.default_rng(seed).standard_normal(n + 400)
    sos = butter(4, [drive.band_hz[0], drive.band_hz[1]], btype="band", fs=drive.fs, output="sos")
    x = sosfiltfilt(sos, x)[200:-200]
    x *= drive.level_n / np.std(x)
    # a short fade-in and -out: the fin starts and ends near rest
    k = int(0.01 * n)
    ramp = 0.5 - 0.5 * np.cos(np.linspace(0, np.pi, k))
    x[:k] *= ramp
    x[-k:] *= ramp[::-1]
    return x


def simulate_true(model, hinge, F_samples, fs, oversample=0, extra_moment=None):
    """Tip w and its acceleration at the samples (low-passed at the step rate
    before decimation, as a digitizer's front end would: identify.fin.sampling),
    and the hinge rotation, for the force at the samples (band-limited
    interpolation between them)."""
    from .events import region, solve_step
    oversample = int(oversample) or steps_for(fs)
    M, e = model.M, model.e
    n = M.shape[0]
    h = 1.0 / (oversample * fs)
    k_ref = hinge.K2
    C = model.C + hinge.C1 * np.outer(e, e)
    K = model.Ks + k_ref * np.outer(e, e)
    op = operator(M, C, K, e, model.b_tip, h)
    ope = operator(M, C, K, e, e, h)             # the extra hinge moment's channel
    ns = oversample * (len(F_samples) - 1)
    F = interpolate(np.asarray(F_samples, float), oversample)
    ip, iv = n - 1, 2 * n - 1
    x = np.zeros(3 * n)
    from .newmark import _elastic_rest
    x[2 * n:] = np.linalg.solve(M, model.b_tip * F[0] - e * (hinge.P + _elastic_rest(hinge, 0.0, k_ref)))
    wp, wv = float(op.w[ip]), float(op.w[iv])
    y = np.empty(ns + 1)
    a = np.empty(ns + 1)
    phi = np.empty(ns + 1)
    b = model.b_tip
    y[0], a[0], phi[0] = b @ x[:n], b @ x[2 * n:], x[ip]
    branch = (region(hinge, x[ip]), 1)
    for k in range(ns):
        p = op.Phi @ x + op.g * F[k + 1]
        if extra_moment is not None:
            p = p + ope.g * (-float(extra_moment(x[ip], x[iv])))
        rho, j, s = solve_step(hinge, k_ref, p[ip], p[iv], wp, wv, hint=branch)
        x = p + op.w * rho
        branch = (j, s)
        y[k + 1], a[k + 1], phi[k + 1] = b @ x[:n], b @ x[2 * n:], x[ip]
    ya = decimate(np.column_stack([y, a]), oversample)
    return ya[:, 0], ya[:, 1], phi[::oversample]


def _node_row(model, node):
    """Reduced-coordinate row of w at a node of B."""
    from ..structure.coupling import recovery_matrix
    from .model import W
    _, gphys, offs = recovery_matrix(model.coupled)
    B = model.coupled.assembly.parts["B"].sub
    return model.T[int(gphys[offs["B"] + B.resolve([int(node), W])])].copy()


def fin_recording(spec, effect: str = "none", amount: float = 0.0, seed: int = 0,
                  drive: Drive = Drive(), source: str = "") -> Recording:
    """A recording of the fin of ``spec`` (a finfile.FinSpec) under a random
    tip force, with one concealed ``effect`` of size ``amount``:

    - truncated_mode: the true fin has ``amount`` more modes of B;
    - interface_stiffness: a hinge-line spring of amount·K2 on φ;
    - nonproportional_damping: a discrete damper on w at B's tip corner
      (not the drive point), amount N·s/m;
    - cubic_stiffness: an extra hinge moment amount·φ³ [N·m/rad³];
    - sensor_delay: the displacement sensor lags by amount seconds.
    """
    if effect not in EFFECTS:
        raise ValueError(f"unknown effect {effect!r}; expected one of {', '.join(EFFECTS)}")
    from .model import build_model
    hinge = spec.hinge
    extra = None
    if effect == "truncated_mode":
        model = build_model(spec.modes_a, spec.modes_b + int(amount), spec.fixed, spec.geometry, spec.zeta)
    else:
        model = spec.build()
    if effect == "interface_stiffness":
        model = replace(model, Ks=model.Ks + amount * hinge.K2 * np.outer(model.e, model.e))
    elif effect == "nonproportional_damping":
        from .geometry import build_fin
        corner = build_fin(model.geometry).tip_b[-1]
        bc = _node_row(model, corner)
        model = replace(model, C=model.C + amount * np.outer(bc, bc))
    elif effect == "cubic_stiffness":
        def extra(p, v, k3=amount):
            return k3 * p ** 3
    F = random_force(drive, seed)
    y, a, _ = simulate_true(model, hinge, F, drive.fs, drive.oversample, extra)
    if effect == "sensor_delay":
        from ..spectral import advance
        y = advance(y, -amount * drive.fs)
    rng = np.random.default_rng(10_000 + seed)
    ch = {}
    for name, x in (("force", F), ("displacement", y), ("acceleration", a)):
        ch[name] = x + drive.noise * np.std(x) * rng.standard_normal(len(x))
    n = len(F)
    return Recording(source=source or f"fin_{effect}_{seed}", sample_rate_hz=drive.fs, channels=ch,
                     segments=[Segment(0, "random", 0, n - 1, target_level=drive.level_n,
                                       achieved_level=float(np.std(F)), level_units="N")],
                     metadata={"fixture": "identify.fin.concealed", "effect": effect, "amount": amount,
                               "seed": seed})
