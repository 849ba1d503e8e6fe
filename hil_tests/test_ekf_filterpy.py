"""The information-form update against filterpy's covariance-form EKF (an independent
implementation of the same equations): both must give the same estimates.

filterpy's ``ExtendedKalmanFilter.update`` (Joseph-form covariance update) does the
measurement update; its linear ``predict`` does not fit a nonlinear RK4 propagation, so the
time update is done by hand with the same Eq. 33 Phi and Q (docs/estimator.md says why filterpy
is not the flight code).
"""
import math

import numpy as np
import pytest

filterpy_kalman = pytest.importorskip("filterpy.kalman")

from firmware_sim import ekf, model  # noqa: E402
from firmware_sim.config import FSWConfig  # noqa: E402
from firmware_sim.cycle import FlightSoftware  # noqa: E402

from hil_tests.test_ekf import Truth  # noqa: E402


@pytest.mark.parametrize("p0_inv", [1.0, 1e-8])
def test_information_form_equals_filterpy_covariance_form(p0_inv):
    cfg = FSWConfig(p0_inv=p0_inv, estimator="paper")
    truth = Truth(21)
    fsw = FlightSoftware(cfg)
    f = filterpy_kalman.ExtendedKalmanFilter(dim_x=4, dim_z=3)
    f.x = np.zeros(4)
    f.P = np.eye(4) / cfg.p0_inv
    r_sc = np.full(3, (cfg.sigma_tam_sc_nt * 1e-9) ** 2)
    r_tet = np.full(3, (cfg.sigma_tam_tet_nt * 1e-9) ** 2)
    p = fsw.p.copy()
    b_prev, i_prev = None, 0.0
    diffs = []
    for k in range(150):
        t, sc, tet, i = truth.sample()
        r = fsw.cycle(t, sc, tet, i)
        if k > 0:   # time update by hand: RK4 for the state, Eq. 33 for P
            p[model.P_IM] = i_prev * 1e-3 * cfg.im_over_icathode      # mA -> A
            Phi = np.eye(4) + model.jacobian_f(f.x, p, b_prev)
            f.x = model.rk4_propagate(f.x, p, b_prev, cfg.step_s, 200)
            f.P = Phi @ f.P @ Phi.T + np.eye(4) * cfg.q
        b_sat = sc * 1e-9
        f.update(tet * 1e-9, ekf.jacobian_h, ekf.h_meas,
                 R=ekf.effective_noise_cov(f.x, r_sc, r_tet), args=(b_sat,), hx_args=(b_sat,))
        b_prev, i_prev = b_sat, i
        diffs.append(np.abs(r.x_hat - f.x))
        truth.advance()
    d = np.array(diffs)
    if p0_inv == 1.0:
        # P0 = I: both forms are well conditioned and must agree to rounding throughout
        # (1e-10 rad is ~1e-7 of the filter's own 1-sigma)
        assert d[:, :2].max() < 1e-10, d[:, :2].max()
        assert d[:, 2:].max() < 1e-12, d[:, 2:].max()
    else:
        # the paper's P0 = 1e8 I: the covariance form's first updates work with condition
        # numbers ~1e13 and round differently; the two estimates then differ by a transient
        # that decays (the reason the paper runs the filter in information form). Bound it
        # once settled: 3e-4 rad is ~1/2 of the filter's 1-sigma.
        assert d[100:, :2].max() < 3e-4, d[100:, :2].max()
        assert d[-1, :2].max() < d[60, :2].max()
    assert math.isfinite(r.nis)
