"""identify explain on both cores gives what one process gives: a round's
candidates in forked workers, the same trials, findings and numbers; and
the chained Dahl state is the per-run loop's to the last bit."""

import json

import numpy as np
from scipy import signal

from identify import hysteresis as hy
from identify.explain import explain, parallel
from identify.explain.output import build
from identify.hinge import paper_hinge
from identify.recording import Recording, Segment
from identify.simulate import simulate_hinge
from identify.spectral import advance


def _random_record(n=40_000, fs=5000.0, seed=3, lag_samples=1.0):
    """Band-limited random drive 2-80 Hz through the paper's hinge, 1 %
    noise, the displacement lagging by ``lag_samples``: a raw record long
    enough for a parallel round, with one finding (the delay)."""
    b, a = signal.butter(4, [2.0, 80.0], btype="bandpass", fs=fs)
    m = signal.filtfilt(b, a, np.random.default_rng(seed).normal(size=n))
    m *= 3.0 / np.std(m)
    r = simulate_hinge(m, fs, paper_hinge(), oversample=4)
    L = 0.1
    rng = np.random.default_rng(seed + 1)
    ch = {"force": m / L, "displacement": advance(r.theta * L, -lag_samples), "acceleration": r.theta_ddot * L}
    ch = {k: v + rng.normal(0, 0.01 * np.std(v), n) for k, v in ch.items()}
    return Recording(source="<random>", sample_rate_hz=fs, channels=ch, arm_length_m=L,
                     segments=[Segment(index=0, kind="random", first=0, last=n - 1)])


def test_both_cores_give_what_one_process_gives():
    rec = _random_record()
    one = explain(rec, workers=1)
    assert len(one.prepared.y) >= parallel.PARALLEL_MIN_KEPT    # the parallel path runs
    two = explain(rec, workers=2)
    d1, d2 = build(one), build(two)
    assert [f["physics"] for f in d1["findings"]] == ["sensor_delay"], d1["findings"]
    assert json.dumps(d1, sort_keys=True, default=str) == json.dumps(d2, sort_keys=True, default=str)
    for r1, r2 in zip(one.trials, two.trials):
        assert [t.term for t in r1] == [t.term for t in r2]
        assert [t.gain for t in r1] == [t.gain for t in r2]
        assert [t.p for t in r1] == [t.p for t in r2]


def _dahl_per_run(q, qd, rate):
    """The Dahl state stepped run by run (the closed form between reversals)."""
    s = np.where(qd >= 0, 1.0, -1.0)
    bounds = np.concatenate([[0], np.flatnonzero(s[1:] != s[:-1]) + 1, [len(q)]])
    z = np.empty(len(q))
    z0, q0 = 0.0, q[0]
    for a, b in zip(bounds[:-1], bounds[1:]):
        sg = s[a]
        part = sg - (sg - z0) * np.exp(np.clip(-rate * sg * (q[a:b] - q0), -700, 700))
        z[a:b] = np.clip(part, -1.0, 1.0)
        z0, q0 = z[b - 1], q[b - 1]
    return z


def test_chained_dahl_state_is_the_per_run_loop_exactly():
    rng = np.random.default_rng(0)
    t = np.arange(20_000) / 5000.0
    q = 0.01 * np.sin(2 * np.pi * 7 * t) + 1e-4 * rng.normal(size=len(t))
    qd = np.gradient(q) + 5e-5 * rng.normal(size=len(t))     # a noisy rate: reversals every few samples
    for rate in (3.0, 300.0, 1e5):
        assert np.array_equal(hy.dahl(q, qd, rate), _dahl_per_run(q, qd, rate))
        per = hy.dahl(q, qd, rate, periodic=True)
        assert np.array_equal(per, _dahl_per_run(np.r_[q, q], np.r_[qd, qd], rate)[len(q):])
