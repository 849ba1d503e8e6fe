"""The closed loop's convergence against physics: the compiled loop of the ``active`` scenario
(alpha 10, beta 15 deg at the ascending node, the law switching the current), one noise seed,
300 s, through :mod:`bench.studies.closed_loop`.

- the filter is efficient: its beta 1-sigma is the Cramer-Rao floor's of the same readings
  (an independent computation along the truth, :func:`bench.studies.mc_kernels.crlb_sigma`);
- CONVERGED is honest: it claims the band (0.3 deg, 0.01 deg/s) at 2 sigma, so it rises no
  earlier than the floor's 2-sigma enters the band, and while it is raised the truth is
  inside the band nearly always and never beyond 3 of the filter's own 1-sigma for long;
- the bounds before (the band as a 1-sigma bound, exit 2x) fail the same honesty check --
  the check can fail;
- the law's switching does not change the estimate (``mode = passive``: the same times);
- killed after CONVERGED, a warm restart is back within the NIS gate's updates, a cold one
  no sooner than the floor of the readings it has allows.
"""
from __future__ import annotations

import dataclasses
import math

import pytest

from bench.studies import closed_loop as CL

DURATION_S = 300


@pytest.fixture(scope="module")
def active():
    plant, cfg = CL.setup("active")
    return plant, cfg, CL.one_run(plant, cfg, 0, DURATION_S)


def _outside_fraction(r):
    return r["declared_outside_band"] / max(r["declared_samples"], 1)


def test_filter_is_at_the_cramer_rao_floor(active):
    r = active[2]
    # measured 1.004 (seeds 0-9: 0.994-1.013); 10 % covers the linearisation at the estimate
    assert 0.9 <= r["beta_sigma_over_floor"] <= 1.1, r


def test_converged_rises_with_the_floors_2_sigma_and_is_honest(active):
    r = active[2]
    # measured: declared 227 s, floor 2-sigma 226 s, 1-sigma 181 s (geometry, not noise)
    assert r["floor_2sigma_s"] - 10 <= r["declared_s"] <= r["floor_2sigma_s"] + 40, r
    # measured 0 of 73 (seeds 0-9 pooled: 16 of 732); a 2-sigma claim allows ~5 % per state
    assert _outside_fraction(r) <= 0.05, r
    assert r["declared_beyond_3_sigma"] <= 3, r


def test_the_one_sigma_bounds_before_fail_the_honesty_check(active):
    plant, cfg, _ = active
    old = dataclasses.replace(cfg, angle_sigma_max_rad=math.radians(0.3),
                              rate_sigma_max_rad_s=math.radians(0.01),
                              converged_exit_factor=2.0).validate()
    r = CL.one_run(plant, old, 0, DURATION_S)
    # measured: declared at 44 s, 36 of 256 declared samples (14 %) outside the band
    assert r["declared_s"] < r["floor_2sigma_s"] - 100 and _outside_fraction(r) > 0.05, r


def test_the_law_switching_does_not_change_the_convergence(active):
    plant, cfg, r = active
    passive = CL.one_run(plant, dataclasses.replace(cfg, mode="passive").validate(), 0,
                         DURATION_S)
    assert abs(passive["declared_s"] - r["declared_s"]) <= 2, (passive, r)
    assert abs(passive["judged_s"] - r["judged_s"]) <= 5, (passive, r)


def test_warm_restart_after_converged_is_back_at_once_cold_not_before_its_floor(active):
    plant, cfg, _ = active
    r = CL.one_run(plant, cfg, 0, 400, restart_at=(250,))     # killed after CONVERGED (227 s)
    got = {x["kind"]: x for x in r["restarts"]}
    # measured: warm declared 4 s after its first sample (5 gate updates), truth-judged 0 s;
    # cold declared 84 s, its floor's 2-sigma 49 s (the Vtilde bound binds, docs/estimator.md)
    assert got["warm"]["declared_s"] <= 10 and got["warm"]["judged_s"] <= 10, got
    assert not got["warm"]["gate_rejected"], got
    assert got["cold"]["floor_2sigma_s"] - 10 <= got["cold"]["declared_s"] <= 200, got
