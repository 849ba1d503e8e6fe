"""The convergence floor two ways (bench.studies.floors): the flight model's linearisation
(mc_kernels.crlb_sigma) against finite differences of the plant's own propagation and sensor
model, with the field as a nuisance.  The full 300-run comparison is in docs/estimator.md
(``python -m bench.studies.floors``)."""
from __future__ import annotations

import numpy as np
import pytest

#: Runs of the Table 1 campaign (seed 1): a quick one, and three whose floor is late (8: 192 s,
#: 43: 244 s, the latest; 179: 164 s, but 25 s with the field known).
RUNS = [0, 8, 43, 179]


@pytest.fixture(scope="module")
def floors():
    from bench.studies import floors as F
    from bench.studies import montecarlo as mc
    cfg = mc.MonteCarloConfig(runs=300, duration_s=300.0, seed=1)
    return F.compare(cfg, RUNS)


def test_plant_finite_differences_agree_with_the_flight_linearisation(floors):
    """Every state's Cramer-Rao 1-sigma at every sample agrees within 3 % (measured: 2 %; the
    flight version linearises at the noisy spacecraft reading and with I + F * 1 s), and
    the time from which all four stay inside the band within 1 s."""
    f, p = floors["sigma"]["flight"], floors["sigma"]["plant"]
    assert np.array_equal(np.isinf(f), np.isinf(p))          # both singular at sample 0 only
    assert np.all(np.isinf(f[:, 0])) and np.all(np.isfinite(f[:, 1:]))
    np.testing.assert_allclose(p[:, 1:], f[:, 1:], rtol=0.03)
    st = floors["settle_s"]
    assert np.all(np.abs(st["plant"] - st["flight"]) <= 1.0), st
    assert st["flight"][0] < 20 and np.all(st["flight"][1:] > 150)
    assert floors["nominal_truth_diff"] == 0.0                # the same plant trajectory


def test_prior_and_a_known_field_only_move_the_floor_a_little_or_where_the_field_matters(
        floors):
    """The paper's distribution as a prior moves the late floors by < 10 s; a known field
    (perfect on-board field model) helps most where the field direction is the problem."""
    st = floors["settle_s"]
    assert np.all(st["plant_prior"] <= st["plant"])
    assert np.all(st["plant"][1:] - st["plant_prior"][1:] < 10)
    assert np.all(st["plant_known_field"] <= st["plant"])
    assert st["plant_known_field"][RUNS.index(179)] < 60 < st["plant"][RUNS.index(179)]
