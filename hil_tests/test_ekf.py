"""The paper's EKF (firmware_sim.ekf via firmware_sim.cycle): Jacobians, consistency, faults.

``CFG`` is the paper's estimator (x0 = 0, diffuse prior): these tests are about the filter's
equations and health logic; the robust cold start has its own tests (test_fsw_step.py) and
shares the consistency test below.

The synthetic truth here integrates the flight model (RK4 at 0.005 s) in a rotating dipole-like
field of 25 uT on a 65 deg orbit, with the TAMs' 50 nT white noise (paper Sec. V).  The model
itself is checked against closed forms in test_fsw_model.py and against the plant's inertial
integration in the Monte Carlo tests; here the question is the filter.
"""
import math

import numpy as np
import pytest
from scipy.stats import chi2

from firmware_sim import ekf, model
from firmware_sim.config import FSWConfig
from firmware_sim.control import REASON_ACQUIRING, REASON_WATCHDOG
from firmware_sim.cycle import FlightSoftware

CFG = FSWConfig(estimator="paper")
W0 = CFG.omega0_resolved_rad_s
SIGMA_NT = 50.0


def field_orb_t(t_s, u0_rad):
    u = u0_rad + W0 * t_s
    i = math.radians(65)
    return 2.5e-5 * np.array([-2 * math.sin(i) * math.sin(u), math.sin(i) * math.cos(u),
                              -math.cos(i)])


class Truth:
    """A synthetic libration with noisy TAMs; optional process noise of covariance q I."""

    def __init__(self, seed, amp_rad=math.radians(10), rate_frac=0.5, q=0.0):
        self.rng = np.random.default_rng(seed)
        r = self.rng
        self.u0 = r.uniform(0, 2 * math.pi)
        self.x = np.array([r.uniform(-amp_rad, amp_rad), r.uniform(-amp_rad, amp_rad),
                           r.uniform(-1, 1) * amp_rad * W0 * rate_frac,
                           r.uniform(-1, 1) * amp_rad * W0 * rate_frac])
        self.p = model.make_params(W0, CFG.inertia_kg_m2, CFG.d_ed_m, 1000.0, 0.04)
        self.q = q
        self.k = 0

    def sample(self):
        b = field_orb_t(self.k, self.u0)
        sc = b * 1e9 + self.rng.normal(0, SIGMA_NT, 3)
        tet = ekf.rts(self.x[0], self.x[1]) @ b * 1e9 + self.rng.normal(0, SIGMA_NT, 3)
        return float(self.k), sc, tet, 0.04 / 0.6 * 1e3          # EDT_HK current, mA

    def advance(self):
        b = field_orb_t(self.k, self.u0)
        self.x = model.rk4_propagate(self.x, self.p, b, 0.005, 200)
        if self.q:
            self.x = self.x + self.rng.normal(0, math.sqrt(self.q), 4)
        self.k += 1


@pytest.mark.parametrize("seed", range(4))
def test_jacobian_h_matches_central_differences(seed):
    rng = np.random.default_rng(seed)
    x = np.concatenate([rng.uniform(-1, 1, 2), rng.uniform(-1e-3, 1e-3, 2)])
    b = rng.normal(0, 3e-5, 3)
    H = ekf.jacobian_h(x, b)
    Hn = np.array([(ekf.h_meas(x + d, b) - ekf.h_meas(x - d, b)) / 2e-7
                   for d in np.eye(4) * 1e-7]).T
    # |h| ~ 3e-5 T; central differences at 1e-7 rad: truncation ~ 1e-14 |h|, round-off ~ 1e-20 T
    assert np.allclose(H, Hn, rtol=1e-7, atol=1e-16)
    assert np.all(H[:, 2:] == 0)


def test_effective_noise_is_twice_r_tam_for_equal_tams():
    """Eq. 27: R_TAM + R R_TAM R^T = 2 R_TAM exactly when R_TAM = s^2 I (R orthogonal)."""
    s2 = (50e-9) ** 2
    Rn = ekf.effective_noise_cov(np.array([0.4, -0.7, 0, 0]), np.full(3, s2), np.full(3, s2))
    # off-diagonal round-off of the rotation: ~1e-16 relative to s^2
    assert np.allclose(Rn, 2 * s2 * np.eye(3), rtol=1e-12, atol=1e-12 * s2)
    # unequal axes: the rotated part is no longer diagonal, and its trace is preserved
    Rn2 = ekf.effective_noise_cov(np.array([0.4, -0.7, 0, 0]), np.array([1.0, 2.0, 3.0]),
                                  np.zeros(3))
    assert np.trace(Rn2) == pytest.approx(6.0, rel=1e-12)
    assert abs(Rn2[0, 1]) > 1e-3


def _run(truth, n, fsw=None):
    fsw = fsw or FlightSoftware(CFG)
    errs, nis, nees = [], [], []
    for _ in range(n):
        r = fsw.cycle(*truth.sample())
        e = r.x_hat - truth.x
        errs.append(e)
        nis.append(r.nis)
        nees.append(e @ fsw.Y @ e)
        truth.advance()
    return np.array(errs), np.array(nis), np.array(nees), fsw


CONVERGE_SAMPLES = 200


@pytest.mark.parametrize("seed", range(6))
def test_converges_from_zero_within_stated_samples(seed):
    """From x0 = 0, (P0-)^-1 = 1e-8 I: within 200 samples (s) of a +-10 deg libration the errors
    stay below 0.2 deg and 0.01 deg/s (docs/estimator.md; seen: 9..140 samples over 15 seeds)."""
    errs, _, _, fsw = _run(Truth(seed), CONVERGE_SAMPLES + 100)
    late = np.degrees(errs[CONVERGE_SAMPLES:])
    assert np.all(np.abs(late[:, :2]) < 0.2), np.abs(late[:, :2]).max()
    assert np.all(np.abs(late[:, 2:]) < 0.01), np.abs(late[:, 2:]).max()
    assert fsw.resets == 0


@pytest.mark.parametrize("estimator", ["paper", "robust"])
def test_nees_and_nis_within_chi2_bounds(estimator):
    """40 runs of a small libration (+-5 deg) whose truth carries process noise of exactly the
    filter's Q = 1e-12 I, so the filter is matched: the run-averaged NEES at fixed times is
    chi2(4 N)/N and the NIS chi2(3 N)/N.  Bounds are two-sided 99.9 % (fixed seeds).  The
    robust start's priors (angles 0.3 rad, rates sqrt(3) w0 about a branch) cover this truth,
    so it must be as consistent as the paper's diffuse start."""
    n_runs, n = 40, 260
    nees = np.empty((n_runs, n))
    nis = np.empty((n_runs, n))
    cfg = FSWConfig(estimator=estimator)
    for s in range(n_runs):
        _, nis[s], nees[s], _ = _run(Truth(100 + s, amp_rad=math.radians(5), rate_frac=0.0,
                                           q=CFG.q), n, FlightSoftware(cfg))
    lo4, hi4 = chi2.ppf([0.0005, 0.9995], 4 * n_runs) / n_runs
    lo3, hi3 = chi2.ppf([0.0005, 0.9995], 3 * n_runs) / n_runs
    for k in (150, 200, 259):
        assert lo4 < nees[:, k].mean() < hi4, (k, nees[:, k].mean(), lo4, hi4)
        assert lo3 < nis[:, k].mean() < hi3, (k, nis[:, k].mean(), lo3, hi3)
    # time-averaged NIS after convergence: ~8000 correlated chi2(3) samples; +-10 % is several
    # standard errors even allowing for correlation
    assert nis[:, 100:].mean() == pytest.approx(3.0, rel=0.1)


def test_missing_frames_predict_only_and_recover():
    truth = Truth(3)
    errs, _, _, fsw = _run(truth, 250)
    before = np.abs(errs[-1])
    for _ in range(5):            # both TAMs missing: predict only
        t, _, _, i = truth.sample()
        r = fsw.cycle(t, None, None, i)
        assert not r.updated and math.isnan(r.nis)
        truth.advance()
    e = np.abs(r.x_hat - truth.x)
    # 5 s of prediction: the angle error grows by at most ~5 s x the rate error (1e-4 rad/s)
    assert np.all(e[:2] < before[:2] + 5 * 2e-4 + 1e-4)
    errs2, _, _, _ = _run(truth, 20, fsw)
    assert np.all(np.abs(np.degrees(errs2[-1][:2])) < 0.2)
    assert fsw.resets == 0


def test_silent_tam_flags_and_watchdog_then_recovers():
    truth = Truth(4)
    _, _, _, fsw = _run(truth, 250)
    n_silent = CFG.silent_cycles
    flags = []
    for _ in range(n_silent + 2):
        t, sc, _, i = truth.sample()
        r = fsw.cycle(t, sc, None, i)            # tether TAM silent
        flags.append((r.tam_tet_missing, r.tam_sc_missing, r.reason))
        truth.advance()
    assert [f[0] for f in flags] == [False] * (n_silent - 1) + [True] * 3
    assert not any(f[1] for f in flags)
    assert flags[-1][2] == REASON_WATCHDOG
    r = fsw.cycle(*truth.sample())
    assert not r.tam_tet_missing and r.reason != REASON_WATCHDOG
    assert np.all(np.abs(np.degrees(r.x_hat - truth.x)[:2]) < 0.2)


@pytest.mark.parametrize("bad", [[np.nan, 1.0, 2.0], [1.0, 2.0], None, [np.inf] * 3,
                                 [[1.0, 2.0, 3.0]] * 2])
def test_malformed_measurement_is_treated_as_missing(bad):
    truth = Truth(5)
    _, _, _, fsw = _run(truth, 50)
    x_before = fsw.x.copy()
    t, sc, _, i = truth.sample()
    r = fsw.cycle(t, sc, bad, i)
    assert not r.updated
    assert np.all(np.isfinite(r.x_hat)) and not np.allclose(r.x_hat, 0)
    assert np.all(np.abs(r.x_hat - x_before) < 0.01)


def test_divergence_flag_then_reset():
    """A tether TAM that reports a field of the wrong sign: NIS far above the bound -> flagged
    after diverge_cycles, filter reset after reset_cycles, and the reset is counted."""
    truth = Truth(6)
    _, _, _, fsw = _run(truth, 100)
    seen = []
    for _ in range(CFG.reset_cycles):
        t, sc, tet, i = truth.sample()
        r = fsw.cycle(t, sc, -tet, i)
        seen.append((r.diverged, r.resets))
        truth.advance()
    assert seen[CFG.diverge_cycles - 2] == (False, 0)
    assert seen[CFG.diverge_cycles - 1][0] is True
    assert seen[-1][1] == 1 and not fsw.diverged
    assert np.allclose(fsw.x, 0) and fsw.updates == 0


def test_time_going_backwards_skips_prediction():
    fsw = FlightSoftware(CFG)
    truth = Truth(7)
    _run(truth, 30, fsw)
    x = fsw.x.copy()
    r = fsw.cycle(5.0, None, None, None)          # stale SIM_TIME
    assert fsw.time_faults == 1 and np.array_equal(r.x_hat, x)


def test_substep_phi_option_agrees_with_paper_phi():
    """'Then better' option: Phi from the RK4 substeps; on this slow dynamics (w0 dt ~ 1e-3)
    it must give practically the same estimate as Eq. 33."""
    e1, _, _, _ = _run(Truth(8), 300)
    f2 = FlightSoftware(FSWConfig(phi="substep"))
    e2, _, _, _ = _run(Truth(8), 300, f2)
    assert np.abs(np.degrees(e1[200:] - e2[200:])).max() < 0.01


@pytest.mark.parametrize("estimator", ["paper", "robust"])
def test_acquiring_until_the_rates_and_angles_are_known(estimator):
    """The law acts only once the estimate has converged: its own rate, angle and Vtilde
    1-sigma (from P) below rate_sigma_max_rad_s, angle_sigma_max_rad and v_tilde_sigma_max.  With 10 updates alone the
    rate 1-sigma is still ~2e-4 rad/s, an Vtilde error of ~0.05, half the 0.1 threshold.
    Until then the reason is ACQUIRING (not WATCHDOG: nothing is faulty) and the switch holds
    its safe state (closed)."""
    truth = Truth(3)
    cfg = FSWConfig(estimator=estimator)
    fsw = FlightSoftware(cfg)
    seen = []
    for _ in range(120):
        r = fsw.cycle(*truth.sample())
        sigma = (fsw.rate_sigma_rad_s(), float(fsw.state["angle_sigma_rad"][0]),
                 float(fsw.state["v_tilde_sigma"][0]))
        seen.append((r.reason == REASON_ACQUIRING, r.converged, r.switch_closed, sigma))
        truth.advance()
    first_ok = next(k for k, s in enumerate(seen) if not s[0])
    assert first_ok >= cfg.warmup_cycles
    assert all(s[1] is False and s[2] is True for s in seen[:first_ok])
    bounds = (cfg.rate_sigma_max_rad_s, cfg.angle_sigma_max_rad, cfg.v_tilde_sigma_max)
    assert all(v <= b for v, b in zip(seen[first_ok][3], bounds))
    assert any(v > b for v, b in zip(seen[first_ok - 1][3], bounds))
    assert all(s[1] and not s[0] for s in seen[first_ok:])
