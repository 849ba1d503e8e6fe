"""HIL: the supervisor's faults (docs/faults.md) in real closed-loop runs on the test bus —
edt-fsw killed, killed and restarted, stopped; the plant stopped; the run folder full; Ctrl-C
while the processes start. Each test asserts the catalogue's reaction and bound from the run's
summary (``faults[].passed``) and again from the run's own record (``truth.npz``, the candump
log), so a wrong verdict cannot pass unseen.

The process faults act the same on any bus (the supervisor signals processes; the bus carries
what it carries either way): they run on udp_host, not in the vcan micro-VM.
"""
from __future__ import annotations

import json
import os
import signal
import time

import can
import cantools
import numpy as np
import pytest

import wallclock
from test_hil_loop import ROOT, STARTUP_BUDGET_S, interrupted_summary, run_loop, start_run, \
    write_scenario

pytestmark = pytest.mark.bus

#: Wall-clock bounds of these runs, written for the host, times the vcan stage's measured
#: round-trip slowdown (wallclock.py): a lock-step step is a few frames' round trips, and the
#: plant's wait for an answer must not expire where every answer takes longer.
RT = wallclock.scale("roundtrip")
LOCKSTEP_TIMEOUT = f"lockstep_timeout_s = {0.5 * RT:g}\n"


def entry(summary: dict, name: str) -> dict:
    found = [f for f in summary["faults"] if f["name"] == name]
    assert len(found) == 1, summary["faults"]
    return found[0]


def est_error_deg(tr, k):
    a = np.degrees((tr["est_alpha_rad"][k] - tr["alpha_rad"][k] + np.pi) % (2 * np.pi) - np.pi)
    return a, np.degrees(tr["est_beta_rad"][k] - tr["beta_rad"][k])


@pytest.fixture(scope="module")
def restart_and_hang(tmp_path_factory, bus_config_factory):
    """One lock-step run (timing is not the point here): edt-fsw killed at 300 s (after its
    convergence: from this start CONVERGED rises at ~227 s, the Cramer-Rao 2-sigma) and a new one
    started 10 s later; once that one has converged and controls, edt-fsw stopped for 6 s at
    520 s (past the restart's re-convergence bound, so the two reactions cannot mix). Active
    law from alpha 10, beta 15 deg, so re-convergence means something."""
    tmp = tmp_path_factory.mktemp("restart_hang")
    sc = write_scenario(tmp, '[control]\nmode = "active"\n[libration]\nalpha_deg = 10.0\n'
                        'beta_deg = 15.0\n[run]\nduration_s = 620\nspeed = "lockstep"\n'
                        + LOCKSTEP_TIMEOUT +
                        '[faults]\nfsw_crash_restart = "300:10"\nfsw_hang = "520:6"\n')
    res, s, out, wall = run_loop(tmp, bus_config_factory(), sc, timeout_s=240 * RT)
    return res, s, out, np.load(out / "truth.npz")


def test_fsw_crash_restart(restart_and_hang):
    """The new edt-fsw is accepted at once, re-converges within the catalogue's bound (a warm
    restart from the run's checkpoint: 60 s) and the law acts again."""
    from bench.faults.catalogue import CATALOGUE
    res, s, out, tr = restart_and_hang
    assert res.returncode in (0, 3, 4), res.stderr[-3000:]  # 3/4 are judged by the others
    e = entry(s, "fsw_crash_restart")
    assert e["passed"], (e["failures"], e["reaction"], e["counts"])
    r = e["reaction"]
    assert s["crash"] is None and any("the flight software started again" in ev for ev in s["events"])
    # independent of the verdict: the outage, the fallback, the new FSW's answers
    k_kill = int(np.ceil(e["at_s"]))
    last = max(k for k in range(k_kill + 3) if tr["cmd_rx_ns"][k] >= 0)
    k_wd = int(np.flatnonzero(tr["watchdog"][last:] == 1)[0]) + last
    assert k_wd - last in (3, 4) and tr["switch_closed"][k_wd] == 1      # watchdog_s = 3
    k_new = int(r["fsw_reset_at_s"])
    assert np.all(tr["cmd_rx_ns"][k_new:k_new + 20] >= 0)                 # accepted at once
    assert tr["watchdog"][k_new + 1] == 0
    conv = int(r["reconverged_at_s"])
    assert conv - k_new <= CATALOGUE["fsw_crash_restart"].bound["reconverge_s"]
    ea, eb = est_error_deg(tr, slice(conv, conv + 30))
    assert np.all(np.abs(ea) <= 0.5) and np.all(np.abs(eb) <= 1.5)
    assert r["recovered_at_s"] is not None
    rep = json.loads((out / "fsw_stats.json").read_text())["restart"]     # the new edt-fsw's
    assert (rep["kind"], rep["reason"]) == ("warm", "validated"), rep


def test_fsw_hang(restart_and_hang):
    """SIGSTOP for 6 s of sim time: the switch falls back 3 s after the last command; after
    SIGCONT commands are applied again within 5 s, and its answers to the old steps are not."""
    res, s, out, tr = restart_and_hang
    e = entry(s, "fsw_hang")
    assert e["passed"], (e["failures"], e["reaction"], e["counts"])
    r = e["reaction"]
    assert r["watchdog_at_s"] is not None and r["fallback_state"] == "closed"
    k_end = int(np.ceil(e["end_s"]))
    back = k_end + int(np.flatnonzero(tr["cmd_rx_ns"][k_end:] >= 0)[0])
    assert back - e["end_s"] <= 5 and tr["watchdog"][back + 1] == 0
    # its backlog (answers to the steps emitted while it was stopped) came late, not applied
    assert e["counts"]["late_commands"] > 0


def test_fsw_crash(tmp_path, bus_config):
    """edt-fsw killed and not restarted (the watchdog scenario): the switch unit falls back to
    its default (closed) 3 s of sim time after the last command, reports WATCHDOG = 1 in EDT_HK
    and stays there; the run completes."""
    sc = write_scenario(tmp_path, '[control]\nmode = "open"\n[faults]\nfsw_crash = 20.0\n'
                        '[switch]\nwatchdog_s = 3.0\ndefault_closed = true\n'
                        '[run]\nduration_s = 40\nspeed = "lockstep"\n' + LOCKSTEP_TIMEOUT)
    res, s, out, wall = run_loop(tmp_path, bus_config, sc, timeout_s=120 * RT)
    assert res.returncode == 0, res.stderr[-3000:]
    assert s["ok"] and s["steps"] == 40 and s["crash"] is None
    assert s["exit_codes"]["fsw"] == -signal.SIGKILL and s["watchdog_trips"] == 1
    e = entry(s, "fsw_crash")
    assert e["passed"] and e["reaction"]["fallback_state"] == "closed", e
    tr = np.load(out / "truth.npz")
    got = np.flatnonzero(tr["cmd_rx_ns"] > 0)
    k_last = int(got.max())
    # killed within a few steps of the recorder seeing t = 20 s (maybe before it answered 20):
    # in lock-step a step takes a few ms, and the supervisor's fault watcher polls the
    # recorder, which verifies each frame's PDU first (once 23 on a loaded CI host). What
    # follows is judged from the last command applied, wherever it was.
    assert 19 <= k_last <= 26, k_last
    wd = tr["watchdog"]
    # Sim-time rule: in lock-step the last command is applied at t = k_last exactly, so the
    # 3 s are complete at step k_last + 3. Once, and for good.
    k_trip = int(np.flatnonzero(wd == 1).min())
    assert k_trip == k_last + 3, (k_last, k_trip)
    assert e["reaction"]["watchdog_at_s"] == k_trip
    assert np.all(wd[:k_trip] == 0) and np.all(wd[k_trip:] == 1)
    assert np.all(tr["switch_closed"][1: k_last + 1] == 0)  # "open" mode while alive
    assert np.all(tr["switch_closed"][k_trip:] == 1)        # the default state after it
    db = cantools.database.load_file(ROOT / "protocols" / "edt.dbc")
    hk = [db.decode_message(m.arbitration_id, bytes(m.data))
          for m in can.LogReader(str(out / "bus.log")) if m.arbitration_id == 0x110]
    flags = [int(h["WATCHDOG"]) for h in hk]
    assert flags[-1] == 1 and flags.count(1) == 40 - k_trip


def test_plant_stall(tmp_path, bus_config):
    """The plant stopped for 3 s of wall time in an 8x paced run: the stall is the plant's —
    reported with its length, no switch watchdog, every step after it waits for and gets its
    command (no burst), no deadline miss blamed on the flight software."""
    sc = write_scenario(tmp_path, '[control]\nmode = "active"\n[faults]\nplant_stall = "20:3"\n'
                        '[run]\nduration_s = 40\nspeed = 8\n')
    res, s, out, wall = run_loop(tmp_path, bus_config, sc, timeout_s=120 * RT)
    e = entry(s, "plant_stall")
    assert e["passed"], (e["failures"], e["reaction"], e["counts"])
    assert s["watchdog_trips"] == 0 and s["crash"] is None
    stalls = [st for st in s["plant_stalls"]["list"] if st["wall_s"] > 1.0]
    assert len(stalls) == 1 and abs(stalls[0]["t_s"] - e["at_s"]) <= 1.0, s["plant_stalls"]
    # 3 s stop, less at most one receive slice (0.25 s) it fell into; the SIGCONT comes from
    # the supervisor's watcher thread, which a loaded 2-core CI machine may run late (measured
    # +0.11 s at load 15): 0.5 s of slack (or 50 ms times the round-trip slowdown, if more)
    assert 3.0 - 0.3 <= stalls[0]["wall_s"] <= 3.0 + max(0.5, 0.05 * RT), stalls
    tr = np.load(out / "truth.npz")
    assert np.all(tr["cmd_rx_ns"][1:] >= 0)            # every step answered: no burst
    assert np.all(tr["watchdog"] == 0)
    # Paced at 8x: 40 steps take 5 s plus the stall; a burst would have run them faster
    emit_s = (tr["emit_ns"][-1] - tr["emit_ns"][1]) / 1e9
    assert 38 / 8 + 3.0 - 0.5 <= emit_s, emit_s


def test_disk_full(tmp_path, bus_config):
    """The run folder's file system fills up at t = 100 s of a 300 s lock-step run: a warning
    names it, the loop goes on to the last step, the summary lists what was not recorded, the
    run is not ok (exit 4) — and what was written before is kept."""
    if not _can_mount():
        pytest.skip("disk_full needs root (CAP_SYS_ADMIN) to mount a tmpfs on the run folder")
    sc = write_scenario(tmp_path, '[control]\nmode = "active"\n[faults]\ndisk_full = 100\n'
                        '[run]\nduration_s = 300\nspeed = "lockstep"\n')
    res, s, out, wall = run_loop(tmp_path, bus_config, sc, timeout_s=120 * RT)
    assert res.returncode == 4, res.stderr[-3000:]
    e = entry(s, "disk_full")
    assert e["passed"], (e["failures"], e["reaction"], e["counts"])
    assert s["completed"] and not s["ok"] and s["crash"] is None
    assert s["exit_codes"] == {"plant": 0, "fsw": 0}
    lost = s["not_recorded"]
    assert "frames not logged" in lost["bus.log"] and lost["truth.npz"] == "not written"
    assert "warning: bus.log stops" in res.stderr
    # the start of the record survived the full disk, and the summary was written at the end
    frames = list(can.LogReader(str(out / "bus.log")))
    assert len(frames) > 8 * 50 and (out / "config.json").is_file()
    assert json.loads((out / "summary.json").read_text())["not_recorded"] == lost
    assert not (out / ".disk_full.filler").exists()


def _can_mount() -> bool:
    import os
    return os.geteuid() == 0


def _child(ppid: int, marker: bytes) -> int | None:
    """The PID of a child of ``ppid`` whose command line contains ``marker``."""
    from pathlib import Path

    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            ppid_of = int((d / "stat").read_text().rsplit(")", 1)[1].split()[1])
            if ppid_of == ppid and marker in (d / "cmdline").read_bytes():
                return int(d.name)
        except (OSError, ValueError, IndexError):
            continue
    return None


def _bit(sig) -> int:
    return 1 << (int(sig) - 1)


def _signals(pid: int, field: str) -> int:
    """A signal mask of ``/proc/PID/status`` (SigCgt: caught, SigPnd/ShdPnd: pending)."""
    from pathlib import Path

    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith(field + ":"):
                return int(line.split()[1], 16)
    except OSError:
        pass
    return 0


def test_sigint_during_startup_leaves_fsw_stats(tmp_path, bus_config):
    """Ctrl-C while the plant and edt-fsw are still starting (before the handshake): both
    stop, the summary is written, and so is edt-fsw's report (fsw_stats.json, 0 cycles)."""
    sc = write_scenario(tmp_path, '[run]\nduration_s = 600\n')
    out = tmp_path / "run"
    p = start_run(sc, out, bus_config)
    # Deterministic, however fast the children start (the plant is ready ~0.6 s after its
    # start on an idle host and a 600-step lock-step run takes ~1.5 s: a fixed sleep raced
    # it): the plant is held (SIGSTOP) as soon as it is spawned, so no handshake can happen;
    # edt-fsw is held as soon as it catches SIGTERM (its early handler, installed first thing),
    # i.e. in the middle of its start-up; then Ctrl-C, and each child is let go only once the
    # supervisor's signal to it is pending.
    deadline = time.monotonic() + STARTUP_BUDGET_S

    def wait_for(what, get):
        while time.monotonic() < deadline and p.poll() is None:
            got = get()
            if got:
                return got
            time.sleep(0.002)
        raise AssertionError(f"{what}: not within {STARTUP_BUDGET_S:g} s")

    plant = wait_for("the plant spawned", lambda: _child(p.pid, b"bench.commands.plant"))
    os.kill(plant, signal.SIGSTOP)
    fsw = wait_for("edt-fsw spawned", lambda: _child(p.pid, b"firmware_sim"))
    wait_for("edt-fsw's SIGTERM handler", lambda: _signals(fsw, "SigCgt") & _bit(signal.SIGTERM))
    os.kill(fsw, signal.SIGSTOP)
    p.send_signal(signal.SIGINT)
    for pid, sig in ((plant, signal.SIGINT), (fsw, signal.SIGTERM)):
        wait_for(f"the supervisor's {sig.name} to {pid}",
                 lambda: (_signals(pid, "SigPnd") | _signals(pid, "ShdPnd")) & _bit(sig))
        os.kill(pid, signal.SIGCONT)
    s = interrupted_summary(p)
    assert s["interrupted"] and s["steps"] == 0
    stats = json.loads((out / "fsw_stats.json").read_text())
    assert stats["cycles"] == 0 and stats["final"] is True
    assert "stopped_during_startup" in stats
    assert s["exit_codes"]["fsw"] == 0
