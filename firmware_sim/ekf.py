"""The paper's information-form EKF of the tether libration (Sec. V, Eqs. 19-27, 32-33).

Measurement (Eqs. 19-26): the tether TAM reads ``z_k = b_tet`` (tether axes); the predicted
measurement is ``h_k = R^TS(alpha, beta) b_sat`` built from the spacecraft TAM reading (orbital
axes, Earth-pointing bus).  The effective noise ``n_k = v_tet - R^TS v_sat`` has covariance
``R_k = R_TAM,tet + R^TS R_TAM,sat R^TS^T`` (Eq. 27, = 2 R_TAM for isotropic, equal TAMs).
``H_k = dh/dx`` is analytic (only the angle columns are non-zero).

Propagation (Eqs. 32-33): the state by RK4 of :func:`firmware_sim.model.f` between samples at a
configurable step (paper: 0.005 s), with the field (spacecraft TAM) and current of the start of
the interval held; the covariance with ``Phi ~ I + F Delta_t`` (paper) or, as an option, the
product of the per-substep transition matrices along the RK4 trajectory.

Information form: ``Y = P^-1``; ``Y+ = Y- + H^T R^-1 H``; ``x+ = x- + (Y+)^-1 H^T R^-1 nu``;
time update ``Y-_{k+1} = (Phi (Y+)^-1 Phi^T + Q)^-1``.  Self-initialising: ``Y0- = 1e-8 I``,
``x0 = 0`` (Sec. V, "Implementation Issues").  The magnetic field is in tesla throughout.

All functions are ``numba.njit`` (the hot path of the 1 Hz cycle and of the Monte Carlo).
"""
from __future__ import annotations

import numpy as np
from numba import njit

from firmware_sim.model import jacobian_f, rk4_propagate, rk4_step

PHI_PAPER = 0      # Eq. 33: Phi = I + F(x_k) Delta_t
PHI_SUBSTEP = 1    # option: product of (I + F(x_i) dt) over the RK4 substeps


# Small dense linear algebra written out: numba's np.linalg / @ on 4x4 arrays go through
# LAPACK/BLAS with microseconds of call overhead each, more than the arithmetic.
@njit(cache=True, inline="always")
def _mm(A, B):
    n, m, q = A.shape[0], A.shape[1], B.shape[1]
    C = np.zeros((n, q))
    for i in range(n):
        for k in range(m):
            a = A[i, k]
            if a != 0.0:
                for j in range(q):
                    C[i, j] += a * B[k, j]
    return C


@njit(cache=True, inline="always")
def _mv(A, v):
    n, m = A.shape
    out = np.zeros(n)
    for i in range(n):
        s = 0.0
        for k in range(m):
            s += A[i, k] * v[k]
        out[i] = s
    return out


@njit(cache=True)
def _cholesky(A):
    """Lower-triangular L with L L^T = A (A symmetric positive definite); NaN if it is not."""
    n = A.shape[0]
    L = np.zeros((n, n))
    for j in range(n):
        s = A[j, j]
        for k in range(j):
            s -= L[j, k] * L[j, k]
        if not s > 0.0:
            L[:, :] = np.nan
            return L
        L[j, j] = np.sqrt(s)
        for i in range(j + 1, n):
            t = A[i, j]
            for k in range(j):
                t -= L[i, k] * L[j, k]
            L[i, j] = t / L[j, j]
    return L


@njit(cache=True)
def _chol_solve(L, b):
    n = L.shape[0]
    y = np.zeros(n)
    for i in range(n):
        s = b[i]
        for k in range(i):
            s -= L[i, k] * y[k]
        y[i] = s / L[i, i]
    x = np.zeros(n)
    for i in range(n - 1, -1, -1):
        s = y[i]
        for k in range(i + 1, n):
            s -= L[k, i] * x[k]
        x[i] = s / L[i, i]
    return x


@njit(cache=True)
def inv_spd(A):
    """Inverse of a symmetric positive-definite matrix by Cholesky (symmetric result)."""
    n = A.shape[0]
    L = _cholesky(A)
    out = np.empty((n, n))
    e = np.zeros(n)
    for j in range(n):
        e[:] = 0.0
        e[j] = 1.0
        out[:, j] = _chol_solve(L, e)
    return 0.5 * (out + out.T)


@njit(cache=True)
def rts(alpha, beta):
    """Rotation matrix R^TS from spacecraft (= orbital) axes to tether axes (Eq. 20)."""
    sa, ca = np.sin(alpha), np.cos(alpha)
    sb, cb = np.sin(beta), np.cos(beta)
    R = np.empty((3, 3))
    R[0, 0] = ca * cb
    R[0, 1] = sa * cb
    R[0, 2] = -sb
    R[1, 0] = -sa
    R[1, 1] = ca
    R[1, 2] = 0.0
    R[2, 0] = ca * sb
    R[2, 1] = sa * sb
    R[2, 2] = cb
    return R


@njit(cache=True)
def h_meas(x, b_sat_t):
    """Predicted tether-TAM reading ``h = R^TS(alpha, beta) b_sat`` (Eq. 25)."""
    return _mv(rts(x[0], x[1]), b_sat_t)


@njit(cache=True)
def jacobian_h(x, b_sat_t):
    """Analytic ``H = dh/dx`` (3 x 4); the rate columns are zero."""
    sa, ca = np.sin(x[0]), np.cos(x[0])
    sb, cb = np.sin(x[1]), np.cos(x[1])
    dRa = np.zeros((3, 3))
    dRa[0, 0] = -sa * cb
    dRa[0, 1] = ca * cb
    dRa[1, 0] = -ca
    dRa[1, 1] = -sa
    dRa[2, 0] = -sa * sb
    dRa[2, 1] = ca * sb
    dRb = np.zeros((3, 3))
    dRb[0, 0] = -ca * sb
    dRb[0, 1] = -sa * sb
    dRb[0, 2] = -cb
    dRb[2, 0] = ca * cb
    dRb[2, 1] = sa * cb
    dRb[2, 2] = -sb
    H = np.zeros((3, 4))
    H[:, 0] = _mv(dRa, b_sat_t)
    H[:, 1] = _mv(dRb, b_sat_t)
    return H


@njit(cache=True)
def effective_noise_cov(x, r_tam_sc_t2, r_tam_tet_t2):
    """Eq. 27: ``R_k = R_TAM,tet + R^TS R_TAM,sat R^TS^T`` from the diagonal TAM variances."""
    R = rts(x[0], x[1])
    Rn = np.zeros((3, 3))
    for i in range(3):
        for j in range(3):
            s = 0.0
            for k in range(3):
                s += R[i, k] * r_tam_sc_t2[k] * R[j, k]
            Rn[i, j] = s
        Rn[i, i] += r_tam_tet_t2[i]
    return Rn


@njit(cache=True)
def predict(x, Y, p, b_orb_t, interval_s, step_s, q_diag, phi_mode):
    """Time update over one sample interval.

    Parameters
    ----------
    x, Y : (4,), (4, 4)
        Updated state and information matrix at t_k.
    p : (5,)
        Model parameters (:mod:`firmware_sim.model`), current included.
    b_orb_t : (3,)
        Field in orbital axes held over the interval (spacecraft TAM at t_k), T.
    interval_s, step_s : float
        Sample interval and nominal RK4 step; the step is shortened so that an integer number
        of steps spans the interval.
    q_diag : (4,)
        Diagonal of Q (discrete, per sample; paper: 1e-12).
    phi_mode : int
        :data:`PHI_PAPER` or :data:`PHI_SUBSTEP`.

    Returns
    -------
    x_pred, Y_pred
    """
    n = int(interval_s / step_s + 0.5)
    if n < 1:
        n = 1
    h = interval_s / n
    eye = np.eye(4)
    if phi_mode == PHI_PAPER:
        Phi = eye + jacobian_f(x, p, b_orb_t) * interval_s   # Eq. 33
        y = rk4_propagate(x, p, b_orb_t, h, n)
    else:
        Phi = eye.copy()
        y = x.copy()
        for _ in range(n):
            Phi = _mm(eye + jacobian_f(y, p, b_orb_t) * h, Phi)
            y = rk4_step(y, p, b_orb_t, h)
    P = _mm(_mm(Phi, inv_spd(Y)), Phi.T)
    for i in range(4):
        P[i, i] += q_diag[i]
    return y, inv_spd(0.5 * (P + P.T))


@njit(cache=True)
def update(x, Y, z_t, b_sat_t, r_tam_sc_t2, r_tam_tet_t2, innov_out, n_iter=1):
    """Measurement update in information form; returns ``(x+, Y+, NIS)``.

    ``n_iter = 1`` is the paper's EKF update (one linearisation at the prediction).  ``n_iter
    > 1`` is the iterated EKF ("then better" option): the measurement is re-linearised at the
    new estimate, ``x_{i+1} = x- + (Y_i)^-1 H_i^T R^-1 (z - h(x_i) - H_i (x- - x_i))`` with
    ``Y_i = Y- + H_i^T R^-1 H_i`` -- Gauss-Newton on the MAP cost, which matters on the first
    samples after x0 = 0 when the true angles are tens of degrees away.

    ``innov_out`` (3,) receives the innovation ``nu = z - h(x-)`` (T).  NIS is
    ``nu^T S^-1 nu`` with ``S = H P- H^T + R_k`` at the prediction; chi-square with 3 degrees
    of freedom for a consistent filter.
    """
    H = jacobian_h(x, b_sat_t)
    Rn = effective_noise_cov(x, r_tam_sc_t2, r_tam_tet_t2)
    Rinv = inv_spd(Rn)
    nu = z_t - h_meas(x, b_sat_t)
    for i in range(3):
        innov_out[i] = nu[i]
    S = _mm(_mm(H, inv_spd(Y)), H.T) + Rn
    s_nu = _chol_solve(_cholesky(0.5 * (S + S.T)), nu)
    nis = nu[0] * s_nu[0] + nu[1] * s_nu[1] + nu[2] * s_nu[2]
    HtRinv = _mm(H.T, Rinv)
    Yu = Y + _mm(HtRinv, H)
    Yu = 0.5 * (Yu + Yu.T)
    xi = x + _chol_solve(_cholesky(Yu), _mv(HtRinv, nu))
    for _ in range(n_iter - 1):
        Hi = jacobian_h(xi, b_sat_t)
        HtRinv = _mm(Hi.T, Rinv)
        Yu = Y + _mm(HtRinv, Hi)
        Yu = 0.5 * (Yu + Yu.T)
        r = z_t - h_meas(xi, b_sat_t) - _mv(Hi, x - xi)
        x_new = x + _chol_solve(_cholesky(Yu), _mv(HtRinv, r))
        step = 0.0
        for j in range(2):
            step = max(step, abs(x_new[j] - xi[j]))
        xi = x_new
        if step < 1e-12:
            break
    return xi, Yu, nis
