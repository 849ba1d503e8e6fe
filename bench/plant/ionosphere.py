"""Ionosphere: electron density n_e from a cached PyIRI daily grid, or a constant.

The grid is PyIRI's ``main_library.IRI_density_1day`` (IRI climatology: CCIR foF2/M3000, the
monthly means of the two months around the day blended linearly, interpolated in solar
activity to F10.7) evaluated once per (day, F10.7, resolution, PyIRI version) on a regular
grid of (UT, geodetic latitude, longitude, altitude), and cached as ``.npz`` in
``.cache/ionosphere/`` under the project root (``$EDT_CACHE_DIR/ionosphere/`` if set).
Building, saving and loading the grid is :mod:`bench.plant.ionosphere_cache`'s (with the
IGRF coefficients' read, the only file the plant touches).

Interpolation (:func:`ne_m3`): multilinear in (UT, lat, lon, alt) of **log n_e**, so it is
linear in log n_e along the altitude (exponential between nodes, the natural shape above the
F2 peak) and never negative. Periodic in longitude (360°) and UT (24 h); clamped at the
latitude ends (±90°, the grid's nodes) and at the altitude ends (below ``alt_min`` the value at
``alt_min``; above ``alt_max`` the value at ``alt_max`` — the deorbit stays in 200–650 km).
The same day's grid is repeated every day of a run (no seasonal change over the months of a
deorbit; say so when comparing with the paper).

For njit code, :attr:`Ionosphere.params` is a tuple of plain values/arrays; call
``ne_m3(*ion.params, ut_h, lat_deg, lon_deg, alt_km)``. Mode 0 is the constant model
(``ne_const_m3 × ne_scale``, the paper's 5e11 m⁻³), mode 1 the grid (× ``ne_scale``).
"""
from __future__ import annotations

import math
from typing import Callable

import numba
import numpy as np

from bench.errors import BenchError
from bench.plant.frames import ecef_to_geodetic, eci_to_ecef, gmst_rad
# the daily grid's resolution, build and cache (re-exported: the model's public names)
from bench.plant.ionosphere_cache import (CACHE_FORMAT, F107_RANGE, NE_FLOOR_M3,  # noqa: F401
                                          GridResolution, cache_path, default_cache_dir,
                                          load_grid)

NE_PAPER_M3 = 5e11         # the paper's constant-density assumption (Sec. II, Eq. 1)
MODE_CONSTANT = 0
MODE_GRID = 1


# --------------------------------------------------------------------------- njit core
# The njit functions take the twelve fields of Ionosphere.params flattened (16 arguments with
# the point): numba compiles no Python objects (kernels.electron_density_m3 unpacks the tuple).

@numba.njit(cache=True)
def ne_m3(mode, ne_const_m3, ne_scale, log_ne, ut0_h, dut_h, lat0_deg, dlat_deg,
          lon0_deg, dlon_deg, alt0_km, dalt_km, ut_h, lat_deg, lon_deg, alt_km):
    """Electron density (m⁻³) at UT (h), geodetic latitude/longitude (deg) and altitude (km).

    The first twelve arguments are :attr:`Ionosphere.params`. Returns NaN if an input is not
    finite. ``log_ne`` has shape (n_ut, n_lat, n_lon, n_alt), natural log of m⁻³.
    """
    if mode == MODE_CONSTANT:
        return ne_const_m3 * ne_scale
    if not (math.isfinite(ut_h) and math.isfinite(lat_deg) and math.isfinite(lon_deg)
            and math.isfinite(alt_km)):
        return math.nan
    n_ut = log_ne.shape[0]
    n_lat = log_ne.shape[1]
    n_lon = log_ne.shape[2]
    n_alt = log_ne.shape[3]
    # UT and longitude: periodic
    xu = ((ut_h - ut0_h) / dut_h) % n_ut
    iu0 = min(int(xu), n_ut - 1)
    fu = xu - iu0
    iu1 = (iu0 + 1) % n_ut
    xo = ((lon_deg - lon0_deg) / dlon_deg) % n_lon
    io0 = min(int(xo), n_lon - 1)
    fo = xo - io0
    io1 = (io0 + 1) % n_lon
    # latitude and altitude: clamped to the grid
    xl = min(max((lat_deg - lat0_deg) / dlat_deg, 0.0), n_lat - 1.0)
    il0 = min(int(xl), n_lat - 2)
    fl = xl - il0
    xa = min(max((alt_km - alt0_km) / dalt_km, 0.0), n_alt - 1.0)
    ia0 = min(int(xa), n_alt - 2)
    fa = xa - ia0
    acc = 0.0
    for cu in range(2):
        iu = iu1 if cu else iu0
        wu = fu if cu else 1.0 - fu
        for cl in range(2):
            il = il0 + cl
            wl = fl if cl else 1.0 - fl
            for co in range(2):
                io = io1 if co else io0
                wo = fo if co else 1.0 - fo
                w = wu * wl * wo
                if w == 0.0:
                    continue
                acc += w * ((1.0 - fa) * log_ne[iu, il, io, ia0] + fa * log_ne[iu, il, io, ia0 + 1])
    return math.exp(acc) * ne_scale


@numba.njit(cache=True)
def ne_at_eci_m3(mode, ne_const_m3, ne_scale, log_ne, ut0_h, dut_h, lat0_deg, dlat_deg,
                 lon0_deg, dlon_deg, alt0_km, dalt_km, r_eci_m, t_s, gmst0_rad, ut_epoch_h):
    """n_e (m⁻³) at an ECI position, ``t_s`` s after an epoch whose UT of day is ``ut_epoch_h``.

    ECI → ECEF by GMST (:func:`bench.plant.frames.gmst_rad`), then WGS-84 geodetic.
    """
    if mode == MODE_CONSTANT:
        return ne_const_m3 * ne_scale
    r_ecef = eci_to_ecef(r_eci_m, gmst_rad(t_s, gmst0_rad))
    lat, lon, alt = ecef_to_geodetic(r_ecef)
    return ne_m3(mode, ne_const_m3, ne_scale, log_ne, ut0_h, dut_h, lat0_deg, dlat_deg,
                 lon0_deg, dlon_deg, alt0_km, dalt_km, ut_epoch_h + t_s / 3600.0,
                 math.degrees(lat), math.degrees(lon), alt / 1000.0)


@numba.njit(cache=True)
def _ne_many(params_mode, ne_const_m3, ne_scale, log_ne, ut0_h, dut_h, lat0_deg, dlat_deg,
             lon0_deg, dlon_deg, alt0_km, dalt_km, ut_h, lat_deg, lon_deg, alt_km):
    out = np.empty(ut_h.size)
    for i in range(ut_h.size):
        out[i] = ne_m3(params_mode, ne_const_m3, ne_scale, log_ne, ut0_h, dut_h, lat0_deg,
                       dlat_deg, lon0_deg, dlon_deg, alt0_km, dalt_km, ut_h[i], lat_deg[i],
                       lon_deg[i], alt_km[i])
    return out


# --------------------------------------------------------------------------- Python facade

class Ionosphere:
    """An n_e model the njit code can use through :attr:`params`.

    Build with :meth:`pyiri` (cached daily grid) or :meth:`constant`.
    """

    def __init__(self, mode: int, ne_const_m3: float, ne_scale: float, log_ne: np.ndarray,
                 ut_h: np.ndarray, lat_deg: np.ndarray, lon_deg: np.ndarray,
                 alt_km: np.ndarray, info: dict | None = None):
        if not (math.isfinite(ne_scale) and ne_scale >= 0.0):
            raise BenchError(f"ionosphere: ne_scale must be a finite value >= 0 (got {ne_scale!r})")
        if not (math.isfinite(ne_const_m3) and ne_const_m3 >= 0.0):
            raise BenchError(f"ionosphere: constant n_e must be >= 0 m^-3 (got {ne_const_m3!r})")
        self.mode = int(mode)
        self.ne_const_m3 = float(ne_const_m3)
        self.ne_scale = float(ne_scale)
        self.log_ne = np.ascontiguousarray(log_ne, dtype=np.float64)
        self.ut_h, self.lat_deg, self.lon_deg, self.alt_km = ut_h, lat_deg, lon_deg, alt_km
        self.info = dict(info or {})

    @classmethod
    def constant(cls, ne_m3: float = NE_PAPER_M3, ne_scale: float = 1.0) -> "Ionosphere":
        """Uniform n_e = ``ne_m3 × ne_scale`` everywhere (the paper's 5e11 m⁻³ by default)."""
        z = np.zeros(1)
        return cls(MODE_CONSTANT, ne_m3, ne_scale, np.zeros((1, 1, 1, 2)), z, z, z,
                   np.array([0.0, 1.0]), {"model": "constant"})

    @classmethod
    def pyiri(cls, day, f107: float = 150.0, ne_scale: float = 1.0,
              resolution: GridResolution | None = None, cache_dir=None,
              progress: bool = True, log: Callable[[str], None] | None = None) -> "Ionosphere":
        """The PyIRI daily grid for (day, F10.7), loaded from or built into the cache
        (``cache_dir``: a folder, str or path; default :func:`default_cache_dir`)."""
        if not (math.isfinite(ne_scale) and ne_scale >= 0.0):
            raise BenchError(f"ionosphere: ne_scale must be a finite value >= 0 (got {ne_scale!r})")
        d = load_grid(day, f107, cache_dir=cache_dir, resolution=resolution,
                      progress=progress, log=log)
        info = {"model": "pyiri", "date": str(d["date"]), "f107": float(d["f107"]),
                "pyiri_version": str(d["pyiri_version"]), "build_s": float(d["build_s"]),
                "path": d["path"], "from_cache": d["from_cache"]}
        return cls(MODE_GRID, 0.0, ne_scale, d["log_ne"], d["ut_h"], d["lat_deg"],
                   d["lon_deg"], d["alt_km"], info)

    def scaled(self, ne_scale: float) -> "Ionosphere":
        """The same model with another ``ne_scale``."""
        return Ionosphere(self.mode, self.ne_const_m3, ne_scale, self.log_ne, self.ut_h,
                          self.lat_deg, self.lon_deg, self.alt_km, self.info)

    @property
    def params(self) -> tuple:
        """``(mode, ne_const_m3, ne_scale, log_ne, ut0_h, dut_h, lat0_deg, dlat_deg, lon0_deg,
        dlon_deg, alt0_km, dalt_km)`` — the leading arguments of :func:`ne_m3`."""
        def step(a):
            return float(a[1] - a[0]) if a.size > 1 else 1.0
        return (self.mode, self.ne_const_m3, self.ne_scale, self.log_ne,
                float(self.ut_h[0]), step(self.ut_h) if self.mode else 24.0,
                float(self.lat_deg[0]), step(self.lat_deg),
                float(self.lon_deg[0]), step(self.lon_deg) if self.mode else 360.0,
                float(self.alt_km[0]), step(self.alt_km))

    def ne_m3(self, ut_h, lat_deg, lon_deg, alt_km):
        """n_e (m⁻³) at UT (h), geodetic lat/lon (deg), altitude (km); scalars or arrays."""
        b = np.broadcast_arrays(*(np.asarray(x, dtype=float) for x in
                                  (ut_h, lat_deg, lon_deg, alt_km)))
        out = _ne_many(*self.params, *(x.ravel() for x in b))
        return float(out[0]) if b[0].ndim == 0 else out.reshape(b[0].shape)

    def stats_at(self, alt_km: float) -> dict:
        """min / median / max / area-weighted mean of n_e (m⁻³) over the grid's (UT, lat, lon)
        nodes at one altitude (interpolated in altitude), including ``ne_scale``."""
        if self.mode == MODE_CONSTANT:
            v = self.ne_const_m3 * self.ne_scale
            return {"min": v, "median": v, "max": v, "area_mean": v}
        ut, lat, lon = np.meshgrid(self.ut_h, self.lat_deg, self.lon_deg, indexing="ij")
        ne = self.ne_m3(ut, lat, lon, np.full(ut.shape, float(alt_km)))
        w = np.cos(np.radians(lat))
        return {"min": float(ne.min()), "median": float(np.median(ne)), "max": float(ne.max()),
                "area_mean": float((ne * w).sum() / w.sum())}

    def __repr__(self) -> str:
        if self.mode == MODE_CONSTANT:
            return f"Ionosphere.constant({self.ne_const_m3:g} m^-3, ne_scale={self.ne_scale:g})"
        return (f"Ionosphere.pyiri({self.info.get('date')}, F10.7={self.info.get('f107')}, "
                f"shape={self.log_ne.shape}, ne_scale={self.ne_scale:g})")
