"""Any flight software under test (issue 18): ``edt-bench run --fsw CMD`` and ``--fsw external``
with a flight software written from docs/icd.md alone (hil_tests/fsw_doubles/icd_minimal.py:
the standard library only, none of the bench's code), on the test bus.

The double answers every authenticated SIM_TIME with a signed EDT_SWITCH_CMD (closed, MODE)
and sends no optional frame, so these runs also show what the summary says of the figures
that need those frames (``not_applicable``, never a pass).
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

import wallclock
from protocols.secoc import write_key_file

ROOT = Path(__file__).resolve().parents[1]
DOUBLE = ROOT / "hil_tests" / "fsw_doubles" / "icd_minimal.py"
#: Process start-up (imports, numba cache load) on the host, times the vcan stage's measured
#: start-up slowdown (wallclock.py).
STARTUP_BUDGET_S = wallclock.budget_s(90.0, "startup")
CHILD_ENV = dict(os.environ, EDT_STARTUP_TIMEOUT_S=f"{STARTUP_BUDGET_S:g}")
#: Its idle exit (an orphan's net) beyond the longest wait for a compiling plant.
MINIMAL = (f"{DOUBLE} -i {{interface}} -c {{channel}} --key-file {{key_file}} "
           f"--exit-after-idle {3 * STARTUP_BUDGET_S:g}")


def _bus_flags(cfg: dict) -> list[str]:
    flags = ["-i", cfg["interface"], "-c", str(cfg["channel"])]
    if "port" in cfg:
        flags += ["--bus-kwargs", f"port={cfg['port']}"]
    return flags


def _run(tmp_path, bus_config, *extra, duration_s=20, env=CHILD_ENV):
    scenario = tmp_path / "s.toml"
    scenario.write_text('[environment]\nionosphere = "constant"\n')
    out = tmp_path / "run"
    cmd = [sys.executable, "-m", "bench.commands.run", "--scenario", str(scenario),
           "--duration", str(duration_s), "--out", str(out), "--json", "--rerun", "off",
           "--mavlink", "off", *_bus_flags(bus_config), *extra]
    res = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT, env=env,
                         timeout=3 * STARTUP_BUDGET_S + 120)
    lines = [ln for ln in res.stdout.splitlines() if ln.startswith("{")]
    summary = json.loads(lines[-1]) if lines else None
    return res, summary, out


def _key(tmp_path, name="run.key") -> Path:
    path = tmp_path / name
    write_key_file(path)
    return path


@pytest.mark.bus
def test_a_minimal_flight_software_passes_a_run(tmp_path, bus_config):
    """Switch commands only: the run completes and is ok; the figures that need estimate
    frames or edt-fsw's report are not_applicable; latency, bus_integrity and the switch
    history come from the bus and are real."""
    port = f" --port {{port}}" if bus_config["interface"] == "udp_host" else ""
    res, s, out = _run(tmp_path, bus_config, "--fsw", MINIMAL + port)
    assert res.returncode == 0 and s["ok"], res.stderr[-3000:]
    assert s["completed"] and s["steps"] == 20 and s["flight_software"]["fsw"] == MINIMAL + port
    na = s["not_applicable"]
    for state in ("alpha", "beta", "alpha_rate", "beta_rate"):
        assert s["estimate_error"][state] == "not_applicable"
        assert f"estimate_error.{state}" in na
    assert {"story.converged_s", "fsw_stage_latency_us", "fsw_cycles"} <= set(na)
    assert s["fsw_cycles"] == "not_applicable" and s["exit_codes"]["fsw"] == 0
    # what the bus gives, for any flight software
    assert s["frames"]["EDT_SWITCH_CMD"]["received"] == 20
    assert s["frames"]["EDT_SWITCH_CMD"]["recorded"] == 20
    assert s["latency_ms"]["n"] == 19 and s["latency_ms"]["p50"] > 0
    assert s["bus_integrity"]["clean"] and s["lockstep_timeouts"] == 0
    assert s["switch_open_fraction"] == 0.0 and s["watchdog_trips"] == 0
    assert s["story"]["silences"] == [] and s["story"]["law_actions"] == []
    assert not s["not_recorded"], s["not_recorded"]
    # CMD ran as words with its placeholders replaced, never through a shell
    words = (out / "commands.txt").read_text().splitlines()[-1]
    assert words.startswith(f"{DOUBLE} -i {bus_config['interface']} -c ") and "{" not in words
    assert "--key-file /" in words


@pytest.mark.bus
def test_external_waits_for_a_flight_software_it_did_not_start(tmp_path, bus_config):
    """--fsw external: the bench spawns nothing; a flight software started here, 2 s after
    the plant is ready (its handshake running), with the key of --key-file, is waited for
    and flown."""
    key = _key(tmp_path)
    fsw_cmd = [sys.executable, str(DOUBLE), "-i", bus_config["interface"], "-c",
               str(bus_config["channel"]), "--key-file", str(key),
               "--exit-after-idle", f"{3 * STARTUP_BUDGET_S:g}"]    # the plant may compile long
    if "port" in bus_config:
        fsw_cmd += ["--port", str(bus_config["port"])]
    env = dict(CHILD_ENV)
    env.pop("EDT_STARTUP_TIMEOUT_S")        # --fsw-wait is the start-up wait here
    box = {}

    plant_log = tmp_path / "run" / "plant.stderr"

    def start_late():
        deadline = time.monotonic() + 3 * STARTUP_BUDGET_S      # _run's own timeout
        while time.monotonic() < deadline and not (
                plant_log.exists() and "ready after" in plant_log.read_text()):
            time.sleep(0.2)
        time.sleep(2.0)                     # the plant sends step 0 at 0, 0.5, 1, 2 s ...
        box["fsw"] = subprocess.Popen(fsw_cmd, stderr=subprocess.PIPE, text=True)
    import threading
    t = threading.Thread(target=start_late, daemon=True)
    t.start()
    try:
        res, s, out = _run(tmp_path, bus_config, "--fsw", "external", "--key-file", str(key),
                           "--fsw-wait", f"{STARTUP_BUDGET_S:g}", duration_s=15, env=env)
    finally:
        t.join()
        box["fsw"].terminate()
        _, err = box["fsw"].communicate(timeout=10)
    assert res.returncode == 0 and s["ok"], res.stderr[-3000:]
    assert s["steps"] == 15 and "fsw" not in s["exit_codes"]
    assert s["handshake_sends"] >= 2            # step 0 repeated until it answered
    assert s["frames"]["EDT_SWITCH_CMD"]["received"] == 15
    assert "answered" in err and key.exists()  # the user's key file is left where it was
    assert "--fsw external: starting no flight software" in res.stderr


def test_process_faults_are_refused_with_external(tmp_path):
    """The bench cannot kill or restart what it did not start: exit 2 before anything runs."""
    cfg = {"interface": "udp_host", "channel": "239.255.1.2", "port": 45001}
    res, s, out = _run(tmp_path, cfg, "--fsw", "external", "--key-file", str(_key(tmp_path)),
                       "--fault", "fsw_crash_restart@10:5")
    assert res.returncode == 2 and s is None
    assert res.stderr.startswith("error: fault fsw_crash_restart kills, stops or restarts the "
                                 "flight software, but with --fsw external"), res.stderr
    assert not (out / "bus.log").exists()


@pytest.mark.bus
@pytest.mark.parametrize("how", ["signs with another key", "holds another key"])
def test_a_wrong_key_is_named_at_start_up(tmp_path, bus_config, how):
    """A flight software that signs with another key is refused for its MAC, and the run says
    so; one that holds another key refuses every SIM_TIME and never answers: nothing heard."""
    other = _key(tmp_path, "other.key")
    port = f" --port {{port}}" if bus_config["interface"] == "udp_host" else ""
    fsw = MINIMAL + port + (f" --sign-key-file {other}" if how.startswith("signs") else "")
    if how.startswith("holds"):
        fsw = fsw.replace("{key_file}", str(other))
    env = dict(CHILD_ENV)
    env.pop("EDT_STARTUP_TIMEOUT_S")
    res, s, out = _run(tmp_path, bus_config, "--fsw", fsw, "--fsw-wait", "4", env=env)
    assert res.returncode == 1 and not s["completed"] and s["steps"] == 0
    err = s["startup_error"]
    assert err.startswith("the flight software did not answer step 0 within 4 s: "), err
    if how.startswith("signs"):
        assert "EDT_SWITCH_CMD refused for a bad MAC (check the key" in err, err
    else:
        assert "nothing heard from it at all" in err and "check the key" in err, err
    assert err in res.stderr or err in json.dumps(s)


@pytest.mark.bus
def test_restart_fault_restarts_the_same_command(tmp_path, bus_config):
    """fsw_crash_restart on a spawned CMD: SIGKILL, then the same CMD again (a cold start: the
    double keeps nothing); the watchdog takes the switch meanwhile, the restarted one's
    commands are applied again; re-convergence is not judged (no estimate frames), not passed.

    While no flight software answers, a lock-step plant shortens its wait to 50 ms a step
    (bench.loop.plant_node.process): the run is long enough in sim time (186 steps after the
    restart, >= 9 s wall) for the new process to start on a loaded host."""
    DURATION_S = 200
    port = f" --port {{port}}" if bus_config["interface"] == "udp_host" else ""
    wrapped = MINIMAL.replace(str(DOUBLE), str(DOUBLE.with_name("wrapped.sh"))) + port
    res, s, out = _run(tmp_path, bus_config, "--fsw", wrapped,
                       "--fault", "fsw_crash_restart@8:6", duration_s=DURATION_S)
    assert res.returncode == 0 and s["ok"], (res.stderr[-3000:], s and s.get("faults"))
    (e,) = s["faults"]
    assert e["name"] == "fsw_crash_restart" and e["passed"], e
    assert "re-converged" in e["not_applicable"]
    assert e["reaction"]["watchdog_at_s"] is not None and e["reaction"]["fsw_reset_at_s"] >= 14
    assert any("the flight software started again" in ev for ev in s["events"])
    log = (out / "fsw.stderr").read_text()
    assert log.count("answering SIM_TIME") == 2          # two processes of the one CMD
    # every step is answered but those of the outage (killed at 8 s, answering again from
    # fsw_reset_at_s: the new process's start-up, wall time a lock-step run does not wait for)
    reset = e["reaction"]["fsw_reset_at_s"]
    assert s["frames"]["EDT_SWITCH_CMD"]["received"] >= 8 + (DURATION_S - reset) - 1
    # CMD is a wrapper script (wrapped.sh) that does not exec: the kill and the stop at the
    # end reached its program too (its process group), so no orphan answered beside the new
    # one (the bus is clean: no second command of a step) and none outlives the run
    pids = [int(p) for p in (out / "wrapped.pids").read_text().split()]
    assert len(pids) == 2
    assert [pid for pid in pids if _running(pid)] == []


def _running(pid: int) -> bool:
    """Alive and not a zombie (an orphan killed is reaped by whoever adopted it, in time)."""
    deadline = time.monotonic() + 10.0
    while True:
        try:
            state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
        except (FileNotFoundError, ProcessLookupError, IndexError):
            return False
        if state in ("Z", "X") or time.monotonic() > deadline:
            return state not in ("Z", "X")
        time.sleep(0.2)


def test_the_human_summary_says_what_is_not_applicable_once_per_reason():
    from bench.commands.run import _human

    na = {"estimate_error.alpha": "no FSW_STATE_ANG accepted from the flight software",
          "estimate_error.beta": "no FSW_STATE_ANG accepted from the flight software",
          "fsw_cycles": "edt-fsw's own report"}
    text = _human({"not_applicable": na, "flight_software": {"fsw": "my-fsw -i x"},
                   "estimate_error": {k: "not_applicable" for k in ("alpha", "beta")},
                   "startup_error": "the flight software did not answer step 0 within 4 s: x"})
    assert "flight software   my-fsw -i x" in text
    assert "estimate error    alpha not applicable, beta not applicable" in text
    assert ("not applicable    estimate_error.alpha, estimate_error.beta (no FSW_STATE_ANG "
            "accepted from the flight software); fsw_cycles (edt-fsw's own report)") in text
    assert "START-UP FAILED   the flight software did not answer step 0 within 4 s: x" in text


@pytest.mark.bus
def test_estimate_error_is_measured_whenever_estimate_frames_are_sent(tmp_path, bus_config):
    """The double sends FSW_STATE_ANG (alpha = beta = 0, no estimator) and its FSW_AUTH, no
    FSW_HEALTH: estimate_error.alpha/beta are measured (the error is minus the truth, checked
    here against truth.npz), the rates not_applicable."""
    import numpy as np

    port = f" --port {{port}}" if bus_config["interface"] == "udp_host" else ""
    res, s, out = _run(tmp_path, bus_config, "--fsw", MINIMAL + port + " --zero-estimate")
    assert res.returncode == 0 and s["ok"], res.stderr[-3000:]
    assert s["frames"]["FSW_STATE_ANG"]["received"] == 20 and s["bus_integrity"]["clean"]
    na = s["not_applicable"]
    assert "estimate_error.alpha" not in na and "story.converged_s" not in na
    assert {"estimate_error.alpha_rate", "estimate_error.beta_rate"} <= set(na)
    with np.load(out / "truth.npz") as z:
        alpha, beta = np.degrees(z["alpha_rad"]), np.degrees(z["beta_rad"])
        assert np.all(z["est_alpha_rad"] == 0.0)              # every step's estimate stored
    for state, truth in (("alpha", alpha), ("beta", beta)):
        ee = s["estimate_error"][state]
        assert ee["n"] == 20
        assert ee["mean"] == pytest.approx(-truth.mean(), abs=1e-9)
        assert ee["sigma"] == pytest.approx(truth.std(ddof=1), abs=1e-9)
