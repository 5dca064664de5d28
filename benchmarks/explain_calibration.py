"""Calibration of ``identify explain`` on simulated recordings with known
physics: false discoveries, detection, attribution and parameter error, with
a SINDy-style sparse regression (pysindy) on the same recordings beside it.

Issue targets: false discoveries on <= 5 % of recordings with no extra
physics; detection >= 95 % where the concealed effect changes the restoring
moment's RMS by >= 1 %; attribution (first finding = the concealed entry)
>= 90 %.

Recordings. A third are null (Table 1's average hinge and nothing else), the
rest carry exactly one catalogue entry, the entries dealt round-robin and the
whole list shuffled (seeded). Each recording draws, from its own seeded
generator: sensor noise uniform in 0.5..2 % of each channel's RMS, sample
rate 2500 or 5000 Hz, a random order of its 16 segments (the paper's 4
frequencies x 4 levels 0.8, 1.8, 3.4, 6 N*m: inside the gap to well outside
it), and for an effect a target size log-uniform in 0.2..5 % with:

  cubic_stiffness    k3 of random sign
  quadratic_damping  c2 > 0
  hysteresis         Dahl rate kh/Fh log-uniform 100..2000 1/rad, Fh from size
  sensor_delay       displacement channel lags by tau > 0
  parameter_drift    K1, K2, K3 change by a relative amount of random sign,
                     linearly over the recording
  unmodelled_mode    mode log-uniform 100..600 Hz (2 % damping), modal
                     inertia from size

Effect size = RMS of the effect's moment / RMS of the restoring moment
M - J*theta'' over the recorded (sine) samples of the true simulated
trajectory (``simulate_hinge`` on the same drive, from
``stepped_sine_moment``, with the effect). The effect's moment is taken as
exactly what the trajectory shows: M - J*theta'' - Eq.3(theta, theta'), over
samples where the hinge slides and is not at a velocity reversal (there the
friction moment is undetermined); this is the cubic, quadratic, Dahl, drift
moment (K(t) - K0)*elastic, or the wing mode's reaction moment, as the
simulator applied it. For a sensor delay (no physical effect) it is the
moment error the lag causes, K_local(theta)*theta'*tau on the null
trajectory. The parameter that gives the target size is set from the null
trajectory first, so the achieved size is close to, not equal to, the target.

A second, diagnostic size ("perp") is the part of the effect's moment that
the baseline cannot absorb: its residual after least squares on the hinge
baseline's own columns (theta'', 1, theta', sign(theta'), the free-play basis
at the true break points) over the same samples, over the RMS restoring
moment. Much of a mode's reaction is extra inertia, of a delay extra
damping, of a drift the mean stiffness, of a cubic a stiffer K1/K3.

Reported: false-discovery rate on nulls (and what was found); detection over
effects >= 1 % and by size bin (also by perp size); attribution over
detected; parameter relative error (median, 90th pct) per entry over
recordings where the entry was named first; what came first/second when
wrong, and for every miss the truth's own round-1 trial (held-out gain and
sign-flip p against the MIN_GAIN and MAX_P thresholds).

pysindy (benchmark-only dependency: ``pip install pysindy``; skipped if not
importable) on the same recordings and the same prepared samples
(``result.prepared``: cycle-averaged states at the samples explain kept,
weighted per unit as explain weights them). Target: the restoring moment
f = load - J*theta'', J from explain's fitted hinge baseline. Library: a
``PolynomialLibrary(degree=3)`` in (theta, theta') plus a ``CustomLibrary``
sign(theta'), plus the baseline's free-play basis at its fitted break
points. The terms the hinge baseline already has (1, theta', sign(theta'),
the free-play basis, which spans theta) are always kept (projected out
first, Frisch-Waugh); the seven others (theta^2, theta*theta', theta'^2,
theta^3, theta^2*theta', theta*theta'^2, theta'^3) go to ``STLSQ`` with
normalised columns, so its threshold is a term's contribution norm relative
to ||f||. Thresholds 0.02, 0.05, 0.1, 0.2, 0.5, 1 % are all evaluated; the summary also
picks the smallest whose null false-discovery rate is <= 5 % (calibrated on
the same nulls, which favours pysindy). A recording is "detected" when any
term survives; attribution is the largest surviving term by contribution:
  theta^3                    -> cubic_stiffness
  theta'^3                   -> quadratic_damping  (theta'|theta'| is not
                                polynomial: its odd part beyond theta', which
                                the baseline has, is theta'^3)
  theta^2*theta', theta*theta' -> sensor_delay     (a lagging position reads
                                as K_local(theta)*theta'*tau, a stiffness-
                                weighted rate; generous)
  anything else              -> unattributed
hysteresis, parameter_drift and unmodelled_mode have no polynomial signature
here, so pysindy cannot name them by construction; its attribution is
printed over all entries and over the three it can express.

Form-error population (``--population form``): the same design of
recordings from an independent simulator, :mod:`identify.formsim`
(solve_ivp with events; nothing shared with identify.simulate or the
catalogue), whose baseline differs in form from Eq. 3 and whose chain
differs from ours, each recording drawing (seeded) its own departures:
friction law coulomb / stiction / stribeck / tanh / arctan (static over
kinetic 1.1-1.5; Stribeck velocity 0.005-0.05 rad/s, rounding scale
0.001-0.01 rad/s), stops kinked or engaging over 5-25 % of the gap (half of
them), a sigma-delta (sinc^3 + FIR) or analog 4-pole Butterworth anti-alias
chain, an IEPE high-pass on force (0.003-0.03 Hz) and on acceleration
(0.05-0.5 Hz) (half each), a laser low-pass 2-8 kHz with its latency
documented (half); 0.5 s dwells (for time). Effects are aimed on Eq. 3's own
trajectory and their size measured on the form simulator's (the concealed
term's moment from the ODE states). Default 160 recordings = 100 null + 60
with one effect; ``--only null|effect`` and ``--limit`` run it in parts,
``--cache`` keeps the simulated recordings (a second run, e.g. after a
change to explain, only re-runs explain). Extra figures: the share of nulls
whose C1 trend names physics (``identify explain``'s trends), false
discoveries by form departure, and precision: on recordings with exactly
one concealed effect, the share with no second finding. pysindy is not run
on this population.

Run:    nohup /work/venv/bin/python benchmarks/explain_calibration.py > /tmp/explain_calibration.log 2>&1 &
        (360 recordings, ~20-40 min on 2 workers)
Smoke:  /work/venv/bin/python benchmarks/explain_calibration.py --recordings 12
Again:  /work/venv/bin/python benchmarks/explain_calibration.py --summary /tmp/explain_calibration.csv
Form:   .venv/bin/python benchmarks/explain_calibration.py --population form --only null --workers 2
        (100 nulls, ~1 min each per worker on a loaded machine: most of it solve_ivp),
        then --only effect; --summary A.csv B.csv for the whole
"""

from __future__ import annotations

import os

for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_v, "1")

import argparse  # noqa: E402
import functools  # noqa: E402
import csv  # noqa: E402
import multiprocessing as mp  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
import traceback  # noqa: E402
import warnings  # noqa: E402
from collections import Counter  # noqa: E402

import numpy as np  # noqa: E402
from scipy import signal  # noqa: E402

from identify.explain import search as ex  # noqa: E402
from identify.hysteresis import dahl  # noqa: E402
from identify.explain.output import build, physics_name  # noqa: E402
from identify.hinge import paper_hinge, restoring_force, stiffness_basis  # noqa: E402
from identify.simulate import ExtraTerms, simulate_hinge  # noqa: E402
from identify.synthetic import (PAPER_FREQUENCIES_HZ, SensorChain, make_stepped_sine,  # noqa: E402
                                stepped_sine_moment)

ENTRIES = ("cubic_stiffness", "quadratic_damping", "hysteresis", "sensor_delay",
           "parameter_drift", "unmodelled_mode")
LEVELS = (0.8, 1.8, 3.4, 6.0)
N_SEG = len(PAPER_FREQUENCIES_HZ) * len(LEVELS)
NOISE = (0.005, 0.02)
RATES = (2500.0, 5000.0)
SIZE = (0.002, 0.05)
HYST_RATE = (100.0, 2000.0)
MODE_HZ = (100.0, 600.0)
MODE_ZETA = 0.02
THRESHOLD = 0.01          # the 1 % detection threshold of the issue
SIZE_BINS = (0.002, 0.005, 0.01, 0.02, 0.05 + 1e-9)
SINDY_THR = (0.0002, 0.0005, 0.001, 0.002, 0.005, 0.01)
SINDY_NAME = {"q^3": "cubic_stiffness", "qd^3": "quadratic_damping", "q^2 qd": "sensor_delay",
              "q qd": "sensor_delay"}
SINDY_CAN = ("cubic_stiffness", "quadratic_damping", "sensor_delay")
#: (parameter in the finding, ExtraTerms/truth key) per entry; the first is the headline.
PARAMS = {
    "cubic_stiffness": [("k3", "k3")],
    "quadratic_damping": [("c2", "c2")],
    "hysteresis": [("Fh", "Fh"), ("pre_sliding_stiffness", "kh")],
    "sensor_delay": [("delay_s", "tau")],
    "parameter_drift": [("stiffness_change", "stiffness_change")],
    "unmodelled_mode": [("frequency_hz", "mode_hz"), ("modal_inertia", "mode_inertia")],
}


# --------------------------------------------------------------------------
# The recordings
# --------------------------------------------------------------------------

def plan(n, seed, null_share):
    n_null = int(round(n * null_share))
    kinds = ["null"] * n_null + [ENTRIES[k % len(ENTRIES)] for k in range(n - n_null)]
    np.random.default_rng(seed).shuffle(kinds)
    specs = []
    for i, kind in enumerate(kinds):
        r = np.random.default_rng([seed, i])
        spec = dict(i=i, kind=kind, noise=float(r.uniform(*NOISE)), fs=float(r.choice(RATES)),
                    order=[int(v) for v in r.permutation(N_SEG)], noise_seed=100_000 * seed + i,
                    target=float(np.exp(r.uniform(*np.log(SIZE)))),
                    sign=float(r.choice([-1.0, 1.0])),
                    hyst_rate=float(np.exp(r.uniform(*np.log(HYST_RATE)))),
                    mode_hz=float(np.exp(r.uniform(*np.log(MODE_HZ)))))
        if kind == "null":
            spec["target"] = 0.0
        specs.append(spec)
    return specs


def _rms(x):
    return float(np.sqrt(np.mean(np.square(x))))


def _mode_filter(qdd, f_hz, fs):
    """Transmissibility of a base-excited mode applied to the fin's
    acceleration: the reaction per unit modal inertia (approximate, output
    rate; used only to aim at a target size)."""
    w = 2 * np.pi * f_hz
    b, a = signal.bilinear([2 * MODE_ZETA * w, w * w], [1, 2 * MODE_ZETA * w, w * w], fs)
    return signal.lfilter(b, a, qdd)


def local_slope(h, q):
    return np.where(q < h.s1, h.K1, np.where(q < h.s2, h.K2, h.K3))


def design_extra(spec, h, null, moment, labels):
    """The ExtraTerms (or delay) that give about the target size, aimed on
    the null trajectory."""
    fs, kind, tgt = spec["fs"], spec["kind"], spec["target"]
    T = len(moment) / fs
    sel = labels >= 0
    q, qd, qdd = null.theta[sel], null.theta_dot[sel], null.theta_ddot[sel]
    f_rms = _rms(moment[sel] - h.J * qdd)
    truth, extra, delays = {}, None, {}
    if kind == "cubic_stiffness":
        truth["k3"] = spec["sign"] * tgt * f_rms / _rms(q ** 3)
        extra = ExtraTerms(k3=truth["k3"])
    elif kind == "quadratic_damping":
        truth["c2"] = tgt * f_rms / _rms(qd * np.abs(qd))
        extra = ExtraTerms(c2=truth["c2"])
    elif kind == "hysteresis":
        rate = spec["hyst_rate"]
        z = dahl(null.theta, null.theta_dot, rate)[sel]
        truth["Fh"] = tgt * f_rms / _rms(z)
        truth["kh"] = truth["Fh"] * rate
        extra = ExtraTerms(hysteresis_moment=truth["Fh"], hysteresis_stiffness=truth["kh"])
    elif kind == "parameter_drift":
        a, b, c = stiffness_basis(q, h.s1, h.s2)
        t = (np.arange(len(moment)) / fs / T)[sel]
        truth["stiffness_change"] = spec["sign"] * tgt * f_rms / _rms(t * (h.K1 * a + h.K2 * b + h.K3 * c))
        extra = ExtraTerms(stiffness_change=truth["stiffness_change"], drift_duration_s=T)
    elif kind == "unmodelled_mode":
        truth["mode_hz"] = spec["mode_hz"]
        truth["mode_inertia"] = tgt * f_rms / _rms(_mode_filter(null.theta_ddot, spec["mode_hz"], fs)[sel])
        extra = ExtraTerms(mode_frequency_hz=truth["mode_hz"], mode_inertia=truth["mode_inertia"],
                           mode_damping_ratio=MODE_ZETA)
    elif kind == "sensor_delay":
        truth["tau"] = tgt * f_rms / _rms(local_slope(h, q) * qd)
        delays = {"displacement": truth["tau"]}
    return truth, extra, delays


def effect_size(h, traj, moment, labels, kind, truth):
    """(size, perp size) of the effect on its true trajectory."""
    q, qd, qdd = traj.theta, traj.theta_dot, traj.theta_ddot
    f = moment - h.J * qdd
    if kind == "sensor_delay":
        e = local_slope(h, q) * qd * truth["tau"]
        ok = labels >= 0
    else:
        e = f - restoring_force(h, q, qd)
        rev = np.r_[False, np.sign(qd[1:]) != np.sign(qd[:-1])]
        rev = np.convolve(rev.astype(float), np.ones(3), mode="same") > 0
        ok = (labels >= 0) & ~traj.stuck & ~rev & (qd != 0)
    a, b, c = stiffness_basis(q[ok], h.s1, h.s2)
    B = np.column_stack([qdd[ok], np.ones(ok.sum()), qd[ok], np.sign(qd[ok]), a, b, c])
    r = e[ok] - B @ np.linalg.lstsq(B, e[ok], rcond=None)[0]
    return _rms(e[ok]) / _rms(f[ok]), _rms(r) / _rms(f[ok])


# --------------------------------------------------------------------------
# pysindy on the same prepared samples
# --------------------------------------------------------------------------

def sindy(res):
    """Per threshold: the surviving extra terms with their contribution
    norms over ||f|| (largest first), or None if pysindy is unavailable."""
    try:
        import pysindy as ps
    except Exception:                                   # noqa: BLE001
        return None
    pr = res.prepared
    q, qd, qdd = (pr.ctx.stack(a) for a in ("q", "qd", "qdd"))
    J = res.baseline.coef["J"]
    s1, s2 = res.baseline.nl["freeplay"]
    f = pr.y - J * qdd
    sw = np.sqrt(pr.w) if pr.w is not None else np.ones(len(f))
    X = np.column_stack([q, qd])
    poly = ps.PolynomialLibrary(degree=3, include_bias=True).fit(X)
    pnames = poly.get_feature_names(["q", "qd"])
    sgn = ps.CustomLibrary(library_functions=[lambda x: np.sign(x)],
                           function_names=[lambda x: f"sign({x})"]).fit(qd[:, None])
    a, b, c = stiffness_basis(q, s1, s2)
    Theta = np.column_stack([np.asarray(poly.transform(X)), np.asarray(sgn.transform(qd[:, None])),
                             a, b, c])
    names = pnames + sgn.get_feature_names(["qd"]) + ["fp_a", "fp_b", "fp_c"]
    held = [names.index(n) for n in ("1", "qd", "sign(qd)", "fp_a", "fp_b", "fp_c")]
    extra = [k for k, n in enumerate(names) if k not in held and n != "q"]
    Bw, Ew, fw = Theta[:, held] * sw[:, None], Theta[:, extra] * sw[:, None], f * sw
    G = np.linalg.lstsq(Bw, np.column_stack([fw, Ew]), rcond=None)[0]
    R = np.column_stack([fw, Ew]) - Bw @ G
    fr, Er = R[:, 0], R[:, 1:]
    fn = float(np.linalg.norm(fw))
    cn = np.linalg.norm(Er, axis=0)
    out = {}
    for thr in SINDY_THR:
        opt = ps.STLSQ(threshold=thr * fn, normalize_columns=True)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            opt.fit(Er, fr[:, None])
        coef = np.asarray(opt.coef_).ravel()
        contrib = np.abs(coef) * cn / fn
        keep = [(names[extra[k]], float(contrib[k])) for k in np.argsort(-contrib) if coef[k] != 0]
        out[thr] = keep
    return out


def sindy_label(terms):
    if not terms:
        return ""
    return SINDY_NAME.get(terms[0][0], "unattributed")



# --------------------------------------------------------------------------
# The form-error population: an independent simulator (identify.formsim)
# whose baseline differs in form from Eq. 3 and whose chain differs from ours
# --------------------------------------------------------------------------

FORM_LAWS = ("coulomb", "stiction", "stribeck", "tanh", "arctan")
FORM_DWELL_S = 0.5          # recorded part of each dwell (shorter than the paper's, for time)
GAP = 0.0194 + 0.0048       # s2 - s1 of Table 1's average hinge [rad]


def form_plan(n, seed, null_share):
    """Recordings of the form population: each draws its own departures
    from Eq. 3 and from our chain (seeded per recording)."""
    n_null = int(round(n * null_share))
    kinds = ["null"] * n_null + [ENTRIES[k % len(ENTRIES)] for k in range(n - n_null)]
    np.random.default_rng([seed, 7]).shuffle(kinds)
    specs = []
    for i, kind in enumerate(kinds):
        r = np.random.default_rng([seed, 7, i])
        law = str(r.choice(FORM_LAWS))
        spec = dict(population="form", i=i, kind=kind, noise=float(r.uniform(*NOISE)),
                    fs=float(r.choice(RATES)), order=[int(v) for v in r.permutation(N_SEG)],
                    noise_seed=200_000 * seed + i,
                    target=0.0 if kind == "null" else float(np.exp(r.uniform(*np.log(SIZE)))),
                    sign=float(r.choice([-1.0, 1.0])),
                    hyst_rate=float(np.exp(r.uniform(*np.log(HYST_RATE)))),
                    mode_hz=float(np.exp(r.uniform(*np.log(MODE_HZ)))),
                    law=law,
                    # static over kinetic friction, and the law's velocity scale [rad/s]
                    fs_ratio=float(r.uniform(1.1, 1.5)) if law in ("stiction", "stribeck") else 1.0,
                    vs=(float(np.exp(r.uniform(np.log(0.005), np.log(0.05)))) if law == "stribeck" else
                        float(np.exp(r.uniform(np.log(0.001), np.log(0.01)))) if law in ("tanh", "arctan")
                        else 0.0),
                    stop_width=float(r.uniform(0.05, 0.25) * GAP) if r.random() < 0.5 else 0.0,
                    adc=str(r.choice(["sigma_delta", "analog"])),
                    iepe_force=float(np.exp(r.uniform(np.log(0.003), np.log(0.03)))) if r.random() < 0.5 else 0.0,
                    iepe_acc=float(np.exp(r.uniform(np.log(0.05), np.log(0.5)))) if r.random() < 0.5 else 0.0,
                    laser_lp=float(np.exp(r.uniform(np.log(2000.0), np.log(8000.0)))) if r.random() < 0.5 else 0.0)
        specs.append(spec)
    return specs


def form_recording(spec, cache=None):
    """(recording, truth, size) for one spec, from the cache when there."""
    import pickle

    path = None
    if cache:
        path = os.path.join(cache, f"form_{spec['noise_seed']}_{spec['kind']}.pkl")
        if os.path.exists(path):
            with open(path, "rb") as fh:
                return pickle.load(fh)
    from identify import formsim as F

    h0 = paper_hinge()
    fs, kind = spec["fs"], spec["kind"]
    drive = F.stepped_sine(PAPER_FREQUENCIES_HZ, LEVELS, order=spec["order"],
                           min_duration_s=FORM_DWELL_S, settle_s=0.2, rest_s=0.1)
    n = int(np.floor(drive.duration_s * fs))
    moment = drive.vector(np.arange(n) / fs)
    labels = np.full(n, -1)
    for k, _, ta, tb, _, _ in drive.segments:
        labels[int(np.ceil(ta * fs)):int(np.floor(tb * fs))] = k
    truth, conc = {}, F.Concealed()
    if kind != "null":
        # Aimed on Eq. 3's own trajectory (the project's simulator, fast):
        # the achieved size is measured on the form simulator's below.
        aim = simulate_hinge(moment, fs, h0, oversample=4)
        truth, extra, delays = design_extra(spec, h0, aim, moment, labels)
        e = extra or ExtraTerms()
        conc = F.Concealed(k3=e.k3, c2=e.c2, dahl_moment=e.hysteresis_moment,
                           dahl_stiffness=e.hysteresis_stiffness, drift=e.stiffness_change,
                           mode_hz=e.mode_frequency_hz, mode_inertia=e.mode_inertia,
                           mode_zeta=e.mode_damping_ratio, delay_s=dict(delays))
    hinge = F.FormHinge.from_params(h0, friction=spec["law"], Fs=spec["fs_ratio"] * h0.Fc,
                                    vs=spec["vs"], stop_width=spec["stop_width"])
    iepe = {k: v for k, v in (("force", spec["iepe_force"]), ("acceleration", spec["iepe_acc"])) if v}
    laser = min(spec["laser_lp"], 0.4 * fs * 8)
    chain = F.FormChain(adc=spec["adc"], iepe_hz=iepe, laser_lp_hz=laser, noise_frac=spec["noise"])
    rec, tr = F.simulate(hinge, drive, sample_rate_hz=fs, oversample=8, chain=chain, concealed=conc,
                         seed=spec["noise_seed"], return_truth=True, source=f"<formsim #{spec['i']}>",
                         rtol=1e-6)
    sel = tr["labels"] >= 0
    f = tr["moment"] - h0.J * tr["angular_acceleration"]
    if kind == "sensor_delay":
        e = local_slope(h0, tr["angle"]) * tr["angular_velocity"] * truth["tau"]
    else:
        e = tr["effect"]
    size = _rms(e[sel]) / _rms(f[sel]) if kind != "null" else 0.0
    out = (rec, truth, size)
    if path:
        tmp = f"{path}.{os.getpid()}.tmp"
        with open(tmp, "wb") as fh:
            pickle.dump(out, fh)
        os.replace(tmp, path)
    return out


FORM_KEYS = ("law", "fs_ratio", "vs", "stop_width", "adc", "iepe_force", "iepe_acc", "laser_lp")


def _run_form(spec, cache=None, trends=True):
    t = time.perf_counter()
    rec, truth, size = form_recording(spec, cache)
    row = {k: spec[k] for k in ("i", "kind", "noise", "fs", "noise_seed", "target") + FORM_KEYS}
    row["population"] = "form"
    row["order"] = " ".join(map(str, spec["order"]))
    row["sim_s"] = time.perf_counter() - t
    row.update(size=size, perp=float("nan"))
    for k, v in truth.items():
        row["true_" + k] = v
    _explain_row(row, rec, spec["kind"], truth, trends=trends, sindy_too=False)
    return row


def _explain_row(row, rec, kind, truth, *, trends, sindy_too):
    t = time.perf_counter()
    res = ex.explain(rec)
    row["explain_s"] = time.perf_counter() - t
    d = build(res)
    F = d["findings"]
    names = [x["physics"] for x in F]
    row["baseline_nrmse"] = d["baseline"]["nrmse"]
    row["n_units"] = res.prepared.n_units
    row["findings"] = ";".join(names)
    row["gains"] = ";".join(f"{x['heldout_gain']:.4f}" for x in F)
    row["p_values"] = ";".join(f"{x['p_value']:.3g}" for x in F)
    row["first"] = names[0] if names else ""
    row["second"] = names[1] if len(names) > 1 else ""
    if kind == "sensor_delay" and names and names[0] == "sensor_delay":
        row["delay_channel"] = F[0]["parameters"]["channel"]
    hit = next((x for x in F if x["physics"] == kind), None) if kind != "null" else None
    for pname, tkey in PARAMS.get(kind, []):
        if hit is not None and pname in hit["parameters"]:
            est = float(hit["parameters"][pname])
            row["est_" + pname] = est
            row["relerr_" + pname] = abs(est - truth[tkey]) / abs(truth[tkey])
    r1 = sorted(res.trials[0], key=lambda tr: -tr.gain) if res.trials else []
    for k, tr in enumerate(r1[:2], 1):
        row[f"r1_top{k}"] = physics_name(tr.term)
        row[f"r1_top{k}_gain"] = tr.gain
        row[f"r1_top{k}_p"] = tr.p
    if kind != "null":
        want = "sensor_delay:displacement" if kind == "sensor_delay" else kind
        for rank, tr in enumerate(r1, 1):
            if tr.term == want:
                row.update(r1_truth_rank=rank, r1_truth_gain=tr.gain, r1_truth_p=tr.p)
                break
    if trends:
        # As `identify explain` reports it (identify/commands/explain.py): the C1 trend over frequency.
        from identify.trends import frequency_trends

        import inspect

        t = time.perf_counter()
        # Newer engines let the trend name physics only when the final model
        # holds the term: give it the result, as `identify explain` does.
        if "result" in inspect.signature(frequency_trends).parameters:
            tr = frequency_trends(rec, result=res)
        else:
            tr = frequency_trends(rec)
        row["trends_s"] = time.perf_counter() - t
        if tr is not None:
            row["trend_indicates"] = tr.get("indicates") or ""
            row["trend_exponent"] = tr.get("exponent")
            row["trend_exponent_se"] = tr.get("exponent_stderr")
    if sindy_too:
        sd = sindy(res)
        if sd is not None:
            for thr, terms in sd.items():
                row[f"sindy_{thr:g}"] = ";".join(f"{n}:{c:.4f}" for n, c in terms)
    return res

# --------------------------------------------------------------------------
# One recording
# --------------------------------------------------------------------------

def run_one(spec, cache=None, trends=False):
    try:
        if spec.get("population") == "form":
            return _run_form(spec, cache, trends), None
        return _run(spec, trends), None
    except Exception:                                   # noqa: BLE001
        return spec, traceback.format_exc(limit=4)


def _run(spec, trends=False):
    h = paper_hinge()
    fs, kind = spec["fs"], spec["kind"]
    moment, labels, _ = stepped_sine_moment(PAPER_FREQUENCIES_HZ, LEVELS, fs, order=spec["order"])
    null = simulate_hinge(moment, fs, h, oversample=4)
    row = {k: spec[k] for k in ("i", "kind", "noise", "fs", "noise_seed", "target")}
    row["order"] = " ".join(map(str, spec["order"]))
    truth, extra, delays = {}, None, {}
    size = perp = 0.0
    if kind != "null":
        truth, extra, delays = design_extra(spec, h, null, moment, labels)
        traj = null if extra is None else simulate_hinge(moment, fs, h, oversample=4, extra=extra)
        size, perp = effect_size(h, traj, moment, labels, kind, truth)
    row.update(size=size, perp=perp)
    for k, v in truth.items():
        row["true_" + k] = v
    rec = make_stepped_sine(params=h, levels=LEVELS, sample_rate_hz=fs,
                            chain=SensorChain(noise_frac=spec["noise"], delays_s=delays),
                            extra=extra, seed=spec["noise_seed"], order=spec["order"])
    row["population"] = "own"
    _explain_row(row, rec, kind, truth, trends=trends, sindy_too=True)
    return row


# --------------------------------------------------------------------------
# Summary
# --------------------------------------------------------------------------

def wilson(k, n, z=1.96):
    if n == 0:
        return (float("nan"), float("nan"))
    p = k / n
    den = 1 + z * z / n
    c = (p + z * z / (2 * n)) / den
    hw = z * np.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / den
    return max(0.0, c - hw), min(1.0, c + hw)


def rate(k, n):
    if n == 0:
        return "   -/0   "
    lo, hi = wilson(k, n)
    return f"{k}/{n} = {100 * k / n:.0f} % [{100 * lo:.0f}-{100 * hi:.0f}]"


def _num(v):
    if v is None or v == "":
        return None
    try:
        return float(v)
    except (TypeError, ValueError):
        return v


def _sindy_terms(s):
    if not s:
        return []
    out = []
    for part in str(s).split(";"):
        n, c = part.rsplit(":", 1)
        out.append((n, float(c)))
    return out


def summarize(rows, out=print):
    text = {"kind", "findings", "first", "second", "order", "gains", "p_values", "delay_channel",
            "r1_top1", "r1_top2", "population", "law", "adc", "trend_indicates"}
    rows = [{k: v if k in text or k.startswith("sindy_") else _num(v) for k, v in r.items()}
            for r in rows]
    for r in rows:
        for k in ("first", "second", "findings"):
            r[k] = r.get(k) or ""
    nulls = [r for r in rows if r["kind"] == "null"]
    effs = [r for r in rows if r["kind"] != "null"]
    big = [r for r in effs if r["size"] >= THRESHOLD]

    out("")
    out("== identify explain ==")
    fd = [r for r in nulls if r["first"]]
    out(f"false discoveries on nulls: {rate(len(fd), len(nulls))}   (target <= 5 %)")
    if fd:
        out("  found on nulls: " + ", ".join(f"{k} x{v}" for k, v in Counter(r["first"] for r in fd).most_common()))
        for r in fd:
            out(f"    #{int(r['i'])}: {r['findings']} gain {r['gains']} p {r['p_values']} "
                f"(noise {100 * r['noise']:.2f} %, {r['fs']:g} Hz)")
    if any("trend_exponent" in r for r in nulls):
        tn = [r for r in nulls if r.get("trend_indicates")]
        out(f"trend names physics on nulls: {rate(len(tn), len(nulls))}   (target <= 5 %)"
            + (" (" + ", ".join(f"{k} x{v}" for k, v in Counter(r['trend_indicates'] for r in tn).most_common())
               + ")" if tn else ""))
        ex_ = [r["trend_exponent"] for r in nulls if r.get("trend_exponent") is not None]
        z_ = [r["trend_exponent"] / r["trend_exponent_se"] for r in nulls
              if r.get("trend_exponent") is not None and r.get("trend_exponent_se")]
        if ex_:
            out(f"  C1 trend exponent on nulls: median {np.median(ex_):+.3f}, "
                f"|exponent| > 2 SE on {sum(abs(z) > 2 for z in z_)}/{len(z_)}")
    if any(r.get("population") == "form" for r in nulls) and nulls:
        out("false discoveries on nulls by form departure:")

        def cat(name, fn):
            groups = {}
            for r in nulls:
                groups.setdefault(fn(r), []).append(r)
            out(f"  {name:12s} " + "; ".join(f"{k}: {rate(sum(bool(x['first']) for x in g), len(g))}"
                                            for k, g in sorted(groups.items())))
        cat("friction", lambda r: r.get("law"))
        cat("stops", lambda r: "smooth" if (r.get("stop_width") or 0) > 0 else "kink")
        cat("adc", lambda r: r.get("adc"))
        cat("iepe force", lambda r: "yes" if (r.get("iepe_force") or 0) > 0 else "no")
        cat("iepe acc", lambda r: "yes" if (r.get("iepe_acc") or 0) > 0 else "no")
        cat("laser lp", lambda r: "yes" if (r.get("laser_lp") or 0) > 0 else "no")
    det = [r for r in big if r["first"]]
    named = [r for r in big if r["first"] == r["kind"]]
    out(f"detection, effects >= 1 %:  {rate(len(det), len(big))}   (target >= 95 %)")
    att_all = [r for r in effs if r["first"]]
    out(f"attribution over detected, effects >= 1 %: {rate(len(named), len(det))}   (target >= 90 %)")
    out(f"attribution over detected, all sizes:      "
        f"{rate(sum(r['first'] == r['kind'] for r in att_all), len(att_all))}")
    out(f"named first (detected and right), >= 1 %:  {rate(len(named), len(big))}")
    if effs:
        alone = [r for r in effs if not r["second"]]
        dn = [r for r in effs if r["first"]]
        out(f"precision: no second finding on recordings with exactly one concealed effect: "
            f"{rate(len(alone), len(effs))}   (target >= 95 %); over detected ones: "
            f"{rate(sum(not r['second'] for r in dn), len(dn))}")
    extra = [r for r in effs if r["first"] == r["kind"] and r["second"]]
    out(f"effect recordings named right with a further finding: {len(extra)}"
        + (" (" + ", ".join(f"{k} x{v}" for k, v in Counter(r['second'] for r in extra).most_common()) + ")"
           if extra else ""))

    def by_bins(key, label):
        out(f"by {label}:")
        out("  bin (%)        n   detected              named first")
        for lo, hi in zip(SIZE_BINS[:-1], SIZE_BINS[1:]):
            b = [r for r in effs if lo <= r[key] < hi]
            out(f"  {100 * lo:4.1f}-{100 * min(hi, SIZE_BINS[-1]):4.1f}  {len(b):4d}   "
                f"{rate(sum(bool(r['first']) for r in b), len(b)):20s}  "
                f"{rate(sum(r['first'] == r['kind'] for r in b), len(b))}")
        b = [r for r in effs if r[key] < SIZE_BINS[0]]
        if b:
            out(f"  <{100 * SIZE_BINS[0]:.1f}       {len(b):4d}   "
                f"{rate(sum(bool(r['first']) for r in b), len(b)):20s}  "
                f"{rate(sum(r['first'] == r['kind'] for r in b), len(b))}")
    by_bins("size", "size (effect RMS / restoring RMS)")
    by_bins("perp", "perp size (part the baseline cannot absorb)")

    out("per entry (>= 1 % unless said):")
    out("  entry              n  n>=1%  detected>=1%        attr|det>=1%        "
        "attr|det all   size range (%)   perp/size")
    for e in ENTRIES:
        re_ = [r for r in effs if r["kind"] == e]
        b = [r for r in re_ if r["size"] >= THRESHOLD]
        db = [r for r in b if r["first"]]
        da = [r for r in re_ if r["first"]]
        sz = [r["size"] for r in re_]
        ratio = [r["perp"] / r["size"] for r in re_ if r["size"] > 0]
        out(f"  {e:18s} {len(re_):2d}  {len(b):4d}   {rate(len(db), len(b)):20s} "
            f"{rate(sum(r['first'] == e for r in db), len(db)):20s} "
            f"{sum(r['first'] == e for r in da)}/{len(da):<3d}  "
            f"{100 * min(sz, default=0):.2f}-{100 * max(sz, default=0):.2f}      "
            f"{np.median(ratio) if ratio else float('nan'):.2f}")
    out("parameter relative error (recordings where the entry was named first): median / 90th pct")
    for e in ENTRIES:
        ok = [r for r in effs if r["kind"] == e and r["first"] == e]
        parts = []
        for pname, _ in PARAMS[e]:
            v = np.array([r["relerr_" + pname] for r in ok if r.get("relerr_" + pname) is not None])
            vb = np.array([r["relerr_" + pname] for r in ok if r.get("relerr_" + pname) is not None
                           and r["size"] >= THRESHOLD])
            if len(v):
                parts.append(f"{pname} {100 * np.median(v):.1f} % / {100 * np.percentile(v, 90):.1f} % "
                             f"(n={len(v)}; >=1 %: "
                             + (f"{100 * np.median(vb):.1f} / {100 * np.percentile(vb, 90):.1f} %, n={len(vb)})"
                                if len(vb) else "n=0)"))
        extra_txt = ""
        if e == "sensor_delay":
            ch = Counter(r.get("delay_channel") or "?" for r in ok)
            extra_txt = "; channel " + ", ".join(f"{k} x{v}" for k, v in ch.items())
        out(f"  {e:18s} " + ("; ".join(parts) if parts else "none named") + extra_txt)
    def what(r):
        t = {k[5:]: v for k, v in r.items() if k.startswith("true_") and v is not None}
        return ", ".join(f"{k} {v:.3g}" for k, v in t.items())

    wrong = [r for r in effs if r["first"] and r["first"] != r["kind"]]
    out(f"wrong first finding: {len(wrong)}")
    for r in sorted(wrong, key=lambda r: (r["kind"], -r["size"])):
        out(f"  {r['kind']:18s} ({what(r)}) size {100 * r['size']:.2f} % (perp {100 * r['perp']:.2f} %) -> "
            f"{r['findings']}  gains {r['gains']}; truth in round 1: rank {_i(r.get('r1_truth_rank'))} "
            f"gain {_f(r.get('r1_truth_gain'))} p {_f(r.get('r1_truth_p'))}")
    miss = [r for r in big if not r["first"]]
    out(f"missed effects >= 1 %: {len(miss)}")
    for r in sorted(miss, key=lambda r: (r["kind"], -r["size"])):
        out(f"  {r['kind']:18s} ({what(r)}) size {100 * r['size']:.2f} % (perp {100 * r['perp']:.2f} %), "
            f"noise {100 * r['noise']:.2f} %, {r['fs']:g} Hz: truth's round-1 gain "
            f"{_f(r.get('r1_truth_gain'))} (needs >= {ex.MIN_GAIN:g}), p {_f(r.get('r1_truth_p'))} "
            f"(needs <= {ex.MAX_P:g}), rank {_i(r.get('r1_truth_rank'))}; best was "
            f"{r.get('r1_top1')} gain {_f(r.get('r1_top1_gain'))}")
    t = [r["explain_s"] for r in rows if r.get("explain_s") is not None]
    if t:
        out(f"explain time per recording: median {np.median(t):.1f} s, max {np.max(t):.1f} s")

    keys = [f"sindy_{thr:g}" for thr in SINDY_THR]
    if not any(k in r for r in rows for k in keys):
        out("\n== pysindy: not run (not importable) ==")
        return
    out("")
    out("== pysindy (STLSQ, poly deg 3 in (theta, theta') + sign(theta'), baseline terms held) ==")
    out("  thr(%)  FDR nulls            detected >=1%        attr|det >=1%        named>=1% "
        "(all entries)   named>=1% (cubic/quad/delay)")
    calib = None
    for thr, k in zip(SINDY_THR, keys):
        lab = {r["i"]: sindy_label(_sindy_terms(r.get(k))) for r in rows}
        fdn = sum(bool(lab[r["i"]]) for r in nulls)
        d = [r for r in big if lab[r["i"]]]
        nm = [r for r in big if lab[r["i"]] == r["kind"]]
        can = [r for r in big if r["kind"] in SINDY_CAN]
        out(f"  {100 * thr:5.2f}   {rate(fdn, len(nulls)):20s} {rate(len(d), len(big)):20s} "
            f"{rate(len(nm), len(d)):20s} {rate(len(nm), len(big)):22s} "
            f"{rate(sum(lab[r['i']] == r['kind'] for r in can), len(can))}")
        if calib is None and nulls and fdn / len(nulls) <= 0.05:
            calib = (thr, k)
    if calib is None:
        out("  no threshold keeps pysindy's null false discoveries <= 5 %")
        return
    thr, k = calib
    lab = {r["i"]: sindy_label(_sindy_terms(r.get(k))) for r in rows}
    out(f"calibrated threshold {100 * thr:g} % (smallest with null FDR <= 5 %), side by side, effects >= 1 %:")
    out("  entry              n>=1%  explain named first     pysindy named first    pysindy's label")
    for e in ENTRIES:
        b = [r for r in big if r["kind"] == e]
        out(f"  {e:18s} {len(b):4d}   {rate(sum(r['first'] == e for r in b), len(b)):22s}  "
            f"{rate(sum(lab[r['i']] == e for r in b), len(b)):22s} "
            + ", ".join(f"{v or 'none'} x{c}" for v, c in Counter(lab[r['i']] for r in b).most_common()))
    out(f"  {'all':18s} {len(big):4d}   {rate(len(named), len(big)):22s}  "
        f"{rate(sum(lab[r['i']] == r['kind'] for r in big), len(big)):22s}")
    nn = Counter(lab[r["i"]] or "none" for r in nulls)
    out("  pysindy on nulls: " + ", ".join(f"{k_} x{v}" for k_, v in nn.most_common()))


def _f(v):
    return "-" if v is None or v == "" else f"{float(v):.3g}"


def _i(v):
    return "-" if v is None or v == "" else f"{int(float(v))}"


def write_csv(rows, path):
    keys = []
    for r in rows:
        for k in r:
            if k not in keys:
                keys.append(k)
    tmp = f"{path}.tmp"
    with open(tmp, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=keys)
        w.writeheader()
        for r in rows:
            w.writerow(r)
    os.replace(tmp, path)


def read_rows(paths) -> list:
    """The rows of saved per-recording CSVs (``--summary``), in order."""
    rows = []
    for path in paths:
        with open(path, newline="") as fh:
            rows += list(csv.DictReader(fh))
    return rows


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--population", choices=("own", "form"), default="own",
                    help="own: the project's simulator (identify.synthetic); form: the independent "
                    "form-error simulator (identify.formsim) with form-different baselines and chains")
    ap.add_argument("--n", "--recordings", dest="n", type=int, default=None,
                    help="total recordings (default: own 360 = 120 null + 240 with one effect; "
                    "form 160 = 100 null + 60 with one effect)")
    ap.add_argument("--null-share", type=float, default=None,
                    help="share of nulls (default: own 1/3, form 0.625)")
    ap.add_argument("--workers", "--jobs", dest="workers", type=int, default=2)
    ap.add_argument("--scheduler", metavar="local|tcp://HOST:PORT", default=None,
                    help="run through identify.batch's Dask machinery: a local cluster of "
                         "--workers workers, or a running scheduler (default: a fork pool)")
    ap.add_argument("--seed", type=int, default=2024)
    ap.add_argument("--only", choices=("null", "effect"), default=None,
                    help="run only the nulls or only the effect recordings of the plan (runs in parts)")
    ap.add_argument("--limit", type=int, default=None,
                    help="run only the first LIMIT recordings of the plan (after --only)")
    ap.add_argument("--trends", action=argparse.BooleanOptionalAction, default=None,
                    help="also run the C1 frequency trend as `identify explain` reports it "
                    "(default: on for form, off for own)")
    ap.add_argument("--cache", default="/tmp/formsim_cache",
                    help="directory for the form population's simulated recordings (reused by a "
                    "second run, e.g. after a change to explain); '' for none")
    ap.add_argument("--out", default=None, help="per-recording rows (CSV; default "
                    "/tmp/explain_calibration[_form].csv)")
    ap.add_argument("--summary", metavar="CSV", nargs="+", help="only print the summary of saved CSV(s)")
    args = ap.parse_args(argv)
    sys.stdout.reconfigure(line_buffering=True)
    if args.summary:
        summarize(read_rows(args.summary))
        return 0
    form = args.population == "form"
    n = args.n if args.n is not None else (160 if form else 360)
    share = args.null_share if args.null_share is not None else (0.625 if form else 1 / 3)
    trends = args.trends if args.trends is not None else form
    out_path = args.out or ("/tmp/explain_calibration_form.csv" if form else "/tmp/explain_calibration.csv")
    specs = form_plan(n, args.seed, share) if form else plan(n, args.seed, share)
    if args.only == "null":
        specs = [s for s in specs if s["kind"] == "null"]
    elif args.only == "effect":
        specs = [s for s in specs if s["kind"] != "null"]
    if args.limit is not None:
        specs = specs[:args.limit]
    cache = args.cache if form else None
    if cache:
        os.makedirs(cache, exist_ok=True)
    n_null = sum(s["kind"] == "null" for s in specs)
    try:
        import pysindy
        sindy_txt = f"pysindy {pysindy.__version__}" if not form else "pysindy not run (form population)"
    except Exception:                                   # noqa: BLE001
        sindy_txt = "pysindy NOT available (skipped)"
    what = ("form-error population (identify.formsim: friction law of " + "/".join(FORM_LAWS)
            + ", stops kinked or smooth, sigma-delta or analog AA, IEPE high-pass, laser low-pass; "
            f"{FORM_DWELL_S:g} s dwells)") if form else "own simulator"
    print(f"explain calibration, {what}: {len(specs)} recordings ({n_null} null, {len(specs) - n_null} "
          f"with one effect), seed {args.seed}; {len(PAPER_FREQUENCIES_HZ)} frequencies x levels {LEVELS} "
          f"N*m, noise {100 * NOISE[0]:g}-{100 * NOISE[1]:g} %, fs {RATES}, random segment order, effect "
          f"size log-uniform {100 * SIZE[0]:g}-{100 * SIZE[1]:g} %; MIN_GAIN {ex.MIN_GAIN:g}, MAX_P "
          f"{ex.MAX_P:g}; trends {'on' if trends else 'off'}; {sindy_txt}; {args.workers} worker(s)")
    t0 = time.perf_counter()
    rows, failures = [], []
    from concurrent.futures import ProcessPoolExecutor, as_completed

    def finish(k, row, err):
        if err is not None:
            failures.append((row["i"], row["kind"], err))
        else:
            rows.append(row)
        if k % 10 == 0 or k == len(specs):
            el = time.perf_counter() - t0
            print(f"  {k}/{len(specs)} recordings, {el:.0f} s, eta {el / k * (len(specs) - k):.0f} s",
                  file=sys.stderr, flush=True)
            write_csv(sorted(rows, key=lambda r: r["i"]), out_path)

    if args.scheduler:
        # The same submission, retries and KilledWorker handling as identify
        # batch (identify.batch.engine), so the calibration runs on any Dask
        # cluster; a task that never came back is a failure row like any other.
        from identify.batch.engine import cluster_client, completed
        with cluster_client(None if args.scheduler == "local" else args.scheduler,
                            args.workers) as client:
            for k, (spec, res, err) in enumerate(
                    completed(client, functools.partial(run_one, cache=cache, trends=trends),
                              specs, retries=0), 1):
                finish(k, *(res if err is None else (spec, err)))
    elif args.workers > 1:
        with ProcessPoolExecutor(args.workers, mp_context=mp.get_context("fork")) as pool:
            futs = [pool.submit(run_one, s, cache, trends) for s in specs]
            for k, fu in enumerate(as_completed(futs), 1):
                finish(k, *fu.result())
    else:
        for k, s in enumerate(specs, 1):
            finish(k, *run_one(s, cache, trends))
    rows.sort(key=lambda r: r["i"])
    write_csv(rows, out_path)
    el = time.perf_counter() - t0
    print(f"ran {len(rows)} recordings in {el:.0f} s ({el * args.workers / max(len(specs), 1):.1f} s per "
          f"recording per worker); {len(failures)} failed; rows in {out_path}")
    for i, kind, err in failures[:5]:
        print(f"  failed #{i} ({kind}): {err.strip().splitlines()[-1]}")
    if rows:
        summarize(rows)
    return 0


if __name__ == "__main__":
    sys.exit(main())
