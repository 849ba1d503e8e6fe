"""Ionosphere: electron density n_e from a cached PyIRI daily grid, or a constant.

The grid is PyIRI's ``main_library.IRI_density_1day`` (IRI climatology: CCIR foF2/M3000, the
monthly means of the two months around the day blended linearly, interpolated in solar
activity to F10.7) evaluated once per (day, F10.7, resolution, PyIRI version) on a regular
grid of (UT, geodetic latitude, longitude, altitude), and cached as ``.npz`` in
``.cache/ionosphere/`` under the project root (``$EDT_CACHE_DIR/ionosphere/`` if set).
This module is the only one of the plant that touches a file, and only when building/loading.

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
import os
import sys
import time
import zipfile
from dataclasses import asdict, dataclass
from datetime import date, datetime
from pathlib import Path
from typing import Callable

import numba
import numpy as np

from bench.errors import BenchError
from bench.plant.frames import ecef_to_geodetic, eci_to_ecef, gmst_rad

NE_PAPER_M3 = 5e11         # the paper's constant-density assumption (Sec. II, Eq. 1)
NE_FLOOR_M3 = 1e6          # PyIRI's own lower limit (main_library.limit_Nm)
F107_RANGE = (50.0, 350.0)
MODE_CONSTANT = 0
MODE_GRID = 1
CACHE_FORMAT = 1           # bump when the .npz layout changes


@dataclass(frozen=True)
class GridResolution:
    """Resolution of the daily grid.

    The default (1 h × 5° × 10° × 10 km, 150–800 km: 24 × 37 × 36 × 66 nodes, 17 MB, ~2–5 s to
    build) resolves what the tether sees: along a 7.5 km/s orbit, 5° of latitude is ~75 s and
    10° of longitude at most ~150 s, both short against the day–night and equatorial-anomaly
    scales (thousands of km) that drive n_e; 10 km in altitude is ≤ 1/5 of the topside scale
    height (50–100 km). The measured interpolation error against PyIRI evaluated directly at
    random points is reported in docs/physics_environment.md.
    """

    ut_h: float = 1.0
    lat_deg: float = 5.0
    lon_deg: float = 10.0
    alt_km: float = 10.0
    alt_min_km: float = 150.0
    alt_max_km: float = 800.0

    def axes(self):
        """(ut_h, lat_deg, lon_deg, alt_km) node arrays; validates the resolution."""
        def n_of(span, step, what):
            if not (math.isfinite(step) and step > 0):
                raise BenchError(f"ionosphere resolution: {what} step must be > 0 (got {step})")
            n = span / step
            if abs(n - round(n)) > 1e-9 or round(n) < 1:
                raise BenchError(f"ionosphere resolution: {what} step {step} must divide {span}")
            return int(round(n))

        n_ut = n_of(24.0, self.ut_h, "UT (h)")
        n_lat = n_of(180.0, self.lat_deg, "latitude (deg)") + 1
        n_lon = n_of(360.0, self.lon_deg, "longitude (deg)")
        if not (0.0 <= self.alt_min_km < self.alt_max_km <= 2000.0):
            raise BenchError("ionosphere resolution: need 0 <= alt_min_km < alt_max_km <= 2000 "
                             f"(got {self.alt_min_km}, {self.alt_max_km})")
        n_alt = n_of(self.alt_max_km - self.alt_min_km, self.alt_km, "altitude (km)") + 1
        return (np.arange(n_ut) * self.ut_h, -90.0 + np.arange(n_lat) * self.lat_deg,
                -180.0 + np.arange(n_lon) * self.lon_deg,
                self.alt_min_km + np.arange(n_alt) * self.alt_km)

    def tag(self) -> str:
        return (f"ut{self.ut_h:g}_lat{self.lat_deg:g}_lon{self.lon_deg:g}"
                f"_alt{self.alt_min_km:g}-{self.alt_max_km:g}-{self.alt_km:g}")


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


# --------------------------------------------------------------------------- building, cache

def default_cache_dir() -> Path:
    """``$EDT_CACHE_DIR/ionosphere`` if set, else ``<project root>/.cache/ionosphere``."""
    root = os.environ.get("EDT_CACHE_DIR")
    if root:
        return Path(root).expanduser() / "ionosphere"
    return Path(__file__).resolve().parents[2] / ".cache" / "ionosphere"


def _pyiri_version() -> str:
    try:
        from importlib.metadata import version
        return version("PyIRI")
    except Exception:  # noqa: BLE001 - metadata missing is not fatal for the key
        return "unknown"


def _check_inputs(day, f107: float) -> date:
    if isinstance(day, datetime):
        day = day.date()
    if not isinstance(day, date):
        raise BenchError(f"ionosphere: the epoch must be a date or datetime, e.g. 2026-01-01 "
                         f"(got {day!r})")
    try:
        f107_ok = math.isfinite(float(f107)) and F107_RANGE[0] <= float(f107) <= F107_RANGE[1]
    except (TypeError, ValueError):
        f107_ok = False
    if not f107_ok:
        raise BenchError(f"ionosphere: F10.7 must be in {F107_RANGE[0]:g}..{F107_RANGE[1]:g} sfu "
                         f"(got {f107!r}); the paper uses 78, 150 and 200")
    return day


def cache_path(day, f107: float, resolution: GridResolution | None = None,
               cache_dir: str | Path | None = None) -> Path:
    """Cache file for (day, F10.7, resolution, PyIRI version)."""
    day = _check_inputs(day, f107)
    res = resolution or GridResolution()
    d = Path(cache_dir) if cache_dir is not None else default_cache_dir()
    return d / f"pyiri_{day.isoformat()}_f107-{float(f107):g}_{res.tag()}_v{_pyiri_version()}.npz"


def _run_pyiri(day: date, f107: float, ut_h, lat_deg, lon_deg, alt_km,
               progress: bool) -> np.ndarray:
    """n_e (m⁻³) from PyIRI on the grid, shape (n_ut, n_lat, n_lon, n_alt).

    PyIRI is called once per chunk of UT slices so progress can be shown; its result per UT
    does not depend on the other UTs it is given.
    """
    try:
        import PyIRI
        import PyIRI.main_library as ml
    except ImportError as exc:
        raise BenchError("PyIRI is not installed (pip install PyIRI==0.1.7), or use the "
                         "constant ionosphere (--ionosphere constant)") from exc
    lon2, lat2 = np.meshgrid(lon_deg, lat_deg, indexing="xy")  # (n_lat, n_lon)
    alon = lon2.ravel()
    alat = lat2.ravel()
    out = np.empty((ut_h.size, lat_deg.size, lon_deg.size, alt_km.size))
    chunks = np.array_split(np.arange(ut_h.size), min(ut_h.size, 8))
    bar = None
    if progress:
        from tqdm import tqdm
        bar = tqdm(total=ut_h.size, desc=f"PyIRI n_e grid {day} F10.7={f107:g}", unit="UT h",
                   file=sys.stderr, leave=True)
    try:
        for idx in chunks:
            res = ml.IRI_density_1day(day.year, day.month, day.day, ut_h[idx], alon, alat,
                                      alt_km, float(f107), PyIRI.coeff_dir)
            edp = np.asarray(res[-1])  # [N_T, N_V, N_G]
            edp = edp.reshape(idx.size, alt_km.size, lat_deg.size, lon_deg.size)
            out[idx] = np.transpose(edp, (0, 2, 3, 1))
            if bar is not None:
                bar.update(idx.size)
    finally:
        if bar is not None:
            bar.close()
    return out


def _save(path: Path, arrays: dict) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + f".tmp{os.getpid()}")
    with open(tmp, "wb") as fh:
        np.savez_compressed(fh, **arrays)
    os.replace(tmp, path)


def _load(path: Path, day: date, f107: float, res: GridResolution) -> dict:
    with np.load(path, allow_pickle=False) as z:
        data = {k: z[k] for k in z.files}
    expect = {"format": CACHE_FORMAT, "date": day.isoformat(), "f107": float(f107),
              "pyiri_version": _pyiri_version()}
    for k, v in expect.items():
        if k not in data or data[k].item() != v:
            raise ValueError(f"cache field {k!r} is {data.get(k)!r}, expected {v!r}")
    ut, lat, lon, alt = res.axes()
    shape = (ut.size, lat.size, lon.size, alt.size)
    if data["log_ne"].shape != shape or not np.all(np.isfinite(data["log_ne"])):
        raise ValueError(f"log_ne has shape {data['log_ne'].shape} (expected {shape}) or NaN")
    return data


def load_grid(day, f107: float = 150.0, cache_dir: str | Path | None = None,
              resolution: GridResolution | None = None, progress: bool = True,
              rebuild: bool = False, log: Callable[[str], None] | None = None) -> dict:
    """Load the PyIRI grid for (day, F10.7) from the cache, building it first if needed.

    Returns a dict with ``log_ne`` (n_ut, n_lat, n_lon, n_alt), the node axes ``ut_h``,
    ``lat_deg``, ``lon_deg``, ``alt_km``, and ``date``, ``f107``, ``pyiri_version``,
    ``build_s`` (the build time), ``path``, ``from_cache`` (bool). A corrupt or mismatching
    cache file is rebuilt, with a message through ``log`` (default: stderr).
    """
    day = _check_inputs(day, f107)
    res = resolution or GridResolution()
    ut, lat, lon, alt = res.axes()
    path = cache_path(day, f107, res, cache_dir)
    say = log or (lambda msg: print(msg, file=sys.stderr))
    if path.exists() and not rebuild:
        try:
            data = _load(path, day, f107, res)
            data.update(path=str(path), from_cache=True)
            return data
        except (OSError, ValueError, KeyError, zipfile.BadZipFile, EOFError) as exc:
            say(f"ionosphere: cache file {path} is unreadable or stale ({exc}); rebuilding it")
    t0 = time.perf_counter()
    ne = _run_pyiri(day, float(f107), ut, lat, lon, alt, progress)
    build_s = time.perf_counter() - t0
    if not np.all(np.isfinite(ne)):
        raise BenchError(f"PyIRI returned non-finite n_e for {day} F10.7={f107}; "
                         "try another date or the constant ionosphere")
    log_ne = np.log(np.maximum(ne, NE_FLOOR_M3))
    data = {"format": np.array(CACHE_FORMAT), "date": np.array(day.isoformat()),
            "f107": np.array(float(f107)), "pyiri_version": np.array(_pyiri_version()),
            "build_s": np.array(build_s), "log_ne": log_ne, "ut_h": ut, "lat_deg": lat,
            "lon_deg": lon, "alt_km": alt,
            "resolution": np.array(str(asdict(res)))}
    try:
        _save(path, data)
    except OSError as exc:
        say(f"ionosphere: could not write the cache {path} ({exc}); continuing without it "
            "(set EDT_CACHE_DIR to a writable folder)")
    data.update(path=str(path), from_cache=False)
    return data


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
              resolution: GridResolution | None = None, cache_dir: str | Path | None = None,
              progress: bool = True, log: Callable[[str], None] | None = None) -> "Ionosphere":
        """The PyIRI daily grid for (day, F10.7), loaded from or built into the cache."""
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
