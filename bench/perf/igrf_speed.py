"""Time the environment's hot functions; prints µs per call.

Run: ``.venv/bin/python -m bench.perf.igrf_speed``.

- ``igrf.b_eci_nt`` (degree 10 and 13) called from a compiled loop, against one scalar
  ``ppigrf.igrf_gc`` call (which re-reads the coefficient file each time) and a vectorised
  ppigrf call per point.
- ``ionosphere.ne_at_eci_m3`` (ECI → ECEF → geodetic → 4-D interpolation) on a small grid
  built in a temporary cache (the interpolation cost does not depend on the grid size).
- ``orbit.accel_m_s2`` and one ``orbit.rk4_step``.
Positions are random LEO points (150-800 km), so no branch is favoured.
"""
from __future__ import annotations

import math
import tempfile
import time
from datetime import date, datetime

import numba
import numpy as np

from bench.plant import igrf, ionosphere, orbit


@numba.njit(cache=True)
def _field_loop(r, t, gmst0_rad, g, h, nmax):
    acc = 0.0
    for k in range(r.shape[0]):
        acc += igrf.b_eci_nt(r[k], t[k], gmst0_rad, g, h, nmax)[2]
    return acc


@numba.njit(cache=True)
def _ne_loop(params, r, t, gmst0_rad):
    acc = 0.0
    for k in range(r.shape[0]):
        acc += ionosphere.ne_at_eci_m3(*params, r[k], t[k], gmst0_rad, 0.0)
    return acc


@numba.njit(cache=True)
def _accel_loop(r):
    acc = 0.0
    for k in range(r.shape[0]):
        acc += orbit.accel_m_s2(r[k])[0]
    return acc


@numba.njit(cache=True)
def _rk4_loop(r, v):
    acc = 0.0
    for k in range(r.shape[0]):
        acc += orbit.rk4_step(r[k], v[k], 10.0, True)[0][0]
    return acc


def _per_call_us(fn, args, n):
    fn(*[a[:4] if isinstance(a, np.ndarray) and a.ndim and a.shape[0] == n else a
         for a in args])  # compile / load from cache
    best = math.inf
    for _ in range(3):  # best of 3: the machine is shared, the minimum is the code's cost
        t0 = time.perf_counter()
        fn(*args)
        best = min(best, time.perf_counter() - t0)
    return 1e6 * best / n


def main(n: int = 300_000) -> None:
    rng = np.random.default_rng(1)
    u = rng.normal(size=(n, 3))
    r = u / np.linalg.norm(u, axis=1)[:, None] * (6378.137e3 + rng.uniform(150e3, 800e3, n))[:, None]
    v = np.cross(r, rng.normal(size=(n, 3)))
    v *= 7.5e3 / np.linalg.norm(v, axis=1)[:, None]
    t = rng.uniform(0, 1e7, n)
    when = datetime(2027, 3, 21)
    for nmax in (10, 13):
        f = igrf.IGRF(when, nmax)
        us = _per_call_us(_field_loop, (r, t, f.gmst0_rad, f.g, f.h, nmax), n)
        print(f"igrf.b_eci_nt (nmax={nmax}, njit loop): {us:.2f} us/call over {n} calls")

    import ppigrf
    rkm = np.linalg.norm(r[:20], axis=1) / 1e3
    th = np.degrees(np.arccos(r[:20, 2] / (rkm * 1e3)))
    ph = np.degrees(np.arctan2(r[:20, 1], r[:20, 0]))
    calls = []
    for k in range(20):
        t0 = time.perf_counter()
        ppigrf.igrf_gc(rkm[k], th[k], ph[k], when)
        calls.append(time.perf_counter() - t0)
    scalar_ms = 1e3 * float(np.median(calls))
    m = 20_000
    rkm = np.linalg.norm(r[:m], axis=1) / 1e3
    th = np.degrees(np.arccos(r[:m, 2] / (rkm * 1e3)))
    ph = np.degrees(np.arctan2(r[:m, 1], r[:m, 0]))
    t0 = time.perf_counter()
    ppigrf.igrf_gc(rkm, th, ph, when)
    vec_us = 1e6 * (time.perf_counter() - t0) / m
    us10 = _per_call_us(_field_loop, (r, t, igrf.IGRF(when, 10).gmst0_rad,
                                      igrf.IGRF(when, 10).g, igrf.IGRF(when, 10).h, 10), n)
    print(f"ppigrf.igrf_gc scalar call (nmax 13): {scalar_ms:.1f} ms/call (median of 20) "
          f"({1e3 * scalar_ms / us10:.0f}x the njit nmax=10 call)")
    print(f"ppigrf.igrf_gc vectorised, {m} points (nmax 13): {vec_us:.2f} us/point")

    with tempfile.TemporaryDirectory() as d:
        res = ionosphere.GridResolution(ut_h=6.0, lat_deg=30.0, lon_deg=90.0, alt_km=130.0)
        ion = ionosphere.Ionosphere.pyiri(date(2026, 1, 1), 150.0, resolution=res,
                                          cache_dir=d, progress=False)
        us = _per_call_us(_ne_loop, (ion.params, r, t, 1.0), n)
        print(f"ionosphere.ne_at_eci_m3 (grid, njit loop): {us:.2f} us/call over {n} calls")
        us = _per_call_us(_ne_loop, (ionosphere.Ionosphere.constant().params, r, t, 1.0), n)
        print(f"ionosphere.ne_at_eci_m3 (constant): {us:.3f} us/call")
    print(f"orbit.accel_m_s2 (njit loop): {_per_call_us(_accel_loop, (r,), n):.3f} us/call")
    print(f"orbit.rk4_step (two-body+J2, njit loop): {_per_call_us(_rk4_loop, (r, v), n):.3f} "
          "us/call")


if __name__ == "__main__":
    main()
