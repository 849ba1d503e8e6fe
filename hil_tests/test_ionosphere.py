"""Ionosphere (bench.plant.ionosphere): PyIRI grid, cache, interpolation, constant model.

The full default grid (24 × 37 × 36 × 66 nodes) builds in ~3-5 s here, so it is built once per
test session in a temporary cache (never in the project's .cache); the cache/seam/edge tests
use a tiny grid.
"""
from __future__ import annotations

import math
from datetime import date

import numba
import numpy as np
import pytest

from bench.errors import BenchError
from bench.plant import frames
from bench.plant import ionosphere as ion_mod
from bench.plant import ionosphere_cache as ion_cache
from bench.plant.ionosphere import GridResolution, Ionosphere, ne_at_eci_m3, ne_m3

PyIRI = pytest.importorskip("PyIRI", reason="the PyIRI grid tests need PyIRI")
import PyIRI.main_library as ml  # noqa: E402

DAY = date(2026, 1, 1)
TINY = GridResolution(ut_h=6.0, lat_deg=30.0, lon_deg=90.0, alt_km=130.0,
                      alt_min_km=150.0, alt_max_km=800.0)


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    d = tmp_path_factory.mktemp("iono_tiny")
    return Ionosphere.pyiri(DAY, 150.0, resolution=TINY, cache_dir=d, progress=False), d


@pytest.fixture(scope="module")
def full(tmp_path_factory):
    return Ionosphere.pyiri(DAY, 150.0, cache_dir=tmp_path_factory.mktemp("iono_full"),
                            progress=False)


def _pyiri_direct(ut_h, lat, lon, alt_km, f107=150.0):
    """PyIRI called directly (not through the bench): n_e [N_T, N_V, N_G]."""
    return np.asarray(ml.IRI_density_1day(DAY.year, DAY.month, DAY.day, np.atleast_1d(ut_h),
                                          np.atleast_1d(lon), np.atleast_1d(lat),
                                          np.atleast_1d(alt_km), f107, PyIRI.coeff_dir)[-1])


def test_verified_values_of_the_physics_notes(full):
    """Notes §4 (PyIRI, F10.7 = 150): at 650 km median ≈ 4e10 m⁻³, max ≈ 1.5e11; at 350 km
    6.5-8.3e11. Date 2026-01-01 (the command's example) reproduces them: 650 km median 4.0e10,
    max 1.6e11; at 350 km the quoted range matches the cos(lat)-weighted global mean (7.4e11),
    not the node median (4.3e11). Tolerance: a factor 1.5 on the single values (they are quoted
    to one digit and move ±20 % with the season) and the quoted range widened by 1.25."""
    s650, s350 = full.stats_at(650.0), full.stats_at(350.0)
    assert 4e10 / 1.5 < s650["median"] < 4e10 * 1.5
    assert 1.5e11 / 1.5 < s650["max"] < 1.5e11 * 1.5
    assert 6.5e11 / 1.25 < s350["area_mean"] < 8.3e11 * 1.25
    # ordering sanity: F-region topside density falls with altitude
    assert s350["median"] > 5 * s650["median"]


def test_interpolation_against_pyiri_off_the_nodes(full):
    """Default grid vs PyIRI at 300 random off-node points × 4 UTs × 4 altitudes.
    Measured: median |error| 1.2 %, 95th percentile 7 %, max 32 % (at the dusk terminator, where
    n_e changes by ×2 within the 1 h UT step). Bounds median < 5 %, p95 < 25 %: well inside the
    spread of IRI itself against measurements (tens of %), which is what the resolution must
    not exceed."""
    rng = np.random.default_rng(0)
    n = 300
    lat, lon = rng.uniform(-65, 65, n), rng.uniform(-180, 180, n)
    ut, alt = rng.uniform(0, 24, 4), np.array([213.0, 347.0, 512.0, 648.0])
    ref = _pyiri_direct(ut, lat, lon, alt)
    errs = []
    for i in range(ut.size):
        for k in range(alt.size):
            ours = full.ne_m3(np.full(n, ut[i]), lat, lon, np.full(n, alt[k]))
            errs.append(np.abs(ours / ref[i, k] - 1))
    errs = np.concatenate(errs)
    assert np.median(errs) < 0.05 and np.percentile(errs, 95) < 0.25


def test_nodes_are_reproduced_exactly(tiny):
    """At a node the interpolant returns PyIRI's value (independent direct call), to float
    rounding of exp(log n) (1e-12 relative)."""
    ion, _ = tiny
    for ut, lat, lon, alt in [(0.0, 0.0, 0.0, 280.0), (6.0, -30.0, 90.0, 670.0),
                              (18.0, 60.0, -180.0, 150.0), (12.0, 90.0, 0.0, 800.0)]:
        ref = _pyiri_direct(ut, lat, lon, alt)[0, 0, 0]
        assert ion.ne_m3(ut, lat, lon, alt) == pytest.approx(ref, rel=1e-12)


def test_seams_are_continuous(tiny):
    """Periodic in longitude (±180°) and UT (24 h): values just either side of a seam agree to
    1e-6 relative (the slope is < 1 per grid step, the offset 1e-9 step)."""
    ion, _ = tiny
    eps = 1e-7
    for lat, alt in [(10.0, 300.0), (-47.0, 650.0)]:
        a = ion.ne_m3(5.0, lat, 180.0 - eps, alt)
        b = ion.ne_m3(5.0, lat, -180.0 + eps, alt)
        assert a == pytest.approx(b, rel=1e-6)
        assert ion.ne_m3(5.0, lat, 190.0, alt) == pytest.approx(ion.ne_m3(5.0, lat, -170.0, alt),
                                                                rel=1e-12)
        c = ion.ne_m3(24.0 - eps, lat, 33.0, alt)
        d = ion.ne_m3(0.0 + eps, lat, 33.0, alt)
        assert c == pytest.approx(d, rel=1e-6)
        assert ion.ne_m3(30.0, lat, 33.0, alt) == pytest.approx(ion.ne_m3(6.0, lat, 33.0, alt),
                                                                rel=1e-12)


def test_altitude_is_log_linear_and_clamped(tiny):
    """Between altitude nodes n_e is exponential (midpoint = geometric mean of the nodes);
    outside the grid it is clamped to the end values."""
    ion, _ = tiny
    lo, hi = ion.ne_m3(6.0, 30.0, 90.0, 280.0), ion.ne_m3(6.0, 30.0, 90.0, 410.0)
    assert ion.ne_m3(6.0, 30.0, 90.0, 345.0) == pytest.approx(math.sqrt(lo * hi), rel=1e-12)
    assert ion.ne_m3(6.0, 30.0, 90.0, 100.0) == pytest.approx(ion.ne_m3(6.0, 30.0, 90.0, 150.0),
                                                              rel=1e-12)
    assert ion.ne_m3(6.0, 30.0, 90.0, 2000.0) == pytest.approx(ion.ne_m3(6.0, 30.0, 90.0, 800.0),
                                                               rel=1e-12)
    assert math.isnan(ion.ne_m3(float("nan"), 0.0, 0.0, 300.0))


def test_second_load_uses_the_cache(tiny, monkeypatch):
    ion, d = tiny

    def no_pyiri(*a, **k):
        raise AssertionError("PyIRI was called although the grid is cached")

    monkeypatch.setattr(ion_cache, "_run_pyiri", no_pyiri)
    again = Ionosphere.pyiri(DAY, 150.0, resolution=TINY, cache_dir=d, progress=False)
    assert again.info["from_cache"] and again.info["path"] == ion.info["path"]
    np.testing.assert_array_equal(again.log_ne, ion.log_ne)
    # another F10.7 is another key: it must build
    with pytest.raises(AssertionError, match="PyIRI was called"):
        Ionosphere.pyiri(DAY, 78.0, resolution=TINY, cache_dir=d, progress=False)


def test_corrupt_cache_is_rebuilt_with_a_message(tmp_path):
    path = ion_mod.cache_path(DAY, 150.0, TINY, tmp_path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(b"not a zip file")
    msgs = []
    ion = Ionosphere.pyiri(DAY, 150.0, resolution=TINY, cache_dir=tmp_path, progress=False,
                           log=msgs.append)
    assert not ion.info["from_cache"] and any("rebuilding" in m for m in msgs)
    again = Ionosphere.pyiri(DAY, 150.0, resolution=TINY, cache_dir=tmp_path, progress=False)
    assert again.info["from_cache"]


def test_env_var_moves_the_cache(monkeypatch, tmp_path):
    monkeypatch.setenv("EDT_CACHE_DIR", str(tmp_path))
    assert ion_mod.cache_path(DAY, 150.0, TINY).parent == tmp_path / "ionosphere"


def test_constant_model_and_scale():
    c = Ionosphere.constant()
    assert c.ne_m3(3.0, 10.0, 20.0, 400.0) == 5e11
    assert c.scaled(0.5).ne_m3(3.0, 10.0, 20.0, 400.0) == 2.5e11
    assert Ionosphere.constant(1e11, ne_scale=2.0).stats_at(650.0)["median"] == 2e11


def test_scale_multiplies_the_grid(tiny):
    ion, _ = tiny
    assert ion.scaled(1.7).ne_m3(7.0, 12.0, 34.0, 456.0) == pytest.approx(
        1.7 * ion.ne_m3(7.0, 12.0, 34.0, 456.0), rel=1e-14)


@numba.njit(cache=False)
def _from_njit(params, ut, lat, lon, alt):
    return ne_m3(*params, ut, lat, lon, alt)


def test_params_work_from_njit_code_for_both_modes(tiny):
    ion, _ = tiny
    assert _from_njit(ion.params, 7.0, 12.0, 34.0, 456.0) == pytest.approx(
        ion.ne_m3(7.0, 12.0, 34.0, 456.0), rel=1e-14)
    assert _from_njit(Ionosphere.constant().params, 7.0, 12.0, 34.0, 456.0) == 5e11


def test_eci_lookup_goes_through_gmst_and_geodetic(tiny):
    """ne_at_eci_m3 at an ECI point built from known geodetic coordinates and GMST."""
    ion, _ = tiny
    gmst0_rad, ut0_h, t_s = 1.234, 5.5, 4000.0
    lat, lon, alt = math.radians(40.0), math.radians(-100.0), 520e3
    r_ecef = frames.geodetic_to_ecef(lat, lon, alt)
    r_eci = frames.ecef_to_eci(r_ecef, frames.gmst_rad(t_s, gmst0_rad))
    got = ne_at_eci_m3(*ion.params, r_eci, t_s, gmst0_rad, ut0_h)
    assert got == pytest.approx(ion.ne_m3(ut0_h + t_s / 3600.0, 40.0, -100.0, 520.0), rel=1e-9)


@pytest.mark.parametrize("kwargs, match", [
    ({"day": DAY, "f107": -5.0}, "F10.7"),
    ({"day": DAY, "f107": float("nan")}, "F10.7"),
    ({"day": "2026-01-01", "f107": 150.0}, "date"),
    ({"day": DAY, "f107": 150.0, "resolution": GridResolution(lat_deg=7.0)}, "divide"),
    ({"day": DAY, "f107": 150.0, "resolution": GridResolution(ut_h=0.0)}, "> 0"),
    ({"day": DAY, "f107": 150.0, "ne_scale": -1.0}, "ne_scale"),
])
def test_bad_input_is_an_actionable_error(kwargs, match, tmp_path):
    with pytest.raises(BenchError, match=match):
        Ionosphere.pyiri(cache_dir=tmp_path, progress=False, **kwargs)


def test_cli_builds_then_shows_one_json_object(tmp_path, capsys):
    from bench.cli import main

    tiny = ["--ut-step-h", "6", "--lat-step-deg", "30", "--lon-step-deg", "90",
            "--alt-step-km", "130", "--cache-dir", str(tmp_path)]
    assert main(["ionosphere", "--date", "2026-01-01", "--info", "--json", *tiny]) == 1
    capsys.readouterr()
    assert main(["ionosphere", "--date", "2026-01-01", "--f107", "150", "--json", *tiny]) == 0
    import json
    first = json.loads(capsys.readouterr().out)
    assert first["built_now"] and first["shape_ut_lat_lon_alt"] == [4, 7, 4, 6]
    assert main(["ionosphere", "--date", "2026-01-01", "--info", "--json", *tiny]) == 0
    second = json.loads(capsys.readouterr().out)
    assert not second["built_now"] and second["ne_m3"] == first["ne_m3"]
    assert set(second["ne_m3"]) == {"350km", "650km"}
    assert main(["ionosphere", "--date", "2026-02-30", "--json", *tiny]) == 2
    assert "error: --date" in capsys.readouterr().err


def test_grid_matches_the_committed_pyiri_table(tiny, tmp_path):
    """Nodes of the tiny grid against PyIRI values committed in hil_tests/data/pyiri_reference.csv
    (make_pyiri_reference.py). 1e-9 relative: the file keeps 11 significant digits. A failure
    after a PyIRI upgrade means the model changed: check the notes' figures, then regenerate."""
    import csv
    from pathlib import Path

    path = Path(__file__).with_name("data") / "pyiri_reference.csv"
    with open(path) as fh:
        header = fh.readline()
        rows = list(csv.DictReader(fh))
    assert len(rows) > 100
    grids = {150.0: tiny[0],
             78.0: Ionosphere.pyiri(DAY, 78.0, resolution=TINY, cache_dir=tmp_path,
                                    progress=False)}
    for row in rows:
        ion = grids[float(row["f107"])]
        got = ion.ne_m3(float(row["ut_h"]), float(row["lat_deg"]), float(row["lon_deg"]),
                        float(row["alt_km"]))
        assert got == pytest.approx(float(row["ne_m3"]), rel=1e-9), (header.strip(), row)
