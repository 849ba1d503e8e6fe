"""HIL: the closed loop for real — edt-bench run starts the plant and edt-fsw as processes on
the test bus (udp_host on the host, real vcan0 in the micro-VM) and the tests assert on
its JSON summary, its run folder, and the candump log decoded independently with cantools.

Every run uses the ``constant`` ionosphere so that a clean clone never builds the PyIRI grid
inside a test (the grid is exercised by the ionosphere tests and the demo).
"""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import can
import cantools
import numpy as np
import pytest

import wallclock

ROOT = Path(__file__).resolve().parents[1]
# Process start-up (imports, numba cache load, the handshake) is ~5 s on the host; in the vcan
# stage's guest it is the host's budget times the measured start-up slowdown (wallclock.py).
# Every run below gets this much on top of its own budget.
STARTUP_BUDGET_S = wallclock.budget_s(90.0, "startup")
# The plant's wait for edt-fsw's first answer gets the same allowance.
CHILD_ENV = dict(os.environ, EDT_STARTUP_TIMEOUT_S=f"{STARTUP_BUDGET_S:g}")

pytestmark = pytest.mark.bus


def bus_flags(bus_config: dict) -> list[str]:
    """The -i/-c/--bus-kwargs flags that put edt-bench run on the fixture's bus."""
    flags = ["-i", bus_config["interface"], "-c", str(bus_config["channel"])]
    extra = [f"{k}={v}" for k, v in bus_config.items()
             if k not in ("interface", "channel", "receive_own_messages")]
    if extra:
        flags += ["--bus-kwargs", *extra]
    return flags


def write_scenario(tmp_path: Path, body: str, name: str = "s.toml") -> Path:
    p = tmp_path / name
    p.write_text('[environment]\nionosphere = "constant"\n' + body)
    return p


def campaign_scenario(tmp_path: Path, faults: dict[str, str], duration_s: float) -> Path:
    """A fault campaign's scenario: lock-step, the active law from alpha 3, beta 6 deg (below
    the law's Vtilde threshold: the circuit stays closed), ``duration_s``, these [faults]
    (name -> TOML value)."""
    table = "".join(f"{k} = {v}\n" for k, v in faults.items())
    return write_scenario(tmp_path, '[control]\nmode = "active"\n[libration]\n'
                          f'alpha_deg = 3.0\nbeta_deg = 6.0\n[run]\nduration_s = {duration_s}\n'
                          f'speed = "lockstep"\n[faults]\n{table}')


def run_command(scenario: Path, out: Path, bus_config: dict, *extra: str) -> list[str]:
    """``edt-bench run`` of ``scenario`` into ``out`` on the fixture's bus: --json, no Rerun."""
    return [sys.executable, "-m", "bench.commands.run", "--scenario", str(scenario),
            "--out", str(out), "--json", "--rerun", "off", *extra, *bus_flags(bus_config)]


def start_run(scenario: Path, out: Path, bus_config: dict) -> subprocess.Popen:
    """run_command started in the background (pipes for stdout and stderr)."""
    return subprocess.Popen(run_command(scenario, out, bus_config), stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, cwd=ROOT, env=CHILD_ENV)


def interrupted_summary(p: subprocess.Popen) -> dict:
    """The summary a run stopped by a signal prints (exit code 130: interrupted)."""
    stdout, stderr = p.communicate(timeout=60)
    assert p.returncode == 130, stderr[-2000:]
    return json.loads(stdout)


def run_loop(tmp_path, bus_config, scenario: Path, *extra, timeout_s: float):
    out = tmp_path / "run"
    cmd = run_command(scenario, out, bus_config, *extra)
    if "--rerun" in extra:
        cmd.remove("off")
        cmd.remove("--rerun")
    t0 = time.monotonic()
    res = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT, env=CHILD_ENV,
                         timeout=timeout_s + 2 * STARTUP_BUDGET_S)
    wall = time.monotonic() - t0
    lines = [ln for ln in res.stdout.splitlines() if ln.strip()]
    assert len(lines) == 1, f"--json must print exactly one line; got:\n{res.stdout}\n" \
                            f"stderr:\n{res.stderr[-3000:]}"
    summary = json.loads(lines[0])
    return res, summary, out, wall


def decode_candump(log_path: Path) -> dict[str, list[int]]:
    """Counters per frame name from the recorder's candump log, decoded with cantools only
    (an independent reading of the bus: python-can's LogReader + the DBC, no bench code)."""
    db = cantools.database.load_file(ROOT / "protocols" / "edt.dbc")
    counters: dict[str, list[int]] = {}
    for msg in can.LogReader(str(log_path)):
        m = db.get_message_by_frame_id(msg.arbitration_id)
        sig = m.decode(bytes(msg.data), decode_choices=False)
        counters.setdefault(m.name, []).append(int(sig["COUNTER"]))
    return counters


def assert_counters_continuous(counters: list[int], bits: int, name: str) -> None:
    d = np.diff(np.asarray(counters)) % (1 << bits)
    assert np.all(d == 1), f"{name}: counter steps {sorted(set(d.tolist()))} (expected only 1)"


def assert_frames_clean(summary: dict) -> None:
    # The start-up handshake repeats step 0 until edt-fsw answers; the repeats sent before it
    # joined the bus are lost to it (at most handshake_sends - 1 of each plant frame). After
    # that nothing may be lost. The recorder joins before both processes start: it sees all.
    early = summary["handshake_sends"] - 1
    for name, f in summary["frames"].items():
        assert f["rejected"] == 0, f"{name} rejected: {summary['rejected_by_reason']}"
        lost = f["sent"] - f["received"]
        # (and their four PLANT_AUTH: one after each plant frame)
        allowed = early if name in ("TAM_SC", "TAM_TETHER", "EDT_HK", "SIM_TIME") else \
            4 * early if name == "PLANT_AUTH" else 0
        assert 0 <= lost <= allowed, f"{name}: sent {f['sent']} received {f['received']}"
        assert f["recorded"] == f["sent"], f"{name}: recorder saw {f['recorded']} of {f['sent']}"
    assert all(v is not False for v in summary["counters_continuous"].values()), \
        summary["counters_continuous"]


def test_lockstep_passive_600s(tmp_path, bus_config):
    """600 s of the paper's passive configuration in lock-step: bounded libration, estimate
    errors in band, every frame delivered, counters continuous, throughput."""
    sc = write_scenario(tmp_path, '[control]\nmode = "passive"\n[run]\nduration_s = 600\n'
                        'speed = "lockstep"\n')
    res, s, out, wall = run_loop(tmp_path, bus_config, sc, timeout_s=wallclock.budget_s(120, "roundtrip"))
    assert res.returncode == 0, res.stderr[-3000:]
    assert s["ok"] and s["steps"] == 600 and s["sim_time_s"] == 600.0
    assert s["frames"]["TAM_SC"]["sent"] >= 600 and s["frames"]["EDT_SWITCH_CMD"]["sent"] >= 600
    assert_frames_clean(s)
    assert s["lockstep_timeouts"] == 0 and s["watchdog_trips"] == 0
    assert s["switch_open_fraction"] == 0.0  # passive: always closed
    # Initial alpha = 2 deg, beta = 5 deg, rates 0: the conserved V~ (current small) keeps the
    # amplitudes at their initial values; 0.5 deg covers the ED torque over 600 s.
    assert s["max_abs_alpha_deg"] <= 2.5 and s["max_abs_beta_deg"] <= 5.5
    ee = s["estimate_error"]
    # Paper Table 1 (1000 s runs, 50 nT): 1-sigma 0.027 deg (alpha), 0.047 deg (beta),
    # 0.0085 / 0.0065 deg/s. One run after the first 100 s: a band ~5x wider, since a single
    # run's statistics scatter and the first minutes still carry the convergence transient.
    # The estimate goes out from CONVERGED on (the band at 2 sigma): from this start (the
    # ascending node) the Cramer-Rao 2-sigma of every state is inside the band from 172 s
    # (bench.studies.closed_loop), so >= 400 of the 500 samples after 100 s.
    for st, mean_max, sig_max in (("alpha", 0.15, 0.15), ("beta", 0.3, 0.3),
                                  ("alpha_rate", 0.01, 0.04), ("beta_rate", 0.01, 0.04)):
        assert ee[st]["n"] >= 400, ee[st]
        assert abs(ee[st]["mean"]) < mean_max and ee[st]["sigma"] < sig_max, (st, ee[st])
    # The orbit decays under ED drag: altitude_lost_m is the drop of the energy semi-major axis
    # (J2 included). Independent check: the work of the ED force, dE = integral F.v / M dt
    # (trapezoid over the 1 s samples), and da = 2 a^2 / mu dE. 5 %: the trapezoid on 1 s
    # samples of a smooth F.v plus the last step's work (not sampled) stay far inside it.
    truth = np.load(out / "truth.npz")
    from bench.plant.constants import MU_EARTH_M3_S2
    from bench.plant.simulator import SystemParams
    mass = SystemParams.from_system(None, n_strands=2).mass_kg
    power = np.einsum("ij,ij->i", truth["f_ed_n"], truth["v_eci_m_s"]) / mass
    d_energy = np.trapezoid(power, truth["t_s"]) + power[-1] * 1.0
    a = np.linalg.norm(truth["r_eci_m"][0])
    expected_loss = -2 * a * a / MU_EARTH_M3_S2 * d_energy
    assert expected_loss > 0
    assert abs(s["altitude_lost_m"] - expected_loss) < 0.05 * expected_loss, \
        (s["altitude_lost_m"], expected_loss)
    # Independent reading of the bus: the candump log decoded with cantools alone.
    counters = decode_candump(out / "bus.log")
    for name, bits in (("TAM_SC", 4), ("TAM_TETHER", 4), ("EDT_HK", 4), ("SIM_TIME", 4),
                       ("EDT_SWITCH_CMD", 8), ("FSW_HEALTH", 4)):
        assert len(counters[name]) == s["frames"][name]["sent"]
        assert_counters_continuous(counters[name], bits, name)
    assert np.all(truth["cmd_rx_ns"] > 0)  # every step got its command
    # The plant's receiver took only the FSW's frames (a frame under its own IDs is skipped
    # before the receiver).
    plant_stats = json.loads((out / "plant_stats.json").read_text())
    assert not any(plant_stats["receiver"]["accepted"].get(n, 0)
                   for n in ("TAM_SC", "TAM_TETHER", "EDT_HK", "SIM_TIME"))
    # CI budget: >= 20x real time for the loop itself (600 s sim in <= 30 s of loop wall),
    # on a 2-core host shared with other jobs, divided by the stage's measured round-trip
    # slowdown (a lock-step step is a few frames' round trips). bench/perf/loop_latency.py
    # measures the real figure (target >= 200x).
    assert s["sim_per_wall"] >= 20.0 / wallclock.scale("roundtrip"), \
        (s["sim_per_wall"], wallclock.scale("roundtrip"))


def test_lockstep_active_with_rerun(tmp_path, bus_config):
    """The Sec. V switch law in the loop, from a large libration; Rerun saved and merged."""
    sc = write_scenario(tmp_path, '[control]\nmode = "active"\n[libration]\nalpha_deg = 10.0\n'
                        'beta_deg = 15.0\n[run]\nduration_s = 600\nspeed = "lockstep"\n')
    rrd = tmp_path / "active.rrd"
    res, s, out, wall = run_loop(tmp_path, bus_config, sc, "--rerun", f"save:{rrd}",
                                 timeout_s=wallclock.budget_s(180, "roundtrip"))
    assert res.returncode == 0, res.stderr[-3000:]
    assert s["ok"] and s["steps"] == 600
    assert_frames_clean(s)
    assert s["lockstep_timeouts"] == 0 and s["watchdog_trips"] == 0
    # The law acted (V~ > 0.1 at these amplitudes) but did not keep the switch open for good.
    assert 0.0 < s["switch_open_fraction"] < 1.0, s["switch_open_fraction"]
    # Bounded libration: no growth beyond the initial amplitudes (+1 deg for ED torque).
    assert s["max_abs_alpha_deg"] <= 11.0 and s["max_abs_beta_deg"] <= 16.0
    truth = np.load(out / "truth.npz")
    # Estimate errors over the last 300 s: from x0 = 0 at alpha 10 deg / beta 15 deg the EKF
    # needs ~200 s and several resets to converge (edt-fsw's behaviour, seen in FSW_HEALTH);
    # once converged, the estimate the loop carries back must match the truth: |mean| and
    # sigma below 0.1 deg (alpha) and 0.3 deg (beta), ~3-6x the paper's Table 1 sigmas.
    late = truth["t_s"] >= 300.0
    for st, lim in (("alpha", 0.1), ("beta", 0.3)):
        err = np.degrees(truth[f"est_{st}_rad"][late] - truth[f"{st}_rad"][late])
        assert np.isfinite(err).all() and abs(err.mean()) < lim and err.std() < lim, \
            (st, err.mean(), err.std())
    assert truth["est_diverged"][late].max() == 0
    # edt-fsw got the run folder's checkpoint (supervisor): none at the start, the last cycle's
    # at the end (firmware_sim.nvm; the restart itself: test_fsw_restart.py)
    from firmware_sim import nvm
    from firmware_sim.config import load_config
    from firmware_sim.step import make_config
    rep = json.loads((out / "fsw_stats.json").read_text())
    assert (rep["restart"]["kind"], rep["restart"]["reason"]) == ("cold", "no_checkpoint")
    fp = nvm.fingerprint(make_config(load_config(str(out / "fsw.toml"), env={})))
    _, header = nvm.decode((out / "fsw_nvm.bin").read_bytes(), fp)
    # edt-fsw writes in a thread, the newest checkpoint wins (firmware_sim.nvm); its final
    # report is written before the writer's last write (close), which may still be pending
    assert header["seq"] == rep["cycles"]
    handed = rep["restart"]["writes"] + rep["restart"]["superseded"]
    assert rep["cycles"] - 1 <= handed <= rep["cycles"] and rep["restart"]["write_errors"] == 0
    # The switch state the plant applied follows the commands: where a command of step k was
    # applied, the state recorded at step k+1 equals it (no watchdog in this run).
    closed_cmd = truth["cmd_closed"][:-1]
    assert np.array_equal(truth["switch_closed"][1:], closed_cmd)
    # The merged recording holds both processes' entities (Rerun's own reader).
    assert s["rerun"]["file"] == str(rrd) and rrd.stat().st_size > 0
    from rerun.chunk import RrdReader
    rows: dict[str, int] = {}
    for chunk in RrdReader(rrd).stream():
        rows[chunk.entity_path] = rows.get(chunk.entity_path, 0) + chunk.num_rows
    for ent in ("/plant/truth/alpha_deg", "/plant/electro/current_ma", "/fsw/switch_cmd",
                "/fsw/reason"):
        # one sample per step; the FSW also logs handshake repeats
        assert 600 <= rows.get(ent, 0) <= 610, (ent, rows.get(ent))
    for ent in ("/fsw/estimate/alpha_deg", "/plant/error/angles_deg"):
        # shown only while the estimate is valid: at least the converged last 300 s (>= 98 %:
        # a step whose estimate frames miss the lock-step grace has no error sample)
        assert rows.get(ent, 0) >= 294, (ent, rows.get(ent))
    assert rows.get("/scene/tether_true", 0) >= 600 and rows.get("/scene/axes", 0) >= 1


@pytest.mark.slow
def test_realtime_30s_timing(tmp_path, bus_config):
    """30 s at --speed 1: timing within the CI budget (in the vcan stage's guest the latency
    bounds times its measured round-trip slowdown)."""
    sc = write_scenario(tmp_path, '[run]\nduration_s = 30\nspeed = 1\n')
    # The host's own scheduling noise, measured during the run: a plain Python deadline loop
    # at 10 Hz in a thread of this test process (bench/perf/loop_latency.noise_loop).
    import threading
    from bench.perf.loop_latency import noise_loop
    noise: dict = {}
    th = threading.Thread(target=lambda: noise.update(noise_loop(40.0, period_s=0.1)),
                          daemon=True)
    th.start()
    res, s, out, wall = run_loop(tmp_path, bus_config, sc, timeout_s=60)
    th.join(timeout=60)
    noise_max_s = max(d["max"] or 0.0 for d in noise.values()) / 1e3
    assert res.returncode == 0, res.stderr[-3000:]
    assert s["ok"] and s["steps"] == 30
    assert_frames_clean(s)
    tr = np.load(out / "truth.npz")
    # Paced at 1 Hz against absolute deadlines: emission k happens k seconds after emission 0
    # (the pacer's origin), never early, and without drift. Budget per step: 50 ms (times the
    # stage's round-trip slowdown) plus the worst scheduling delay the plain loop suffered in
    # the same minute — on a host starved by other jobs no process can be on time, and the
    # test must not claim so.
    rt = wallclock.scale("roundtrip")
    offset_s = (tr["emit_ns"] - tr["emit_ns"][0]) / 1e9 - np.arange(30)
    assert np.all(offset_s >= -1e-4)  # never early (0.1 ms: clock read granularity)
    budget_s = 0.05 * rt + noise_max_s
    assert offset_s.max() < budget_s, (offset_s.max(), noise)
    # CI budget on a 2-core host shared with other jobs: end-to-end latency p50 5 ± 5 ms (the
    # host figure is ~2-3 ms; the target p99 5 ms lives in bench/perf/loop_latency.py),
    # emission lateness p50 <= 1 ms, each times the round-trip slowdown. While the host let
    # the plain loop run on time (noise max below 50 ms) also: every command inside the 100 ms
    # deadline but at most one of the 29 timed steps, and emission lateness max <= 100 ms.
    assert s["latency_ms"]["p50"] <= 10.0 * rt, (s["latency_ms"], rt)
    assert s["lateness_ms"]["p50"] <= 1.0 * rt, (s["lateness_ms"], rt)
    if noise_max_s < 0.05:
        assert s["deadline_misses"] <= 1, (s["latency_ms"], noise)
        assert s["lateness_ms"]["max"] <= 100.0, (s["lateness_ms"], noise)


def test_fsw_crash_is_reported_not_hung(tmp_path, bus_config):
    """edt-fsw exits at start (bad configuration): the run reports it with the exit code and
    its last stderr lines, stops the plant and still prints a summary — within a bound."""
    sc = write_scenario(tmp_path, '[run]\nduration_s = 600\n')
    env_bad = dict(CHILD_ENV, EDT_FSW_MODE="bogus")
    out = tmp_path / "run"
    cmd = run_command(sc, out, bus_config)
    t0 = time.monotonic()
    res = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT, env=env_bad,
                         timeout=STARTUP_BUDGET_S)
    assert res.returncode == 1
    s = json.loads(res.stdout)
    assert s["crash"]["process"] == "fsw" and "edt-fsw" in s["crash"]["command"] and s["crash"]["exit_code"] == 2
    assert "bogus" in s["crash"]["stderr_tail"] or "mode" in s["crash"]["stderr_tail"]
    assert (out / "summary.json").exists()
    assert time.monotonic() - t0 < STARTUP_BUDGET_S


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_ctrl_c_stops_both_and_writes_summary(tmp_path, bus_config, sig):
    """SIGINT (Ctrl-C) or SIGTERM to edt-bench run: both processes stop cleanly, none is left
    behind, and the summary is still written."""
    sc = write_scenario(tmp_path, '[run]\nduration_s = 3600\nspeed = 1\n')
    out = tmp_path / "run"
    p = start_run(sc, out, bus_config)
    deadline = time.monotonic() + STARTUP_BUDGET_S
    stderr_path = out / "plant.stderr"
    while time.monotonic() < deadline:  # wait until the loop runs (the handshake is done)
        if stderr_path.exists() and "answered" in stderr_path.read_text() or \
                (out / "plant.stderr").exists() and (out / "truth.npz").exists():
            break
        if stderr_path.exists() and "ready after" in stderr_path.read_text():
            time.sleep(3.0)
            break
        time.sleep(0.2)
    p.send_signal(sig)
    s = interrupted_summary(p)
    assert s["interrupted"] is True and (out / "summary.json").exists()
    assert s["exit_codes"]["plant"] in (0, 130) and s["exit_codes"]["fsw"] == 0
    assert s["steps"] >= 1 and (out / "truth.npz").exists()
    # No child left running: nothing still refers to this run folder.
    left = subprocess.run(["pgrep", "-f", str(out)], capture_output=True, text=True).stdout
    assert left.strip() == "", f"processes left behind: {left}"
