"""The flight model (firmware_sim.model): closed forms and invariants, independent references."""
import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from firmware_sim import model
from firmware_sim.config import FSWConfig, dumbbell_defaults

W0 = FSWConfig().omega0_resolved_rad_s
J = 1.94e7


def _p(current_a=0.0, d_ed_m=9.0):
    return model.make_params(W0, J, d_ed_m, 1000.0, current_a)


def _fd_jacobian(fun, x, eps=1e-7):
    cols = []
    for i in range(4):
        d = np.zeros(4)
        d[i] = eps
        cols.append((fun(x + d) - fun(x - d)) / (2 * eps))
    return np.array(cols).T


@pytest.mark.parametrize("seed", range(5))
def test_jacobian_f_matches_central_differences(seed):
    rng = np.random.default_rng(seed)
    x = np.concatenate([rng.uniform(-0.6, 0.6, 2), rng.uniform(-3e-3, 3e-3, 2)])
    b = rng.normal(0, 3e-5, 3)
    # a large current so the ED terms are visible against the gravity terms
    p = _p(current_a=50.0)
    F = model.jacobian_f(x, p, b)
    Fn = _fd_jacobian(lambda y: model.f(y, p, b), x)
    # central differences at eps = 1e-7: truncation ~ eps^2 |f'''| ~ 1e-14, round-off
    # ~ 1e-16 |f| / eps ~ 1e-12 relative to the entries of order 1 (the identity block)
    assert np.allclose(F, Fn, rtol=1e-6, atol=1e-11)


def test_small_oscillation_frequencies_sqrt3_and_2_omega0():
    """Linearised about the vertical: in-plane sqrt(3) w0, out-of-plane 2 w0 (physics notes Sec. 2)."""
    F = model.jacobian_f(np.zeros(4), _p(), np.zeros(3))
    eig = np.sort(np.abs(np.linalg.eigvals(F).imag))
    # eigenvalues come in +/- pairs: {sqrt3 w0, sqrt3 w0, 2 w0, 2 w0}; exact up to round-off
    assert eig[0] == pytest.approx(math.sqrt(3) * W0, rel=1e-9)
    assert eig[2] == pytest.approx(2 * W0, rel=1e-9)


def test_small_oscillation_period_by_integration():
    """Independent of the Jacobian: integrate a small beta swing and time its zero crossings."""
    x0 = np.array([0.0, 1e-3, 0.0, 0.0])
    sol = solve_ivp(lambda t, y: model.f(y, _p(), np.zeros(3)), (0, 3 * 2 * math.pi / (2 * W0)),
                    x0, method="DOP853", rtol=1e-11, atol=1e-14, dense_output=True)
    t = np.linspace(0, sol.t[-1], 20001)
    beta = sol.sol(t)[1]
    crossings = t[1:][np.sign(beta[1:]) != np.sign(beta[:-1])]
    half_periods = np.diff(crossings)
    # grid spacing 0.47 s on a 2930 s half-period -> 3e-4 relative; amplitude 1e-3 rad adds a
    # nonlinear shift of order beta^2 ~ 1e-6
    assert np.mean(half_periods) == pytest.approx(math.pi / (2 * W0), rel=5e-4)


def test_v_tilde_conserved_without_current():
    x0 = np.array([0.3, 0.4, 2e-4, -3e-4])
    sol = solve_ivp(lambda t, y: model.f(y, _p(), np.array([1e-5, 2e-5, -3e-5])), (0, 6000),
                    x0, method="DOP853", rtol=1e-12, atol=1e-14)
    v = [model.v_tilde(sol.y[:, k], W0) for k in range(sol.y.shape[1])]
    # a conserved quantity: the spread is the integrator tolerance (rtol 1e-12 over ~1 orbit)
    assert max(v) - min(v) < 1e-8 * max(v)
    assert 0.1 < v[0] < 3  # a genuine, bounded libration


def test_v_tilde_tumbling_bound():
    """Tether at rest in the (theta, h) plane: alpha = pi/2 -> Vtilde = 3 + sin^2(beta) (Sec. V)."""
    for beta in np.linspace(-math.pi, math.pi, 13):
        assert model.v_tilde(np.array([math.pi / 2, beta, 0, 0]), W0) == pytest.approx(
            3 + math.sin(beta) ** 2, abs=1e-12)
    assert model.v_tilde(np.zeros(4), W0) == 0.0


def test_v_tilde_rate_equals_ed_power():
    """With current on, dVtilde/dt = 2 M_ED . omega_rel / (J w0^2), the power from the torque vector."""
    rng = np.random.default_rng(3)
    p = _p(current_a=0.5, d_ed_m=40.0)
    for _ in range(5):
        x = np.concatenate([rng.uniform(-0.5, 0.5, 2), rng.uniform(-2e-3, 2e-3, 2)])
        b = rng.normal(0, 3e-5, 3)
        grad = np.array([(model.v_tilde(x + d, W0) - model.v_tilde(x - d, W0)) / 2e-7
                         for d in np.eye(4) * 1e-7])
        vdot = grad @ model.f(x, p, b)
        # power from the torque vector of Eq. 30 and omega_rel = tau x tau_dot (independent
        # of the generalised-force expression used in ed_power_w)
        a, be, ad, bd = x
        tau = np.array([math.cos(a) * math.cos(be), math.sin(a) * math.cos(be), -math.sin(be)])
        dtau = (np.array([-math.sin(a) * math.cos(be), math.cos(a) * math.cos(be), 0]) * ad
                + np.array([-math.cos(a) * math.sin(be), -math.sin(a) * math.sin(be),
                            -math.cos(be)]) * bd)
        power = model.ed_torque_orb(x, p, b) @ np.cross(tau, dtau)
        assert model.ed_power_w(x, p, b) == pytest.approx(power, rel=1e-9, abs=1e-20)
        # central differences: relative error ~1e-8 of the gradient
        assert vdot == pytest.approx(2 * power / (J * W0 ** 2), rel=1e-5, abs=1e-12)


def test_matches_plant_second_formulation():
    """The plant engineer's independent Eq. 31 (bench.plant.libration) gives the same x_dot."""
    lib = pytest.importorskip("bench.plant.libration")
    rng = np.random.default_rng(7)
    for _ in range(5):
        x = np.concatenate([rng.uniform(-0.6, 0.6, 2), rng.uniform(-3e-3, 3e-3, 2)])
        b = rng.normal(0, 3e-5, 3)
        ref = lib.angle_rates_eq31(x, W0, J, 9.0, 2.0, 1000.0, b)
        assert np.allclose(model.f(x, _p(2.0), b), ref, rtol=1e-12, atol=1e-18)


def test_dumbbell_defaults_closed_form():
    """Two point masses on a massless rod: J = m1 m2 / (m1 + m2) l^2, C_M = m2 l / (m1 + m2)."""
    j, d = dumbbell_defaults(m_s_kg=20.0, m_b_kg=5.0, m_cu_kg=0.0, l_cu_m=1000.0,
                             m_kev_kg=0.0, l_kev_m=1000.0)
    assert j == pytest.approx(20 * 5 / 25 * 2000.0 ** 2, rel=1e-12)
    assert d == pytest.approx(5 / 14 * 1000 - 5 * 2000 / 25, rel=1e-12)
