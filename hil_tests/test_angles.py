"""The one angle wrap (firmware_sim.angles.wrap_pi), as plain arithmetic and compiled."""
import math

import numpy as np
import pytest

from firmware_sim import acquisition
from firmware_sim.angles import wrap_pi

CASES = [(0.0, 0.0), (math.pi, -math.pi), (-math.pi, -math.pi), (3 * math.pi / 2, -math.pi / 2),
         (-3 * math.pi / 2, math.pi / 2), (7.0, 7.0 - 2 * math.pi), (-7.0, -7.0 + 2 * math.pi),
         (100.0, 100.0 - 32 * math.pi)]


@pytest.mark.parametrize("a, wrapped", CASES)
def test_wrap_is_the_representative_in_minus_pi_to_pi(a, wrapped):
    # closed form: a - 2 pi round-down((a + pi) / 2 pi), in [-pi, pi)
    assert wrap_pi(a) == pytest.approx(wrapped, abs=1e-12)
    assert acquisition.wrap_pi(a) == wrap_pi(a)


def test_arrays_and_floats_agree_and_stay_in_range():
    a = np.random.default_rng(7).uniform(-50, 50, 10_000)
    w = wrap_pi(a)
    assert np.all((w >= -math.pi) & (w < math.pi))
    # a whole number of turns removed
    turns = (a - w) / (2 * math.pi)
    assert np.allclose(turns, np.round(turns), atol=1e-9)
    assert all(wrap_pi(float(x)) == y for x, y in zip(a[:200], w[:200]))
    assert np.isnan(wrap_pi(np.nan))
