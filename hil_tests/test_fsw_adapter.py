"""bench.studies.fsw_adapter: the flight software as the controller of the offline active deorbit."""
import math

import numpy as np
import pytest

from bench.errors import BenchError
from bench.studies.fsw_adapter import FswController


def test_modes_and_open_fraction():
    ctl = FswController(mode="open")
    b = [20000.0, 1000.0, -20000.0]
    assert [ctl.step(k, b, b, 0.1) for k in range(4)] == [False] * 4
    assert ctl.open_fraction == 1.0
    s = ctl.summary()
    assert s["switch_open_fraction"] == 1.0 and s["fsw_reasons"] == {"MODE": 4}
    assert s["fsw_step_s"] == 0.1


def test_bad_option_is_a_bench_error():
    with pytest.raises(BenchError, match="active control"):
        FswController(mode="sometimes")


def test_active_deorbit_runs_on_simulated_sensors():
    """Five minutes of the controlled deorbit: the EKF (fed by the plant's noisy TAMs) tracks
    the plant's true libration; the controller holds the safe state (closed, ACQUIRING) until
    the estimate converged and then, the libration's Vtilde (~0.01) being below the 0.1
    threshold, keeps the circuit closed with LYAPUNOV_LOW -- one cycle per 1 s step."""
    S = pytest.importorskip("bench.plant.simulator")
    env = S.Environment.build(ionosphere="constant", ne_m3=5e11, progress=False)
    init = S.InitialState(alpha_rad=math.radians(3), beta_rad=math.radians(4))
    ctl = FswController()
    seen = []

    class Spy:
        def step(self, t_s, sc, tet, i, *status):
            closed = ctl.step(t_s, sc, tet, i, *status)
            seen.append(ctl.fsw.x.copy())
            return closed

    res = S.run_deorbit(None, env, init, max_days=300 / 86400, decimate_s=1.0, controller=Spy())
    truth = np.column_stack([res.series["alpha_rad"], res.series["beta_rad"]])
    est = np.array(seen)[: len(truth), :2]
    # after 200 samples the estimate is within 0.3 deg (the Monte Carlo's converged band); this
    # start (node, alpha = 3, beta = 4 deg) has one weakly observable alpha/beta combination
    # for ~150 s (Cramer-Rao 1-sigma of beta ~0.5 deg until then), so the FSW declares
    # convergence only after ~220 s (docs/estimator.md)
    assert np.degrees(np.abs(est[200:] - truth[200:])).max() < 0.3
    s = ctl.summary()
    assert s["fsw_cycles"] == 300 and len(seen) == 300          # one cycle per 1 s step
    acquiring = s["fsw_reasons"].get("ACQUIRING", 0)
    assert 10 <= acquiring <= 280                                # warm-up, then converged
    assert s["fsw_reasons"] == {"ACQUIRING": acquiring, "LYAPUNOV_LOW": 300 - acquiring}
    assert ctl.open_fraction == 0.0 and s["fsw_estimator"] == "robust"
    assert np.all(res.series["switch_closed"] == 1)
