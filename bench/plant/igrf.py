"""Geomagnetic field: IGRF-14 spherical harmonics from cached Gauss coefficients.

The Gauss coefficients come from the ``IGRF14.shc`` file bundled with ``ppigrf`` (read once,
never downloaded), interpolated linearly in time to the epoch like ``ppigrf`` (its pandas
``interpolate(method='time')`` between the 5-year models; 2025–2030 uses the predictive
secular variation built into the file's 2030 column), and truncated to ``nmax`` (default 10,
the paper's "10th-order IGRF"; the full model is 13).

Geocentric spherical harmonics (IAGA convention, a = 6371.2 km):

    V = a Σ_n (a/r)^{n+1} Σ_m (g_n^m cos mφ + h_n^m sin mφ) P_n^m(cos θ)
    B_r = (n+1)(a/r)^{n+2} (g cos + h sin) P,  B_θ = −(a/r)^{n+2} (g cos + h sin) dP/dθ,
    B_φ = −(a/r)^{n+2} m (−g sin + h cos) P / sin θ,

with Schmidt semi-normalised P_n^m (recursion in :func:`_schmidt_legendre`). At the poles
(sin θ < 1e-10) the point is moved 1e-10 rad off the pole along its meridian: B is smooth there,
the Cartesian result changes by ~1e-10 relative, and no 0/0 occurs.
"""
from __future__ import annotations

import math
from datetime import datetime, timezone
from functools import lru_cache
from pathlib import Path

import numba
import numpy as np

from bench.errors import BenchError
from bench.plant.constants import R_EARTH_IGRF_M
from bench.plant.frames import (_as_utc, ecef_to_eci, eci_to_ecef, gmst0_rad, gmst_rad)

NMAX_FILE = 13
__all__ = ["IGRF", "b_ecef_nt", "b_eci_nt", "gmst_rad", "gmst0_rad", "coefficients",
           "shc_path"]


def shc_path() -> Path:
    """Path of the IGRF-14 coefficient file bundled with ppigrf (ppigrf's ``shc_fn_igrf14``:
    ``IGRF14.shc`` beside its module). Found without importing ppigrf, which imports pandas
    and pyarrow: 0.5-0.8 s of the plant's start-up on the host, 22.7 s of its 93 s of imports
    under TCG in the vcan micro-VM, for a file name."""
    import importlib.util

    spec = importlib.util.find_spec("ppigrf")
    if spec is None or not spec.submodule_search_locations:  # pragma: no cover - hard dep
        raise BenchError("ppigrf is not installed; it carries the IGRF-14 coefficients "
                         "(pip install ppigrf==2.1.0)")
    path = Path(next(iter(spec.submodule_search_locations))) / "IGRF14.shc"
    if not path.is_file():
        raise BenchError(f"IGRF-14 coefficient file not found at {path}; reinstall ppigrf")
    return path


def _decimal_year_to_datetime(y: float) -> datetime:
    """As ppigrf.yearfrac_to_datetime: year + fraction × (365 or 366) days."""
    year = int(y)
    leap = (year % 4 == 0 and year % 100 != 0) or year % 400 == 0
    start = datetime(year, 1, 1, tzinfo=timezone.utc)
    return start + (y - year) * (366 if leap else 365) * (datetime(2000, 1, 2) - datetime(2000, 1, 1))


@lru_cache(maxsize=4)
def _read_shc(path: str):
    """Parse an .shc file → (epochs as datetimes, g[t, n, m], h[t, n, m]) in nT."""
    times = None
    rows = []
    header_left = 2
    with open(path) as fh:
        for line in fh:
            if line.startswith("#") or not line.strip():
                continue
            if header_left == 2:
                header_left -= 1
                continue
            if header_left == 1:
                times = [_decimal_year_to_datetime(float(x)) for x in line.split()]
                header_left -= 1
                continue
            parts = line.split()
            rows.append((int(parts[0]), int(parts[1]), [float(x) for x in parts[2:]]))
    if times is None or not rows:
        raise BenchError(f"{path}: not a readable .shc coefficient file")
    nt = len(times)
    g = np.zeros((nt, NMAX_FILE + 1, NMAX_FILE + 1))
    h = np.zeros((nt, NMAX_FILE + 1, NMAX_FILE + 1))
    for n, m, vals in rows:
        if len(vals) != nt:
            raise BenchError(f"{path}: row n={n} m={m} has {len(vals)} values, expected {nt}")
        if m >= 0:
            g[:, n, m] = vals
        else:
            h[:, n, -m] = vals
    return tuple(times), g, h


def coefficients(epoch: datetime, nmax: int = 10) -> tuple[np.ndarray, np.ndarray]:
    """Schmidt semi-normalised Gauss coefficients (nT) at ``epoch``, truncated to ``nmax``.

    Returns ``(g, h)``, each (nmax+1, nmax+1) indexed [n, m] (zeros for m > n and n = 0).
    """
    if not isinstance(nmax, (int, np.integer)) or not 1 <= nmax <= NMAX_FILE:
        raise BenchError(f"IGRF nmax must be an integer in 1..{NMAX_FILE} (got {nmax!r})")
    if not isinstance(epoch, datetime):
        raise BenchError(f"IGRF epoch must be a datetime, e.g. datetime(2027, 3, 21) (got {epoch!r})")
    times, g_all, h_all = _read_shc(str(shc_path()))
    t = _as_utc(epoch)
    if t < times[0] or t > times[-1]:
        raise BenchError(f"IGRF-14 covers {times[0].date()} .. {times[-1].date()}; epoch {t.date()} "
                         "is outside it (choose an epoch in that range)")
    k = max(i for i in range(len(times) - 1) if times[i] <= t) if t < times[-1] else len(times) - 2
    w = (t - times[k]).total_seconds() / (times[k + 1] - times[k]).total_seconds()
    g = (1.0 - w) * g_all[k] + w * g_all[k + 1]
    h = (1.0 - w) * h_all[k] + w * h_all[k + 1]
    return (np.ascontiguousarray(g[: nmax + 1, : nmax + 1]),
            np.ascontiguousarray(h[: nmax + 1, : nmax + 1]))


def _recursion_tables(nmax: int):
    """Constant factors of the Schmidt recursion, so the compiled loop only multiplies/adds."""
    k_nn = np.zeros(nmax + 1)
    a_nm = np.zeros((nmax + 1, nmax + 1))
    b_nm = np.zeros((nmax + 1, nmax + 1))
    for n in range(2, nmax + 1):
        k_nn[n] = math.sqrt((2.0 * n - 1.0) / (2.0 * n))
    for n in range(1, nmax + 1):
        for m in range(n):
            den = math.sqrt(n * n - m * m)
            a_nm[n, m] = (2.0 * n - 1.0) / den
            if n >= 2:
                b_nm[n, m] = math.sqrt((n - 1.0) ** 2 - m * m) / den
    return k_nn, a_nm, b_nm


# module-level arrays are frozen into the compiled code as constants
_K_NN, _A_NM, _B_NM = _recursion_tables(NMAX_FILE)


@numba.njit(cache=True)
def _schmidt_legendre(cos_t, sin_t, nmax, p, dp):
    """Schmidt semi-normalised P_n^m(cos θ) and dP_n^m/dθ into p, dp [n, m].

    P_0^0 = 1, P_1^1 = sin θ, P_n^n = √((2n−1)/2n) sin θ P_{n−1}^{n−1} (n ≥ 2),
    P_n^m = [(2n−1) cos θ P_{n−1}^m − √((n−1)² − m²) P_{n−2}^m] / √(n² − m²)  (n > m)
    (the square-root factors are precomputed in ``_K_NN``, ``_A_NM``, ``_B_NM``).
    """
    p[0, 0] = 1.0
    dp[0, 0] = 0.0
    for n in range(1, nmax + 1):
        if n == 1:
            p[1, 1] = sin_t
            dp[1, 1] = cos_t
        else:
            k = _K_NN[n]
            p[n, n] = k * sin_t * p[n - 1, n - 1]
            dp[n, n] = k * (sin_t * dp[n - 1, n - 1] + cos_t * p[n - 1, n - 1])
        for m in range(0, n):
            a = _A_NM[n, m]
            pn = a * cos_t * p[n - 1, m]
            dpn = a * (cos_t * dp[n - 1, m] - sin_t * p[n - 1, m])
            if n >= 2 and m <= n - 2:
                b = _B_NM[n, m]
                pn -= b * p[n - 2, m]
                dpn -= b * dp[n - 2, m]
            p[n, m] = pn
            dp[n, m] = dpn


@numba.njit(cache=True)
def b_ecef_nt(r_ecef_m, g, h, nmax):
    """Main field (nT), (3,) ECEF Cartesian, at the ECEF position ``r_ecef_m`` (m).

    ``g``, ``h``: Schmidt semi-normalised Gauss coefficients (nT) indexed [n, m], at least
    (nmax+1, nmax+1) (from :class:`IGRF` or :func:`coefficients`); a larger ``nmax`` is cut
    to what the arrays hold. Cost ≈ 0.5-1 µs at nmax = 10 (``bench/perf/igrf_speed.py``).
    """
    # never read past the coefficient arrays or the recursion tables
    nmax = min(nmax, g.shape[0] - 1, h.shape[0] - 1, NMAX_FILE)
    x = r_ecef_m[0]
    y = r_ecef_m[1]
    z = r_ecef_m[2]
    r = math.sqrt(x * x + y * y + z * z)
    rho = math.sqrt(x * x + y * y)
    theta = math.atan2(rho, z)
    phi = math.atan2(y, x)
    if math.sin(theta) < 1e-10:  # pole: step off along the φ meridian (see module doc)
        theta = 1e-10 if theta < 1.0 else math.pi - 1e-10
    ct = math.cos(theta)
    st = math.sin(theta)
    p = np.empty((nmax + 1, nmax + 1))
    dp = np.empty((nmax + 1, nmax + 1))
    _schmidt_legendre(ct, st, nmax, p, dp)
    # cos mφ, sin mφ by the angle-addition recursion
    cm = np.empty(nmax + 1)
    sm = np.empty(nmax + 1)
    c1 = math.cos(phi)
    s1 = math.sin(phi)
    cm[0] = 1.0
    sm[0] = 0.0
    for m in range(1, nmax + 1):
        cm[m] = cm[m - 1] * c1 - sm[m - 1] * s1
        sm[m] = sm[m - 1] * c1 + cm[m - 1] * s1
    ar = R_EARTH_IGRF_M / r
    arn = ar * ar  # (a/r)^(n+2) starts at n = 0
    br = 0.0
    bt = 0.0
    bp = 0.0
    for n in range(1, nmax + 1):
        arn *= ar
        sr = 0.0
        stt = 0.0
        sp = 0.0
        for m in range(0, n + 1):
            gc = g[n, m] * cm[m] + h[n, m] * sm[m]
            sr += gc * p[n, m]
            stt += gc * dp[n, m]
            sp += m * (-g[n, m] * sm[m] + h[n, m] * cm[m]) * p[n, m]
        br += (n + 1.0) * arn * sr
        bt -= arn * stt
        bp -= arn * sp
    bp /= st
    out = np.empty(3)
    # r̂ = (sθcφ, sθsφ, cθ), θ̂ = (cθcφ, cθsφ, −sθ), φ̂ = (−sφ, cφ, 0)
    out[0] = br * st * c1 + bt * ct * c1 - bp * s1
    out[1] = br * st * s1 + bt * ct * s1 + bp * c1
    out[2] = br * ct - bt * st
    return out


@numba.njit(cache=True)
def b_eci_nt(r_eci_m, t_s, gmst0_rad, g, h, nmax):
    """Main field (nT) in ECI at ECI position ``r_eci_m`` (m), ``t_s`` s after the epoch.

    ECEF = ECI rotated about z by GMST (no precession/nutation, see :mod:`bench.plant.frames`).
    """
    theta = gmst_rad(t_s, gmst0_rad)
    return ecef_to_eci(b_ecef_nt(eci_to_ecef(r_eci_m, theta), g, h, nmax), theta)


class IGRF:
    """IGRF-14 at one epoch, truncated to ``nmax``: the arrays the njit functions take.

    Attributes
    ----------
    epoch : datetime (UTC)
    nmax : int
    g, h : ndarray (nmax+1, nmax+1)
        Schmidt semi-normalised Gauss coefficients (nT), [n, m].
    gmst0_rad : float
        Greenwich mean sidereal angle at the epoch (rad).

    Examples
    --------
    >>> field = IGRF(datetime(2027, 3, 21), nmax=10)
    >>> b = b_eci_nt(r_eci, t_s, field.gmst0_rad, field.g, field.h, field.nmax)  # in njit code
    """

    def __init__(self, epoch: datetime, nmax: int = 10):
        self.g, self.h = coefficients(epoch, nmax)
        self.epoch = _as_utc(epoch)
        self.nmax = int(nmax)
        self.gmst0_rad = gmst0_rad(self.epoch)

    def b_ecef_nt(self, r_ecef_m) -> np.ndarray:
        """Field (nT, ECEF) at one (3,) or many (N, 3) ECEF positions (m)."""
        r = np.asarray(r_ecef_m, dtype=float)
        if r.shape == (3,):
            return b_ecef_nt(r, self.g, self.h, self.nmax)
        if r.ndim != 2 or r.shape[1] != 3:
            raise BenchError(f"IGRF.b_ecef_nt: positions must be (3,) or (N, 3) (got {r.shape})")
        return np.array([b_ecef_nt(ri, self.g, self.h, self.nmax) for ri in r])

    def b_eci_nt(self, r_eci_m, t_s) -> np.ndarray:
        """Field (nT, ECI) at ECI position(s) (m) and time(s) ``t_s`` after the epoch."""
        r = np.asarray(r_eci_m, dtype=float)
        if r.shape == (3,):
            return b_eci_nt(r, float(t_s), self.gmst0_rad, self.g, self.h, self.nmax)
        t = np.broadcast_to(np.asarray(t_s, dtype=float), r.shape[:1])
        return np.array([b_eci_nt(ri, ti, self.gmst0_rad, self.g, self.h, self.nmax)
                         for ri, ti in zip(r, t)])

    def __repr__(self) -> str:
        return f"IGRF(epoch={self.epoch.isoformat()}, nmax={self.nmax})"
