"""The C flight software in the bench's closed loop: ``edt-bench run --fsw '.build/edt-fsw-c
-i {interface} -c {channel} --key-file {key_file}'`` (the command README and docs/icd.md
give), in lock-step on the test bus.

The run is judged from the bus, as for any flight software: it completes, is ok, every step's
command is received and accepted by the plant (none refused, no lock-step wait timed out, no
watchdog trip), the bus carries nothing foreign, forged or implausible, the estimate
converges and the Sec. V law acts (the ``active`` scenario: 10/15 deg). The program takes the
scenario's configuration from the run folder's ``fsw.toml`` (EDT_RUN_DIR) without being told,
so it flies the scenario's mode, as edt-fsw does. Its own report agrees with the plant.
Replayed across a restart (edt-bench replay of edt-fsw's golden log), it differs from edt-fsw
only where its cold start says it must.
"""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from hil_tests.conftest import bus_config_to_cli
from hil_tests.fsw_c_build import BINARY, build

ROOT = Path(__file__).resolve().parents[1]
SECONDS = 400          # the cold start converges after ~230 s of the active scenario
C_CMD = (f"{BINARY} -i {{interface}} -c {{channel}} --key-file {{key_file}} "
         f"--stats-file {{run_dir}}/edt-fsw-c.json")

pytestmark = pytest.mark.bus


@pytest.fixture(scope="module")
def c_run(bus_config_factory, tmp_path_factory):
    build("fsw-c")
    out = tmp_path_factory.mktemp("fsw_c_loop") / "run"
    cmd = [sys.executable, "-m", "bench.commands.run", "--scenario", "active", "--speed",
           "lockstep", "--duration", str(SECONDS), "--rerun", "off", "--json", "--out",
           str(out), "--fsw", C_CMD, *bus_config_to_cli(bus_config_factory())]
    res = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=900)
    return res, out


def test_the_run_is_ok_and_every_command_accepted(c_run):
    res, out = c_run
    assert res.returncode == 0, res.stderr[-3000:]
    s = json.loads(res.stdout)
    assert s["ok"] is True and s["completed"] is True, s.get("startup_error")
    assert s["steps"] == SECONDS and s["exit_codes"] == {"plant": 0, "fsw": 0}
    cmd = s["frames"]["EDT_SWITCH_CMD"]
    assert cmd["received"] == SECONDS and cmd["rejected"] == 0, cmd
    assert s["lockstep_timeouts"] == 0 and s["watchdog_trips"] == 0
    assert s["bus_integrity"]["clean"] is True
    for what in ("foreign_frames", "implausible", "bad_mac", "counter_anomalies"):
        assert s["bus_integrity"][what]["total"] == 0, (what, s["bus_integrity"][what])
    # the bench reports what it cannot know of another flight software, never a pass
    assert "fsw_stage_latency_us" in s["not_applicable"]


def test_it_estimates_and_the_law_acts(c_run):
    res, out = c_run
    s = json.loads(res.stdout)
    story = s["story"]
    assert story["converged_s"] is not None and story["converged_s"] <= 300, story
    assert any(a["action"] == "opened" for a in story["law_actions"]), story
    assert 0.0 < s["switch_open_fraction"] < 1.0
    err = s["estimate_error"]
    assert err["alpha"]["n"] >= SECONDS - 300      # estimate frames flown from convergence
    # the 2-sigma band CONVERGED claims (docs/verify.md EST-02): 0.3 deg, 0.01 deg/s
    for state, band in (("alpha", 0.3), ("beta", 0.3), ("alpha_rate", 0.01),
                        ("beta_rate", 0.01)):
        assert abs(err[state]["mean"]) < band, (state, err[state])


def test_it_flew_the_scenarios_configuration_and_reports_the_same(c_run):
    res, out = c_run
    s = json.loads(res.stdout)
    first = (out / "fsw.stderr").read_text().splitlines()[0]
    assert f"config {out}/fsw.toml; mode active, Vtilde_th 0.1," in first, first
    report = json.loads((out / "edt-fsw-c.json").read_text())
    assert report["final"] is True and report["cycles"] == SECONDS
    assert report["sent"]["EDT_SWITCH_CMD"] == SECONDS
    assert report["receiver"]["rejected_total"] == 0, report["receiver"]
    assert report["ground"]["law"]["mode"] == "active"
    assert report["send_errors"] == 0 and report["encode_errors"] == 0
    recorded = s["recorder"]["crypto_pdus"]["verified"]
    assert recorded["FSW_HEALTH"] == report["sent"]["FSW_HEALTH"] == SECONDS
    assert recorded["FSW_STATE_ANG"] == report["sent"].get("FSW_STATE_ANG"), recorded


def test_replayed_across_a_restart_it_differs_from_edt_fsw_only_by_its_cold_start(bus_config):
    """edt-bench replay of the golden log edt-fsw wrote over a restart (ground_restart: ground
    overrides, edt-fsw killed at 150 s and started again warm from its checkpoint at 217 s)
    into edt-fsw-c: the same commands, reasons and parameters at every step; estimates and
    health identical up to the restart, and different only after it, where edt-fsw-c starts
    cold (no NVM: docs/icd.md 12) and so declares CONVERGED later."""
    from hil_tests.test_replay import DATA, replay

    build("fsw-c")
    golden = DATA / "ground_restart" / "golden.log.gz"
    rep = replay(golden, "--golden", golden, "--fsw",
                 f"{BINARY} -i {{interface}} -c {{channel}} --key-file {{key_file}}",
                 bus_cli_args=bus_config_to_cli(bus_config), codes=(1,))
    assert rep["replay"]["unanswered"] == 0 and rep["fsw_exit_codes"] == [0, 0]
    (outage,) = rep["outages"]
    restart = outage["restart_at"]
    assert rep["starts"] == [0, restart]
    by = {s["signal"]: s for s in rep["diff"]["signals"]}
    for sig in ("EDT_SWITCH_CMD.SWITCH_CMD", "EDT_SWITCH_CMD.REASON", "FSW_PARAMS.MODE",
                "FSW_PARAMS.GND_OVR", "FSW_PARAMS.VT_TH", "FSW_HEALTH.RESETS"):
        assert by[sig]["beyond"] == 0 and by[sig]["compared"] >= 300, by[sig]
    differing = {k: s for k, s in by.items() if s["beyond"]}
    assert "FSW_HEALTH.CONVERGED" in differing                    # the cold start shows
    assert all(s["first_step"] >= restart for s in differing.values()), differing
