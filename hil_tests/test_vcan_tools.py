"""The vcan stage's helpers on the host: the shards of the User-Mode Linux guests
(tools/vcan_vm/shards.py), the calibration's ratios (calibrate.py) and the tests' wall-clock
budgets from them (hil_tests/wallclock.py)."""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

import wallclock

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tools" / "vcan_vm"))
import calibrate  # noqa: E402
import shards  # noqa: E402


def test_bus_modules_are_the_modules_with_bus_tests_but_the_browser_one():
    mods = shards.bus_modules()
    assert "hil_tests/test_hil_loop.py" in mods and "hil_tests/test_vcan_smoke.py" in mods
    assert "hil_tests/test_browser_view.py" not in mods       # stage 2b
    assert "hil_tests/test_angles.py" not in mods             # no bus test
    for m in mods:
        assert shards._BUS.search((ROOT / m).read_text())


def test_plan_hands_out_whole_modules_longest_first_onto_the_least_loaded_shard():
    durations = {"a": 100.0, "b": 60.0, "c": 50.0, "d": 40.0, "e": 10.0}
    got = shards.plan(2, list(durations), durations)
    # LPT by hand: a -> 0; b -> 1; c -> 1 (60 < 100); d -> 0 (100 < 110); e -> 1 (140 > 110)
    assert got == [["a", "d"], ["b", "c", "e"]]
    assert sorted(m for s in got for m in s) == sorted(durations)   # each module once
    # unknown modules weigh DEFAULT_S; more shards than modules: the empty ones are dropped
    assert shards.plan(5, ["x", "y"], {}) == [["x"], ["y"]]
    assert shards.plan(1, ["y", "x"], {}) == [["x", "y"]]


def test_record_sums_each_modules_windows(tmp_path):
    windows = [{"nodeid": "hil_tests/test_a.py::t1", "start_s": 10.0, "end_s": 12.5},
               {"nodeid": "hil_tests/test_a.py::t2[x]", "start_s": 13.0, "end_s": 14.0},
               {"nodeid": "hil_tests/test_b.py::t", "start_s": 0.0, "end_s": 7.0}]
    assert shards.module_seconds(windows) == {"hil_tests/test_a.py": 3.5,
                                              "hil_tests/test_b.py": 7.0}
    wfile, dfile = tmp_path / "windows.json", tmp_path / "d" / "durations.json"
    wfile.write_text(json.dumps(windows))
    dfile.parent.mkdir()
    dfile.write_text(json.dumps({"hil_tests/test_b.py": 99.0, "hil_tests/test_c.py": 5.0}))
    script = ROOT / "tools" / "vcan_vm" / "shards.py"
    res = subprocess.run([sys.executable, str(script), "record", str(dfile), str(wfile)],
                         capture_output=True, text=True)
    assert res.returncode == 0, res.stderr
    # the run's figures replace the old ones; modules it did not run keep theirs
    assert json.loads(dfile.read_text()) == {"hil_tests/test_a.py": 3.5,
                                             "hil_tests/test_b.py": 7.0,
                                             "hil_tests/test_c.py": 5.0}
    bad = subprocess.run([sys.executable, str(script), "plan", "0"], capture_output=True,
                         text=True)
    assert bad.returncode == 2 and bad.stderr.startswith("error:")


def test_ratio_is_guest_over_host_and_never_below_1():
    host = {"compute_s": 0.02, "startup_s": 0.5, "roundtrip_s": 1e-4}
    guest = {"compute_s": 0.01, "startup_s": 3.0, "roundtrip_s": 1.3e-3}
    r = calibrate.ratio(host, guest)
    assert r["host"] == host and r["guest"] == guest
    assert r["scale"] == pytest.approx({"compute": 1.0, "startup": 6.0, "roundtrip": 13.0})


def test_budgets_scale_with_the_calibration_file(tmp_path, monkeypatch):
    monkeypatch.delenv("EDT_WALL_CALIBRATION", raising=False)
    wallclock._scales.cache_clear()
    try:
        assert not wallclock.calibrated()
        assert wallclock.budget_s(90.0) == 90.0 and wallclock.scale("roundtrip") == 1.0
        assert wallclock.paced(20) == 20.0
        cal = tmp_path / "calibration.json"
        cal.write_text(json.dumps({"scale": {"compute": 1.0, "startup": 6.5,
                                             "roundtrip": 13.0}}))
        monkeypatch.setenv("EDT_WALL_CALIBRATION", str(cal))
        wallclock._scales.cache_clear()
        assert wallclock.calibrated()
        assert wallclock.budget_s(90.0, "startup") == pytest.approx(585.0)
        assert wallclock.budget_s(5.0, "roundtrip") == pytest.approx(65.0)
        assert wallclock.paced(20) == pytest.approx(20 / 13) and wallclock.paced(8) == 1.0
        with pytest.raises(ValueError, match="kind"):
            wallclock.scale("disk")
        cal.write_text(json.dumps({"scale": {"compute": 1.0}}))
        wallclock._scales.cache_clear()
        with pytest.raises(ValueError, match="no scale for startup, roundtrip"):
            wallclock.scale("compute")
    finally:
        monkeypatch.delenv("EDT_WALL_CALIBRATION", raising=False)
        wallclock._scales.cache_clear()
