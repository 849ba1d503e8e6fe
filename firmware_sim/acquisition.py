"""Cold-start acquisition of the libration estimate: where a single field-vector pair puts the
tether, and how several hypotheses are started from it (docs/estimator.md, "Cold start").

One sample of the two TAMs (Eq. 19, ``b_tet = R^TS(alpha, beta) b_sat``) fixes the two angles
only up to discrete alternatives.  With Eq. 20 the middle row of R^TS, ``j = (-sa, ca, 0)``,
does not depend on beta, so::

    b_tet[1] = -sa b_r + ca b_theta = rho cos(alpha + phi),   rho = |(b_r, b_theta)|,
                                                              phi = atan2(b_r, b_theta)

gives ``alpha = -phi +- acos(b_tet[1] / rho)`` -- two branches -- and for each alpha the other
two rows rotate ``(u, b_h)``, ``u = ca b_r + sa b_theta``, by beta into ``(b_tet[0], b_tet[2])``,
which fixes beta uniquely (:func:`branches`).  Both branches fit the sample exactly; which one
is the tether only the dynamics and the turning field can tell, over several samples.  Where
the two branches meet (``|b_tet[1]| ~ rho``: the field's horizontal part along ``j``) one
combination of alpha and beta is not observed at all by that sample, and the noise on
``cos(alpha + phi)`` moves the branches by ``~ sqrt(2 sigma_c)`` instead of ``sigma_c``.

The paper's filter starts at x0 = 0 with (P0-)^-1 = 1e-8 I: its first update linearises
Eq. 25 at alpha = beta = 0, tens of degrees from the tether, and the rates have no prior at
all (1-sigma 1e4 rad/s), so a few noisy samples can put it on a wrong branch with rates of
hundreds of deg/s, which the single linearisation then keeps (Monte Carlo: docs/estimator.md).

The robust start (``firmware_sim.step``): the branches of the first sample that lie inside
the joint's range (|alpha|, |beta| < 90 deg -- beyond it the same tether direction needs the
sensor turned half round about the tether, which the two-axis joint cannot do, and ``cos alpha
cos beta > 0`` is the deployed, upward tether) and below the tumbling energy
(:func:`plausible_seed`) each start one hypothesis with the rates at zero
and an honest prior: angles ``angle_prior_rad`` about the branch, rates ``rate_prior_rad_s``
(default sqrt(3) w0: a tether that does not tumble has Vtilde < 3, Eq. 18'', so
``|rate| < sqrt(3) w0``).  Near the meeting point the pair is spread to the noise-limited
separation ``2 sqrt(2 sigma_c)`` so that the two sides of the unobserved direction are both
carried.  The hypotheses then run as ordinary EKFs and are scored by their measurement
likelihood (:func:`log_det_s`, ``-2 log L = NIS + log det S`` summed over the updates after
the first); ``firmware_sim.step`` prunes and selects.
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit

from firmware_sim import ekf
from firmware_sim import angles

HALF_PI = 0.5 * math.pi

#: The angle wrap (:func:`firmware_sim.angles.wrap_pi`) compiled, for the compiled callers.
wrap_pi = njit(cache=True)(angles.wrap_pi)


@njit(cache=True)
def branches(b_sat, b_tet, half_min_rad):
    """The two (alpha, beta) solutions of Eqs. 19-20 for one vector pair (module doc).

    Parameters
    ----------
    b_sat, b_tet : (3,)
        Spacecraft TAM (orbital axes) and tether TAM (tether axes); any common unit.
    half_min_rad : float
        Smallest half-separation ``|alpha - (-phi)|`` of the pair from the meeting point
        (0 = the exact solutions).

    Returns
    -------
    (2, 2) array
        Rows (alpha, beta) in [-pi, pi); NaN when the field has no horizontal part.
    """
    out = np.full((2, 2), np.nan)
    br, bt, bh = b_sat[0], b_sat[1], b_sat[2]
    rho = math.hypot(br, bt)
    if not rho > 0.0:
        return out
    phi = math.atan2(br, bt)
    c = min(1.0, max(-1.0, b_tet[1] / rho))
    half = math.acos(c)
    if half < half_min_rad:                      # near the meeting point at alpha = -phi
        half = half_min_rad
    elif math.pi - half < half_min_rad:          # ... or at alpha = -phi + pi
        half = math.pi - half_min_rad
    for i in range(2):
        a = wrap_pi(-phi + (half if i == 0 else -half))
        u = math.cos(a) * br + math.sin(a) * bt
        # (b_tet[0], b_tet[2]) = (cb u - sb bh, sb u + cb bh): the rows tau and k of Eq. 20
        b = math.atan2(b_tet[2] * u - b_tet[0] * bh, b_tet[0] * u + b_tet[2] * bh)
        out[i, 0] = a
        out[i, 1] = b
    return out


@njit(cache=True)
def in_joint_range(alpha, beta):
    """|alpha|, |beta| < 90 deg: the upward tether as the two-axis joint can hold it."""
    return abs(alpha) < HALF_PI and abs(beta) < HALF_PI


@njit(cache=True)
def plausible_seed(alpha, beta):
    """A branch worth a hypothesis: inside the joint's range and below the tumbling energy,
    i.e. the potential part of Vtilde (Eq. 18'' at zero rates) < 3 -- a gravity-gradient
    tether that does not tumble has Vtilde < 3 (Sec. V), and its potential alone is less."""
    if not in_joint_range(alpha, beta):
        return False
    sa, ca, sb = math.sin(alpha), math.cos(alpha), math.sin(beta)
    return 3.0 * sa * sa + 3.0 * ca * ca * sb * sb + sb * sb < 3.0


@njit(cache=True)
def half_separation_min(b_sat, r_sc_t2, r_tet_t2):
    """``sqrt(2 sigma_c)``: how far the noise can move a branch from the meeting point.

    ``sigma_c`` is the 1-sigma of ``b_tet[1] / rho`` from the TAM noise of ``b_tet[1]`` and of
    the horizontal field (Eq. 27's two contributions); near ``cos(delta) = 1`` a change
    ``sigma_c`` of the cosine moves ``delta`` by ``sqrt(2 sigma_c)``.
    """
    rho = math.hypot(b_sat[0], b_sat[1])
    if not rho > 0.0:
        return 0.0
    sigma_c = math.sqrt(r_tet_t2[1] + 0.5 * (r_sc_t2[0] + r_sc_t2[1])) / rho
    return math.sqrt(2.0 * sigma_c)


@njit(cache=True)
def seed_prior(x_out, Y_out, alpha, beta, angle_prior_rad, rate_prior_rad_s):
    """One hypothesis at (alpha, beta, 0, 0) with the diagonal prior information."""
    x_out[:] = 0.0
    x_out[0] = alpha
    x_out[1] = beta
    Y_out[:, :] = 0.0
    Y_out[0, 0] = 1.0 / angle_prior_rad ** 2
    Y_out[1, 1] = 1.0 / angle_prior_rad ** 2
    Y_out[2, 2] = 1.0 / rate_prior_rad_s ** 2
    Y_out[3, 3] = 1.0 / rate_prior_rad_s ** 2


@njit(cache=True)
def log_det_s(x, Y, b_sat_t, r_sc_t2, r_tet_t2):
    """``log det S`` of the innovation covariance ``S = H P- H^T + R_k`` at the prediction
    (the normalising term of the measurement likelihood; NaN if S is not positive definite)."""
    H = ekf.jacobian_h(x, b_sat_t)
    P = ekf.inv_spd(Y)
    S = ekf.effective_noise_cov(x, r_sc_t2, r_tet_t2)
    for i in range(3):
        for j in range(3):
            s = 0.0
            for k in range(2):                   # the rate columns of H are zero
                for m in range(2):
                    s += H[i, k] * P[k, m] * H[j, m]
            S[i, j] += s
    L = ekf._cholesky(0.5 * (S + S.T))
    return 2.0 * (math.log(L[0, 0]) + math.log(L[1, 1]) + math.log(L[2, 2]))
