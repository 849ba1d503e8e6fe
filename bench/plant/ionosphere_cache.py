"""The ionosphere's daily PyIRI grid: built once per (day, F10.7, resolution, PyIRI version),
saved as ``.npz`` in the cache (``.cache/ionosphere/`` under the project root, or
``$EDT_CACHE_DIR/ionosphere/``) and loaded from it; a progress bar on stderr while building.

With ``bench/plant/igrf.py``'s coefficient read, the only place of the plant that touches a
file (hil_tests/test_import_rules.py names both). The model itself, its interpolation and the
compiled lookups are :mod:`bench.plant.ionosphere`'s.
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

import numpy as np

from bench.errors import BenchError
NE_FLOOR_M3 = 1e6          # PyIRI's own lower limit (main_library.limit_Nm)
F107_RANGE = (50.0, 350.0)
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


