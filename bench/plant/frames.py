"""Frame helpers: ECI <-> ECEF (GMST about z), ECEF <-> geodetic (WGS-84), time conventions.

Conventions (see ``docs/physics_environment.md``):

- ECI is inertial with z along Earth's spin axis. No precession, nutation or polar motion:
  ECEF is ECI rotated about z by the Greenwich mean sidereal angle θ_G, so
  ``r_ecef = Rz(θ_G) r_eci`` with ``Rz(θ) = [[c, s, 0], [-s, c, 0], [0, 0, 1]]``.
- θ_G(t) = θ_G0 + ω_E t, where t is seconds since the run's epoch and θ_G0 the GMST at the
  epoch (IAU-82 formula, UT1 taken equal to UTC: the ≤ 0.9 s difference is a 4e-3° rotation).
- Geodetic latitude/altitude on the WGS-84 ellipsoid (what PyIRI and ppigrf.igrf use).

The njit functions take and return plain floats and float64 arrays so the simulator can call
them from compiled loops.
"""
from __future__ import annotations

import math
from datetime import datetime, timezone

import numba
import numpy as np

from bench.plant.constants import OMEGA_EARTH_RAD_S, R_EARTH_M, TWO_PI, WGS84_F

WGS84_E2 = WGS84_F * (2.0 - WGS84_F)          # first eccentricity squared
WGS84_B_M = R_EARTH_M * (1.0 - WGS84_F)       # polar semi-axis
_J2000 = datetime(2000, 1, 1, 12, 0, 0, tzinfo=timezone.utc)


def _as_utc(epoch: datetime) -> datetime:
    """Treat a naive datetime as UTC (the bench's convention)."""
    if epoch.tzinfo is None:
        return epoch.replace(tzinfo=timezone.utc)
    return epoch.astimezone(timezone.utc)


def gmst0_rad(epoch: datetime) -> float:
    """Greenwich mean sidereal angle at ``epoch`` (rad, in [0, 2π)).

    IAU-82 (Vallado, *Fundamentals of Astrodynamics*, Eq. 3-47) with UT1 = UTC:
    θ = 67310.54841 s + (876600 h + 8640184.812866 s) T + 0.093104 T² − 6.2e-6 T³,
    T in Julian centuries of UT1 since J2000.
    """
    t_cent = (_as_utc(epoch) - _J2000).total_seconds() / (86400.0 * 36525.0)
    theta_s = (67310.54841 + (876600.0 * 3600.0 + 8640184.812866) * t_cent
               + 0.093104 * t_cent**2 - 6.2e-6 * t_cent**3)
    return math.radians((theta_s % 86400.0) / 240.0) % TWO_PI


def ut_hours(epoch: datetime, t_s: float = 0.0) -> float:
    """Universal time of day (h, [0, 24)) at ``t_s`` seconds after ``epoch``."""
    e = _as_utc(epoch)
    sod = e.hour * 3600.0 + e.minute * 60.0 + e.second + e.microsecond * 1e-6
    return ((sod + t_s) % 86400.0) / 3600.0


@numba.njit(cache=True)
def gmst_rad(t_s_since_epoch, gmst0_rad):
    """GMST θ_G (rad, [0, 2π)) at ``t_s_since_epoch`` s after the epoch: θ_G0 + ω_E t."""
    return (gmst0_rad + OMEGA_EARTH_RAD_S * t_s_since_epoch) % TWO_PI


@numba.njit(cache=True)
def eci_to_ecef(v_eci, theta_rad):
    """Rotate a (3,) vector from ECI to ECEF by the sidereal angle ``theta_rad`` about z."""
    c = math.cos(theta_rad)
    s = math.sin(theta_rad)
    out = np.empty(3)
    out[0] = c * v_eci[0] + s * v_eci[1]
    out[1] = -s * v_eci[0] + c * v_eci[1]
    out[2] = v_eci[2]
    return out


@numba.njit(cache=True)
def ecef_to_eci(v_ecef, theta_rad):
    """Rotate a (3,) vector from ECEF to ECI (inverse of :func:`eci_to_ecef`)."""
    c = math.cos(theta_rad)
    s = math.sin(theta_rad)
    out = np.empty(3)
    out[0] = c * v_ecef[0] - s * v_ecef[1]
    out[1] = s * v_ecef[0] + c * v_ecef[1]
    out[2] = v_ecef[2]
    return out


@numba.njit(cache=True)
def ecef_to_geodetic(r_ecef_m):
    """WGS-84 geodetic (lat_rad, lon_rad, alt_m) of an ECEF position.

    Bowring's method with two refinement iterations of the parametric latitude; for LEO
    altitudes this is accurate to well below a millimetre. Longitude in (-π, π]; at the poles
    (p = 0) the longitude is 0.
    """
    x = r_ecef_m[0]
    y = r_ecef_m[1]
    z = r_ecef_m[2]
    a = R_EARTH_M
    b = WGS84_B_M
    e2 = WGS84_E2
    ep2 = e2 / (1.0 - e2)
    p = math.sqrt(x * x + y * y)
    lon = math.atan2(y, x)
    if p < 1e-9:
        lat = math.pi / 2.0 if z >= 0.0 else -math.pi / 2.0
        return lat, 0.0, abs(z) - b
    beta = math.atan2(z * a, p * b)  # Bowring's initial parametric latitude
    lat = 0.0
    for _ in range(3):
        sb = math.sin(beta)
        cb = math.cos(beta)
        lat = math.atan2(z + ep2 * b * sb * sb * sb, p - e2 * a * cb * cb * cb)
        beta = math.atan2((1.0 - WGS84_F) * math.sin(lat), math.cos(lat))
    sl = math.sin(lat)
    n_rad = a / math.sqrt(1.0 - e2 * sl * sl)
    # altitude formula well conditioned at all latitudes
    alt = p * math.cos(lat) + z * sl - a * a / n_rad
    return lat, lon, alt


@numba.njit(cache=True)
def geodetic_to_ecef(lat_rad, lon_rad, alt_m):
    """ECEF position (m) of a WGS-84 geodetic point."""
    sl = math.sin(lat_rad)
    cl = math.cos(lat_rad)
    n_rad = R_EARTH_M / math.sqrt(1.0 - WGS84_E2 * sl * sl)
    out = np.empty(3)
    out[0] = (n_rad + alt_m) * cl * math.cos(lon_rad)
    out[1] = (n_rad + alt_m) * cl * math.sin(lon_rad)
    out[2] = (n_rad * (1.0 - WGS84_E2) + alt_m) * sl
    return out
