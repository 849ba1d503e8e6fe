"""A 15 s smoke of the soak (bench.perf.soak) on the test's bus: the script runs the active
scenario in real time, samples every process's memory, and its figures are complete and sane.
The soak's own figures (an hour: latency, RSS growth, frames) are printed by
``python -m bench.perf.soak`` and recorded in docs/faults.md ("Soak"); they are not a test.
"""
from __future__ import annotations

import json
import subprocess
import sys

import pytest

import wallclock
from hil_tests.conftest import bus_config_to_cli
from test_hil_loop import ROOT, STARTUP_BUDGET_S

pytestmark = pytest.mark.bus

SECONDS = 15
SAMPLE_S = 2.0


def test_soak_smoke_15s(tmp_path, bus_config):
    res = subprocess.run([sys.executable, "-m", "bench.perf.soak", "--minutes", f"{SECONDS / 60:g}",
                          "--json", "--sample-s", f"{SAMPLE_S:g}", "--out", str(tmp_path / "run"),
                          *bus_config_to_cli(bus_config)],
                         capture_output=True, text=True, cwd=ROOT,
                         timeout=SECONDS + 2 * STARTUP_BUDGET_S)
    assert res.returncode == 0, res.stderr[-3000:]
    fig = json.loads(res.stdout)
    # every step on the wire: with the link down (another test's bus_down in this namespace:
    # 13 of 15 SIM_TIMEs sent, 03:10 UTC) the run is rightly not ok
    plant = json.loads((tmp_path / "run" / "plant_stats.json").read_text())
    assert plant["send_errors"] == 0, ("the plant's sends failed: the bus itself was down",
                                       plant["send_errors"])
    assert fig["run"]["exit_code"] == 0 and fig["run"]["ok"], fig["run"]
    assert fig["run"]["steps"] == SECONDS
    assert fig["minutes"] == SECONDS / 60
    # Nothing lost: every frame sent was received by its consumer and recorded. The start-up
    # handshake repeats step 0 until edt-fsw answers; the repeats sent before it joined the
    # bus are lost to it: at most handshake_sends - 1 of each plant frame (and four PLANT_AUTH
    # each), none of edt-fsw's (as test_hil_loop.assert_frames_clean).
    early = json.loads((tmp_path / "run" / "summary.json").read_text())["handshake_sends"] - 1
    # (the estimates, FSW_STATE_*, go out only once the filter converged: not within 15 s)
    assert all(fig["frames"][n]["sent"] >= SECONDS for n in ("TAM_SC", "EDT_SWITCH_CMD",
                                                              "SIM_TIME")), fig["frames"]
    for name, f in fig["frames"].items():
        assert f["recorded"] == f["sent"], (name, f)
        allowed = early if name in ("TAM_SC", "TAM_TETHER", "EDT_HK", "SIM_TIME") else \
            4 * early if name == "PLANT_AUTH" else 0
        assert 0 <= f["sent"] - f["received"] <= allowed, (name, f, early)
    # The sampler saw all three processes every SAMPLE_S while they ran, and the growth figure
    # (from a third of the run to its end) exists for each; its bound is the soak's, not this
    # smoke's (15 s is inside the import and numba-load phase).
    procs = {"supervisor", "plant", "edt-fsw"}
    full = [s for s in fig["rss_mb"] if procs <= {n for n, v in s["rss_mb"].items() if v}]
    assert len(full) >= SECONDS / SAMPLE_S / 2, fig["rss_mb"]
    assert set(fig["rss_growth_pct"]) >= procs
    assert all(fig["rss_growth_pct"][p] is not None for p in procs), fig["rss_growth_pct"]
    # Timing, generous: real time (sim/wall ~1) and the latency p50 bound of the CI budget
    # (test_hil_loop.test_realtime_30s_timing has the tighter checks), times the vcan stage's
    # measured round-trip slowdown.
    assert SECONDS - 1 <= fig["wall_s"] <= SECONDS + 2 * STARTUP_BUDGET_S, fig["wall_s"]
    assert fig["latency_ms"]["p50"] <= 10.0 * wallclock.scale("roundtrip"), fig["latency_ms"]
