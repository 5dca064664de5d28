"""`identify fit` on several cores gives exactly what it gives on one: the
bootstrap's cycle weights are drawn in serial order and every replicate
depends only on its weights; classification, cycle stacking and the point
estimates are the same computations wherever they run."""

import json

import pytest

from identify import fit as fitmod
from identify.errors import RecordingError
from identify.hinge import paper_hinge
from identify.synthetic import SensorChain, make_stepped_sine


@pytest.fixture(scope="module")
def rec():
    return make_stepped_sine(params=paper_hinge(), frequencies_hz=(15.0, 50.0), levels=(0.8, 1.8, 3.4, 6.0),
                             min_duration_s=0.4, sample_rate_hz=2500.0,
                             chain=SensorChain(noise_frac=0.01), seed=4)


def test_result_does_not_depend_on_the_number_of_workers(rec, monkeypatch):
    # Every stage in parallel, even on this short record.
    monkeypatch.setattr(fitmod, "PARALLEL_MIN_SAMPLES", 0)
    one = fitmod.fit_recording(rec, n_boot=12, seed=3, workers=1).as_json()
    two = fitmod.fit_recording(rec, n_boot=12, seed=3, workers=2).as_json()
    assert json.dumps(one, sort_keys=True) == json.dumps(two, sort_keys=True)
    assert one["all_sine"]["stderr"]["K2"] > 0
    # A different seed gives different uncertainties (the bootstrap did run).
    other = fitmod.fit_recording(rec, n_boot=12, seed=4, workers=2).as_json()
    assert other["all_sine"]["stderr"] != one["all_sine"]["stderr"]
    assert other["all_sine"]["K2"] == one["all_sine"]["K2"]


def test_worker_count_from_environment(monkeypatch):
    monkeypatch.setenv("IDENTIFY_WORKERS", "1")
    assert fitmod.default_workers() == 1
    monkeypatch.setenv("IDENTIFY_WORKERS", "3")
    assert fitmod.default_workers() == 3


def test_an_error_in_a_worker_is_the_same_one_line_error(rec, monkeypatch):
    """A group that cannot be fitted fails with its RecordingError whether
    its point estimate ran in a worker or not."""
    def bad_point(gd, source, label, fixed_J):
        raise RecordingError(source, f"{label}: no break-point pair leaves enough samples")
    monkeypatch.setattr(fitmod, "_point", bad_point)
    for workers in (1, 2):
        with pytest.raises(RecordingError, match="15 Hz: no break-point pair"):
            fitmod.fit_recording(rec, n_boot=4, workers=workers)


def test_hinge_channels_are_conditioned_once_per_fit(rec, monkeypatch):
    # Tip-to-hinge conversion and latency removal over the whole record: one
    # fit (classification, every frequency group, the pooled row) shares them.
    calls = []
    real = fitmod.hinge_channels
    monkeypatch.setattr(fitmod, "hinge_channels", lambda r: calls.append(r) or real(r))
    report = fitmod.fit_recording(rec, n_boot=3, workers=1)
    assert len(report.per_frequency) == 2 and len(calls) == 1


def test_bootstrap_replicates_of_a_chunk_match_one_at_a_time(rec):
    # The batched weighted sums (one matrix product per segment for a chunk of
    # replicates) are the states of each replicate's own weighted average.
    import numpy as np

    groups = fitmod.group_by_frequency(fitmod.classify_segments(rec))
    gd = fitmod.prepare(rec, groups[0])
    rng = np.random.default_rng(0)
    ws = [[rng.multinomial(d.stack.n_cycles, np.full(d.stack.n_cycles, 1 / d.stack.n_cycles))
           for d in gd.derivers] for _ in range(3)]
    batch = gd.replicate_arrays(ws)
    for w, got in zip(ws, batch):
        states = [d.states(wk) for d, wk in zip(gd.derivers, w)]
        want = [np.concatenate([getattr(s, k)[m] for s, m in zip(states, gd.masks)])
                for k in ("q", "qd", "qdd", "load")]
        for a, b in zip(got[:4], want):
            np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-12 * np.abs(b).max())
