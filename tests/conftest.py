"""Shared, expensive-to-make recordings: simulated once per test session."""

import numpy as np
import pytest

from identify.hinge import paper_hinge
from identify.synthetic import SensorChain, make_stepped_sine


@pytest.fixture(scope="session")
def paper_recording():
    """The paper's stepped-sine test (5, 15, 30, 50 Hz x 8 levels) with the
    per-frequency hinge of Table 1, 1 % sensor noise and 24-bit ADCs."""
    return make_stepped_sine(params=paper_hinge, chain=SensorChain(noise_frac=0.01), seed=1)


def subset(rec, names):
    """A copy of ``rec`` holding only the channels ``names``."""
    from dataclasses import replace
    return replace(rec, channels={k: v for k, v in rec.channels.items() if k in names})


@pytest.fixture(scope="session")
def rng():
    return np.random.default_rng(2024)
