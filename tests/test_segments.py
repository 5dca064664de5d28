"""Segments found from the signal, and excitation frequencies measured from it."""

import numpy as np
import pytest

from dataclasses import replace

from identify.conditioning import classify_segments
from identify.fit import fit_recording
from identify.hinge import paper_hinge
from identify.segments import classify, detect_segments, sine_frequency
from identify.synthetic import make_stepped_sine


@pytest.mark.parametrize("f", [3.3, 17.0, 49.87, 123.4])
def test_sine_frequency_far_below_one_bin(rng, f):
    fs = 2000.0
    t = np.arange(int(1.5 * fs)) / fs
    x = np.sin(2 * np.pi * f * t + 1.0) + 0.05 * rng.normal(size=len(t))
    assert sine_frequency(x, fs) == pytest.approx(f, rel=2e-4)


def test_classify(rng):
    fs = 2000.0
    t = np.arange(4000) / fs
    assert classify(np.sin(2 * np.pi * 20 * t), fs)[0] == "sine"
    sweep = np.sin(2 * np.pi * (10 * t + 10 * t ** 2))
    assert classify(sweep, fs)[0] == "sweep"
    assert classify(rng.normal(size=4000), fs)[0] == "random"


def test_detect_segments_without_a_segment_table():
    rec = make_stepped_sine(params=paper_hinge(), frequencies_hz=(15.0, 30.0), levels=(1.0, 3.0),
                            sample_rate_hz=4000.0, seed=2)
    truth = [s for s in rec.segments if s.kind == "sine"]
    found = [s for s in detect_segments(rec.channels["force"], rec.sample_rate_hz) if s.kind != "rest"]
    assert len(found) == len(truth)
    for a, b in zip(found, truth):
        # Found segments include the settling part before the recorded one.
        assert a.first <= b.first + 10 and abs(a.last - b.last) < 0.02 * rec.sample_rate_hz


def test_fit_without_segment_table_finds_frequencies():
    rec = make_stepped_sine(params=paper_hinge(), frequencies_hz=(15.0, 30.0),
                            levels=(1.0, 2.0, 3.5, 5.0), sample_rate_hz=4000.0, seed=2)
    bare = replace(rec, segments=[])
    rep = fit_recording(bare, n_boot=0)
    assert [round(r.frequency_hz, 2) for r in rep.per_frequency] == [15.0, 30.0]
    for r in rep.per_frequency:
        assert r.params["K2"] == pytest.approx(paper_hinge().K2, rel=0.05)
        assert r.params["Fc"] == pytest.approx(paper_hinge().Fc, rel=0.1)


def test_segment_frequencies_come_from_the_data():
    rec = make_stepped_sine(params=paper_hinge(), frequencies_hz=(20.0,), levels=(2.0,),
                            sample_rate_hz=4000.0)
    lied = replace(rec, segments=[replace(s, frequency_hz=25.0) if s.kind == "sine" else s
                                  for s in rec.segments])
    segs = [s for s in classify_segments(lied) if s.kind == "sine"]
    assert segs[0].frequency_hz == pytest.approx(20.0, rel=1e-4)
