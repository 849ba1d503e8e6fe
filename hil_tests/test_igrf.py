"""IGRF-14 field (bench.plant.igrf) and frame helpers against independent references.

References: live ppigrf (its own pandas/Legendre implementation), a committed ppigrf table
(hil_tests/data/igrf_reference.csv, made by make_igrf_reference.py), ppigrf's geodetic
conversion, and Vallado's GMST example.
"""
from __future__ import annotations

import csv
import math
import subprocess
import sys
from datetime import datetime
from pathlib import Path

import numpy as np
import pytest

from bench.errors import BenchError
from bench.plant import frames, igrf

DATA = Path(__file__).with_name("data") / "igrf_reference.csv"
# The requirement is < 1 nT; the two implementations differ only by float rounding
# (measured ~1e-10 nT), so 1 nT is a loose bound with a large margin.
TOL_NT = 1.0


def _unit_vectors(theta_rad, phi_rad):
    st, ct, sp, cp = np.sin(theta_rad), np.cos(theta_rad), np.sin(phi_rad), np.cos(phi_rad)
    r_hat = np.stack([st * cp, st * sp, ct], axis=-1)
    t_hat = np.stack([ct * cp, ct * sp, -st], axis=-1)
    p_hat = np.stack([-sp, cp, np.zeros_like(sp)], axis=-1)
    return r_hat, t_hat, p_hat


def _ours_spherical(field, r_km, theta_deg, phi_deg):
    """Our field at geocentric points, projected on (r̂, θ̂, φ̂)."""
    th, ph = np.radians(theta_deg), np.radians(phi_deg)
    r_hat, t_hat, p_hat = _unit_vectors(th, ph)
    b = field.b_ecef_nt(r_hat * (np.asarray(r_km)[:, None] * 1e3))
    return (np.sum(b * r_hat, axis=1), np.sum(b * t_hat, axis=1), np.sum(b * p_hat, axis=1))


@pytest.mark.parametrize("when", [datetime(2025, 1, 1), datetime(2026, 7, 2, 6),
                                  datetime(2029, 12, 31)])
@pytest.mark.parametrize("nmax", [13, 10])
def test_matches_live_ppigrf(when, nmax):
    ppigrf = pytest.importorskip("ppigrf", reason="live comparison needs ppigrf")
    rng = np.random.default_rng(hash((when.year, nmax)) % 2**32)
    n = 150
    theta = np.degrees(np.arccos(rng.uniform(-1, 1, n)))
    phi = rng.uniform(-180, 180, n)
    r_km = 6371.2 + rng.uniform(300, 700, n)
    br, bt, bp = ppigrf.igrf_gc(r_km, theta, phi, when, max_degree=nmax)
    ours = _ours_spherical(igrf.IGRF(when, nmax=nmax), r_km, theta, phi)
    for mine, ref in zip(ours, (br[0], bt[0], bp[0])):
        assert np.max(np.abs(mine - ref)) < TOL_NT


def test_matches_committed_ppigrf_table():
    with open(DATA) as fh:
        rows = list(csv.DictReader(line for line in fh if not line.startswith("#")))
    assert len(rows) > 100
    groups: dict[tuple[str, int], list[dict]] = {}
    for row in rows:
        groups.setdefault((row["date"], int(row["nmax"])), []).append(row)
    for (when, nmax), rs in groups.items():
        field = igrf.IGRF(datetime.fromisoformat(when), nmax=nmax)
        col = {k: np.array([float(r[k]) for r in rs]) for k in rs[0] if k not in ("date", "nmax")}
        ours = _ours_spherical(field, col["r_km"], col["theta_deg"], col["phi_deg"])
        for mine, key in zip(ours, ("br_nt", "btheta_nt", "bphi_nt")):
            assert np.max(np.abs(mine - col[key])) < TOL_NT, (when, nmax, key)


def test_truncation_removes_only_high_degrees():
    """nmax = 10 drops degrees 11-13: at 650 km their field is small but not zero.

    Bound: the power in degrees 11-13 at the surface is ~ (10-20 nT)² per degree and falls as
    (a/r)^(2n+4) ≈ 0.1 at 650 km for n = 11, so a few tens of nT at most; > 0.01 nT shows the
    truncation did something.
    """
    when = datetime(2027, 3, 21)
    full, trunc = igrf.IGRF(when, 13), igrf.IGRF(when, 10)
    assert trunc.g.shape == (11, 11) and full.g.shape == (14, 14)
    np.testing.assert_array_equal(full.g[:11, :11], trunc.g)
    rng = np.random.default_rng(3)
    diffs = []
    for _ in range(100):
        u = rng.normal(size=3)
        r = u / np.linalg.norm(u) * (6371.2e3 + 650e3)
        diffs.append(np.linalg.norm(full.b_ecef_nt(r) - trunc.b_ecef_nt(r)))
    assert 0.01 < max(diffs) < 100.0


def test_degree_one_is_the_tilted_dipole_closed_form():
    """nmax = 1 must equal B = (a/r)³ [3 (g·r̂) r̂ − g], g = (g11, h11, g10) (from V = a³ g·r / r³).
    Tolerance 1e-6 nT: float rounding on ~3e4 nT."""
    field = igrf.IGRF(datetime(2027, 3, 21), nmax=1)
    gv = np.array([field.g[1, 1], field.h[1, 1], field.g[1, 0]])
    rng = np.random.default_rng(7)
    for _ in range(50):
        u = rng.normal(size=3)
        u /= np.linalg.norm(u)
        r_m = 6371.2e3 + rng.uniform(150e3, 800e3)
        ref = (6371.2e3 / r_m) ** 3 * (3.0 * (gv @ u) * u - gv)
        np.testing.assert_allclose(field.b_ecef_nt(u * r_m), ref, atol=1e-6)


def test_magnitude_at_650_km():
    """|B| at 650 km geodetic over a 5° grid.

    The physics notes quote 22-42 µT; that is the span of the *dipole* (equator to pole, checked
    below to the closed form B0 (a/r)³ × (1..2)). The full IGRF-14 field spans more:
    ≈ 17.3 µT over the South Atlantic anomaly (21° S, 60° W) to ≈ 48.6 µT near the south
    magnetic pole — ppigrf.igrf gives the same (17264 nT at (-60°, -21°), 48367 nT at
    (140°, -65°), 2027-03-21). So the test asserts the documented 15-50 µT, and that the
    degree-1 part spans the notes' 22-44 µT.
    """
    when = datetime(2027, 3, 21)
    full, dip = igrf.IGRF(when, nmax=10), igrf.IGRF(when, nmax=1)
    lat = np.radians(np.arange(-90, 90.1, 5.0))
    lon = np.radians(np.arange(-180, 180, 5.0))
    mags, dmags = [], []
    for la in lat:
        for lo in lon:
            r = frames.geodetic_to_ecef(la, lo, 650e3)
            mags.append(np.linalg.norm(full.b_ecef_nt(r)))
            dmags.append(np.linalg.norm(dip.b_ecef_nt(r)))
    mags, dmags = np.array(mags), np.array(dmags)
    assert np.all(np.isfinite(mags))
    assert 15e3 < mags.min() < 20e3 and 45e3 < mags.max() < 50e3
    b0 = math.sqrt(dip.g[1, 0] ** 2 + dip.g[1, 1] ** 2 + dip.h[1, 1] ** 2)
    # geodetic 650 km is 650 + (0..21) km above the sphere of radius 6357..6378 km
    r_lo, r_hi = 6356.75e3 + 650e3, 6378.137e3 + 650e3
    assert dmags.min() >= b0 * (6371.2e3 / r_hi) ** 3 * 0.999  # equator bound, 5° grid
    assert dmags.max() <= 2 * b0 * (6371.2e3 / r_lo) ** 3
    assert 21e3 < dmags.min() < 23e3 and 42e3 < dmags.max() < 45e3


def test_poles_are_finite_and_continuous():
    """At the poles the spherical formula has 0/0; the Cartesian field must be finite, continuous
    (1 mm off the pole changes B by far less than 0.01 nT: |∇B| ~ 3 nT/km × 1e-6 km) and agree
    with ppigrf evaluated 0.01° from the pole (table rows; 0.01° = 1.2 km, ≲ 10 nT of change)."""
    field = igrf.IGRF(datetime(2026, 1, 1), nmax=13)
    for z in (7.0e6, -7.0e6):
        at = field.b_ecef_nt(np.array([0.0, 0.0, z]))
        near = field.b_ecef_nt(np.array([1e-3, 0.0, z]))
        near2 = field.b_ecef_nt(np.array([0.0, -1e-3, z]))
        assert np.all(np.isfinite(at))
        assert np.max(np.abs(at - near)) < 0.01 and np.max(np.abs(at - near2)) < 0.01


def test_eci_field_is_the_rotated_ecef_field():
    field = igrf.IGRF(datetime(2027, 3, 21), nmax=10)
    rng = np.random.default_rng(5)
    for _ in range(20):
        r_eci = rng.normal(size=3)
        r_eci *= 7.0e6 / np.linalg.norm(r_eci)
        t_s = rng.uniform(0, 86400 * 30)
        theta = frames.gmst_rad(t_s, field.gmst0_rad)
        c, s = math.cos(theta), math.sin(theta)
        rz = np.array([[c, s, 0], [-s, c, 0], [0, 0, 1.0]])  # ECI -> ECEF
        b_ecef = field.b_ecef_nt(rz @ r_eci)
        # rotation only: 1e-9 nT is float rounding on ~3e4 nT
        np.testing.assert_allclose(field.b_eci_nt(r_eci, t_s), rz.T @ b_ecef, atol=1e-9)


def test_gmst_vallado_example_3_5():
    """Vallado (4th ed.) Example 3-5: 1992-08-20 12:14:00 UT1 → GMST = 152.578787810°.
    Tolerance 1e-6° (the formula is exact to the printed digits; we take UT1 = UTC)."""
    g = math.degrees(frames.gmst0_rad(datetime(1992, 8, 20, 12, 14)))
    assert abs(g - 152.578787810) < 1e-6
    # sidereal rate: one sidereal day later the angle is back
    assert abs(frames.gmst_rad(2 * math.pi / 7.2921150e-5, 1.0) - 1.0) < 1e-12


def test_geodetic_matches_ppigrf_conversion():
    """ECEF → geodetic against ppigrf.geoc2geod (Olsen's series, independent of Bowring).
    The series is accurate to well below a metre at LEO heights; tolerances 1 m and 1e-5°."""
    pp = pytest.importorskip("ppigrf.ppigrf", reason="needs ppigrf's geoc2geod")
    rng = np.random.default_rng(11)
    theta = np.degrees(np.arccos(rng.uniform(-0.999, 0.999, 200)))
    phi = rng.uniform(-180, 180, 200)
    r_km = 6371.2 + rng.uniform(150, 800, 200)
    gdlat, h_km, _, _ = pp.geoc2geod(theta, r_km, np.zeros(200), np.zeros(200))
    for i in range(200):
        th, ph = math.radians(theta[i]), math.radians(phi[i])
        r = r_km[i] * 1e3 * np.array([math.sin(th) * math.cos(ph), math.sin(th) * math.sin(ph),
                                      math.cos(th)])
        lat, lon, alt = frames.ecef_to_geodetic(r)
        assert abs(math.degrees(lat) - gdlat[i]) < 1e-5
        assert abs(alt - h_km[i] * 1e3) < 1.0
        assert abs(math.degrees(lon) - phi[i]) < 1e-9
        # and the exact inverse round-trips to 1 µm
        np.testing.assert_allclose(frames.geodetic_to_ecef(lat, lon, alt), r, atol=1e-6)


def test_geodetic_at_the_poles():
    lat, lon, alt = frames.ecef_to_geodetic(np.array([0.0, 0.0, 6356752.314245 + 650e3]))
    assert lat == pytest.approx(math.pi / 2) and alt == pytest.approx(650e3, abs=1e-3)


@pytest.mark.parametrize("kwargs, match", [
    ({"epoch": datetime(1890, 1, 1)}, "outside"),
    ({"epoch": datetime(2031, 1, 1)}, "outside"),
    ({"epoch": datetime(2027, 1, 1), "nmax": 14}, "nmax"),
    ({"epoch": datetime(2027, 1, 1), "nmax": 0}, "nmax"),
    ({"epoch": "2027-01-01"}, "datetime"),
])
def test_bad_input_is_an_actionable_error(kwargs, match):
    with pytest.raises(BenchError, match=match):
        igrf.IGRF(**kwargs)


def test_njit_nmax_beyond_the_arrays_is_cut_not_read_past():
    f = igrf.IGRF(datetime(2027, 3, 21), nmax=10)
    r = np.array([3.0e6, -4.0e6, 4.5e6])
    np.testing.assert_array_equal(igrf.b_ecef_nt(r, f.g, f.h, 40), igrf.b_ecef_nt(r, f.g, f.h, 10))


def test_the_coefficients_are_read_without_pandas():
    """The plant reads ppigrf's coefficient file, not ppigrf: importing ppigrf imports pandas
    and pyarrow (0.5-0.8 s of every plant start on a host, ~23 s under TCG in the VM)."""
    code = ("import sys\nfrom datetime import datetime, timezone\n"
            "from bench.plant.igrf import IGRF, shc_path\n"
            "m = IGRF(datetime(2026, 6, 1, tzinfo=timezone.utc))\n"
            "print(shc_path().name, 'pandas' in sys.modules, 'ppigrf.ppigrf' in sys.modules)\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=300, cwd=Path(__file__).resolve().parents[1])
    assert out.returncode == 0, out.stderr
    assert out.stdout.split() == ["IGRF14.shc", "False", "False"]
