"""Orbit: two-body + J2 gravity in ECI, the orbital frame (r, ϑ, h), circular states, elements.

Gravity (zonal J2 only; Earth-fixed z = ECI z, so J2 needs no Earth rotation):

    a = −μ r / |r|³ · [1 + (3/2) J2 (R/|r|)² (1 − 5 z²/|r|²)]   in x, y
    a_z = −μ z / |r|³ · [1 + (3/2) J2 (R/|r|)² (3 − 5 z²/|r|²)]

(Vallado, *Fundamentals of Astrodynamics*, Eq. 8-30). Potential
U = −μ/r · [1 − (J2/2)(R/r)² (3 z²/r² − 1)], so E = v²/2 + U and h_z are conserved with J2.

The hot functions are ``@numba.njit(cache=True)`` and take plain float64 arrays; the
electrodynamic force is added by the simulator (or through ``accel_extra`` in
:func:`propagate`).
"""
from __future__ import annotations

import math
from typing import Callable, NamedTuple

import numba
import numpy as np

from bench.errors import BenchError
from bench.plant.constants import J2, MU_EARTH_M3_S2, R_EARTH_M, TWO_PI


@numba.njit(cache=True)
def accel_two_body_m_s2(r_eci_m):
    """Point-mass gravity −μ r/|r|³ (m/s²), (3,) ECI."""
    r2 = r_eci_m[0] ** 2 + r_eci_m[1] ** 2 + r_eci_m[2] ** 2
    k = -MU_EARTH_M3_S2 / (r2 * math.sqrt(r2))
    return k * r_eci_m


@numba.njit(cache=True)
def accel_m_s2(r_eci_m):
    """Two-body + J2 gravity (m/s²), (3,) ECI, from a (3,) ECI position in m."""
    x = r_eci_m[0]
    y = r_eci_m[1]
    z = r_eci_m[2]
    r2 = x * x + y * y + z * z
    r = math.sqrt(r2)
    k = -MU_EARTH_M3_S2 / (r2 * r)
    q = 1.5 * J2 * R_EARTH_M * R_EARTH_M / r2
    zz = 5.0 * z * z / r2
    out = np.empty(3)
    out[0] = k * x * (1.0 + q * (1.0 - zz))
    out[1] = k * y * (1.0 + q * (1.0 - zz))
    out[2] = k * z * (1.0 + q * (3.0 - zz))
    return out


@numba.njit(cache=True)
def potential_j_kg(r_eci_m, with_j2):
    """Gravitational potential U (J/kg) of :func:`accel_m_s2` (a = −∇U), J2 term optional."""
    r2 = r_eci_m[0] ** 2 + r_eci_m[1] ** 2 + r_eci_m[2] ** 2
    r = math.sqrt(r2)
    u = -MU_EARTH_M3_S2 / r
    if with_j2:
        u *= 1.0 - 0.5 * J2 * (R_EARTH_M * R_EARTH_M / r2) * (3.0 * r_eci_m[2] ** 2 / r2 - 1.0)
    return u


@numba.njit(cache=True)
def orbital_frame(r_eci_m, v_eci_m_s):
    """Rotation ECI → orbital frame: rows (r̂, ϑ̂, ĥ) in ECI, so ``b_orb = R @ b_eci``.

    r̂ = r/|r|, ĥ = (r × v)/|r × v|, ϑ̂ = ĥ × r̂ (along v on a circular orbit).
    """
    out = np.empty((3, 3))
    rn = math.sqrt(r_eci_m[0] ** 2 + r_eci_m[1] ** 2 + r_eci_m[2] ** 2)
    for k in range(3):
        out[0, k] = r_eci_m[k] / rn
    hx = r_eci_m[1] * v_eci_m_s[2] - r_eci_m[2] * v_eci_m_s[1]
    hy = r_eci_m[2] * v_eci_m_s[0] - r_eci_m[0] * v_eci_m_s[2]
    hz = r_eci_m[0] * v_eci_m_s[1] - r_eci_m[1] * v_eci_m_s[0]
    hn = math.sqrt(hx * hx + hy * hy + hz * hz)
    out[2, 0] = hx / hn
    out[2, 1] = hy / hn
    out[2, 2] = hz / hn
    out[1, 0] = out[2, 1] * out[0, 2] - out[2, 2] * out[0, 1]
    out[1, 1] = out[2, 2] * out[0, 0] - out[2, 0] * out[0, 2]
    out[1, 2] = out[2, 0] * out[0, 1] - out[2, 1] * out[0, 0]
    return out


def circular_state(alt_m: float, inc_rad: float, raan_rad: float = 0.0,
                   arg_lat_rad: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """ECI position (m) and velocity (m/s) on a circular orbit.

    The radius is ``R_EARTH_M + alt_m`` (altitude above the equatorial radius, a sphere — not
    the geodetic altitude) and the speed the **two-body** circular speed √(μ/r). With J2 this
    state is slightly non-circular (the J2-circular speed differs by O(J2) ≈ 1e-3 relative and
    depends on latitude); the radius then oscillates by a few km per orbit, which the deorbit
    (450 km of decay) does not care about.

    Parameters
    ----------
    alt_m : float
        Altitude above R_EARTH_M (m), > -R_EARTH_M; a LEO value is expected.
    inc_rad, raan_rad, arg_lat_rad : float
        Inclination, right ascension of the ascending node and argument of latitude (rad).
    """
    if not math.isfinite(alt_m) or alt_m <= -0.9 * R_EARTH_M:
        raise BenchError(f"circular_state: altitude must be a finite value above the Earth's "
                         f"centre, e.g. 650e3 m (got {alt_m!r})")
    for name, val in (("inc_rad", inc_rad), ("raan_rad", raan_rad), ("arg_lat_rad", arg_lat_rad)):
        if not math.isfinite(val):
            raise BenchError(f"circular_state: {name} must be finite (got {val!r})")
    r = R_EARTH_M + alt_m
    v = math.sqrt(MU_EARTH_M3_S2 / r)
    cO, sO = math.cos(raan_rad), math.sin(raan_rad)
    ci, si = math.cos(inc_rad), math.sin(inc_rad)
    cu, su = math.cos(arg_lat_rad), math.sin(arg_lat_rad)
    # perifocal-like (node line, in-plane normal) basis rotated by RAAN and inclination
    p_hat = np.array([cO * cu - sO * su * ci, sO * cu + cO * su * ci, su * si])
    q_hat = np.array([-cO * su - sO * cu * ci, -sO * su + cO * cu * ci, cu * si])
    return r * p_hat, v * q_hat


class Elements(NamedTuple):
    """Osculating elements of a two-body orbit (arrays if the input was (N, 3))."""

    a_m: np.ndarray | float          # semi-major axis
    e: np.ndarray | float            # eccentricity
    inc_rad: np.ndarray | float      # inclination [0, π]
    raan_rad: np.ndarray | float     # right ascension of the ascending node [0, 2π)
    arg_lat_rad: np.ndarray | float  # argument of latitude u = ω + ν [0, 2π)


def elements(r_eci_m, v_eci_m_s) -> Elements:
    """Osculating two-body elements from ECI state(s), for reporting decay and drift.

    Accepts (3,) or (N, 3) arrays. The argument of latitude is measured from the ascending node
    in the orbit plane, so it is defined for circular orbits; RAAN is undefined (returned 0)
    for an equatorial orbit.
    """
    r = np.asarray(r_eci_m, dtype=float)
    v = np.asarray(v_eci_m_s, dtype=float)
    if r.shape != v.shape or r.shape[-1] != 3:
        raise BenchError(f"elements: r and v must both be (3,) or (N, 3) (got {r.shape}, {v.shape})")
    rn = np.linalg.norm(r, axis=-1)
    vn2 = np.sum(v * v, axis=-1)
    h = np.cross(r, v)
    hn = np.linalg.norm(h, axis=-1)
    energy = 0.5 * vn2 - MU_EARTH_M3_S2 / rn
    a = -MU_EARTH_M3_S2 / (2.0 * energy)
    e_vec = np.cross(v, h) / MU_EARTH_M3_S2 - r / rn[..., None]
    e = np.linalg.norm(e_vec, axis=-1)
    inc = np.arccos(np.clip(h[..., 2] / hn, -1.0, 1.0))
    node = np.stack([-h[..., 1], h[..., 0], np.zeros_like(hn)], axis=-1)  # z × h
    nn = np.linalg.norm(node, axis=-1)
    equatorial = nn < 1e-12 * hn
    raan = np.where(equatorial, 0.0, np.arctan2(node[..., 1], node[..., 0])) % TWO_PI
    # u = angle from the node line to r, measured about h
    n_hat = np.where(equatorial[..., None], np.array([1.0, 0.0, 0.0]),
                     node / np.where(nn > 0, nn, 1.0)[..., None])
    cos_u = np.sum(n_hat * r, axis=-1) / rn
    sin_u = np.sum(np.cross(n_hat, r) * h, axis=-1) / (rn * hn)
    u = np.arctan2(sin_u, cos_u) % TWO_PI
    if r.ndim == 1:
        return Elements(float(a), float(e), float(inc), float(raan), float(u))
    return Elements(a, e, inc, raan, u)


@numba.njit(cache=True)
def rk4_step(r_eci_m, v_eci_m_s, dt_s, with_j2):
    """One classical RK4 step of the gravity-only orbit (two-body, + J2 if ``with_j2``)."""
    def acc(r):
        return accel_m_s2(r) if with_j2 else accel_two_body_m_s2(r)

    k1v = acc(r_eci_m)
    k1r = v_eci_m_s
    k2v = acc(r_eci_m + 0.5 * dt_s * k1r)
    k2r = v_eci_m_s + 0.5 * dt_s * k1v
    k3v = acc(r_eci_m + 0.5 * dt_s * k2r)
    k3r = v_eci_m_s + 0.5 * dt_s * k2v
    k4v = acc(r_eci_m + dt_s * k3r)
    k4r = v_eci_m_s + dt_s * k3v
    r_new = r_eci_m + dt_s / 6.0 * (k1r + 2.0 * k2r + 2.0 * k3r + k4r)
    v_new = v_eci_m_s + dt_s / 6.0 * (k1v + 2.0 * k2v + 2.0 * k3v + k4v)
    return r_new, v_new


@numba.njit(cache=True)
def _propagate_gravity(r0, v0, n_steps, dt_s, with_j2):
    rs = np.empty((n_steps + 1, 3))
    vs = np.empty((n_steps + 1, 3))
    rs[0] = r0
    vs[0] = v0
    r = r0.copy()
    v = v0.copy()
    for i in range(n_steps):
        r, v = rk4_step(r, v, dt_s, with_j2)
        rs[i + 1] = r
        vs[i + 1] = v
    return rs, vs


def propagate(r_eci_m, v_eci_m_s, t_span_s: float, dt_s: float,
              accel_extra: Callable[[float, np.ndarray, np.ndarray], np.ndarray] | None = None,
              j2: bool = True):
    """Propagate an orbit with fixed-step RK4; returns ``(t_s, r_m, v_m_s)`` histories.

    Parameters
    ----------
    r_eci_m, v_eci_m_s : array_like (3,)
        Initial ECI state.
    t_span_s : float
        Duration (s), > 0. The last step is shortened so the run ends exactly at ``t_span_s``.
    dt_s : float
        Step (s), 0 < dt_s ≤ t_span_s. 10 s keeps RK4's energy error ≲ 1e-9 per orbit in LEO.
    accel_extra : callable ``(t_s, r, v) -> (3,)`` or None
        A perturbing acceleration (m/s², ECI) added to gravity, e.g. the ED force per mass.
        ``None`` runs the compiled gravity-only loop (fast).
    j2 : bool
        Include J2 (default) or use pure two-body gravity.
    """
    r0 = np.array(r_eci_m, dtype=float).reshape(3)
    v0 = np.array(v_eci_m_s, dtype=float).reshape(3)
    if not (math.isfinite(t_span_s) and t_span_s > 0):
        raise BenchError(f"propagate: t_span_s must be > 0 s (got {t_span_s!r})")
    if not (math.isfinite(dt_s) and 0 < dt_s <= t_span_s):
        raise BenchError(f"propagate: dt_s must be in (0, t_span_s={t_span_s}] s (got {dt_s!r})")
    if not (np.all(np.isfinite(r0)) and np.all(np.isfinite(v0))) or np.linalg.norm(r0) < 1.0:
        raise BenchError("propagate: the initial state must be finite with |r| > 0")
    n_full = int(math.floor(t_span_s / dt_s + 1e-9))
    rest = t_span_s - n_full * dt_s
    if accel_extra is None:
        rs, vs = _propagate_gravity(r0, v0, n_full, float(dt_s), bool(j2))
        t = np.arange(n_full + 1) * dt_s
        if rest > 1e-9 * dt_s:
            r1, v1 = rk4_step(rs[-1].copy(), vs[-1].copy(), rest, bool(j2))
            rs = np.vstack([rs, r1])
            vs = np.vstack([vs, v1])
            t = np.append(t, t_span_s)
        return t, rs, vs

    return _propagate_with_extra(r0, v0, dt_s, n_full, rest, accel_extra, j2)


def _propagate_with_extra(r0, v0, dt_s, n_full, rest, accel_extra, j2):
    """The Python RK4 loop of :func:`propagate` with a perturbing acceleration."""
    grav = accel_m_s2 if j2 else accel_two_body_m_s2
    probe = np.asarray(accel_extra(0.0, r0, v0), dtype=float)
    if probe.shape != (3,) or not np.all(np.isfinite(probe)):
        raise BenchError("propagate: accel_extra(t, r, v) must return a finite (3,) ECI "
                         f"acceleration in m/s^2 (got shape {probe.shape}: {probe})")

    def f(t, r, v):
        return v, grav(r) + np.asarray(accel_extra(t, r, v), dtype=float)

    steps = [dt_s] * n_full + ([rest] if rest > 1e-9 * dt_s else [])
    ts, rs, vs = [0.0], [r0], [v0]
    t, r, v = 0.0, r0, v0
    for h in steps:
        k1r, k1v = f(t, r, v)
        k2r, k2v = f(t + h / 2, r + h / 2 * k1r, v + h / 2 * k1v)
        k3r, k3v = f(t + h / 2, r + h / 2 * k2r, v + h / 2 * k2v)
        k4r, k4v = f(t + h, r + h * k3r, v + h * k3v)
        r = r + h / 6 * (k1r + 2 * k2r + 2 * k3r + k4r)
        v = v + h / 6 * (k1v + 2 * k2v + 2 * k3v + k4v)
        t += h
        ts.append(t)
        rs.append(r)
        vs.append(v)
    return np.array(ts), np.array(rs), np.array(vs)


def raan_rate_j2_rad_s(a_m: float, e: float, inc_rad: float) -> float:
    """Secular RAAN drift from J2: dΩ/dt = −(3/2) n J2 (R/p)² cos i (Vallado Eq. 9-41)."""
    n = math.sqrt(MU_EARTH_M3_S2 / a_m**3)
    p = a_m * (1.0 - e * e)
    return -1.5 * n * J2 * (R_EARTH_M / p) ** 2 * math.cos(inc_rad)
