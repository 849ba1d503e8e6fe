"""Issue 23: the only surprises of a run are the ones its scenario injected.

The causes found, each with the test that would have caught it:

* the Rerun SDK's lazy work (pyarrow importing pandas, ~300 modules) in the *first batch* of a
  telemetry thread held the GIL 0.5-0.7 s, ~3.4 s of wall time after edt-fsw (or the plant, or
  a restarted edt-fsw) started: :func:`test_first_telemetry_batch_imports_nothing`;
* the warm restart's kernel (``step.coast``) was first compiled by the first *restarted*
  edt-fsw of a run: :func:`test_fsw_warm_up_leaves_nothing_to_compile`;
* the whole story, end to end: :func:`test_demo_like_run_has_no_unplanned_event` (ground link
  on, the recording saved, edt-fsw killed and restarted, paced).

The per-cycle checkpoint's fsync, now in a writer thread: hil_tests/test_nvm.py.
"""
from __future__ import annotations

import json
import socket
import subprocess
import sys
from pathlib import Path

import pytest

from bench.loop.results.unplanned import of_run, unplanned
from demo_story import short_demo
from test_hil_loop import CHILD_ENV, ROOT, STARTUP_BUDGET_S, bus_flags

pytest.importorskip("numba")


def _python(code: str, timeout_s: float = 600.0) -> dict:
    """Run ``code`` in a fresh interpreter (nothing compiled or imported by other tests);
    it prints one JSON object last."""
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         cwd=ROOT, timeout=timeout_s)
    assert res.returncode == 0, res.stderr[-3000:]
    return json.loads(res.stdout.strip().splitlines()[-1])


def test_kernel_watch_sees_a_kernel_compiled_after_the_mark():
    """The invariant's instrument can fail: a signature first made after the mark is listed."""
    rep = _python("""
import json
from firmware_sim import acquisition
from jitcache.watch import KernelWatch
w = KernelWatch().start()
acquisition.wrap_pi(1.0)
w.mark()
acquisition.wrap_pi(1.0)        # the same signature: nothing new
acquisition.in_joint_range(1, 2)  # int64 arguments: a new one
print(json.dumps(w.report()))
""")
    assert rep["marked"] and rep["in_loop"] == {"firmware_sim.acquisition.in_joint_range": 1}


def test_fsw_warm_up_leaves_nothing_to_compile(tmp_path):
    """After edt-fsw's warm_up, a cold start, ground commands (override, mode, thresholds),
    checkpoints and a warm restart from one (a second FlightSoftware, as a restarted edt-fsw)
    compile or load no kernel. On the main before issue 23 the warm restart's ``step.coast``
    was first compiled by the restarted edt-fsw."""
    rep = _python(f"""
import json, math
import numpy as np
from firmware_sim import ekf, model, nvm, process
from firmware_sim.config import FSWConfig
from firmware_sim.cycle import FlightSoftware
from firmware_sim.ground import GroundCommands
from protocols.ground_cmd import BY_ID
from jitcache.watch import KernelWatch
cfg = FSWConfig()
w0 = cfg.omega0_resolved_rad_s
p = model.make_params(w0, cfg.inertia_kg_m2, cfg.d_ed_m, 1000.0, 0.0)
x = np.array([0.05, 0.1, 0.0, 0.0])
rng = np.random.default_rng(1)
sc, tet = [], []                 # the readings, made (with kernels of their own) before the mark
for k in range(170):
    u = 0.7 + w0 * k
    b = 2.5e-5 * np.array([-2 * math.sin(1.13) * math.sin(u), math.sin(1.13) * math.cos(u),
                           -math.cos(1.13)])
    sc.append(tuple(b * 1e9 + rng.normal(0, 50, 3)))
    tet.append(tuple(ekf.rts(x[0], x[1]) @ b * 1e9 + rng.normal(0, 50, 3)))
    x = model.rk4_propagate(x, p, b, 0.005, 200)
w = KernelWatch().start()
process.warm_up(cfg)
w.mark()
path = {str(tmp_path / "nvm.bin")!r}

def fly(fsw, ck, k0, k1, ground=None):
    for k in range(k0, k1):
        if ground is not None and k == k0 + 5:
            for name, value in (("EDT_GND_OVR", 0.0), ("EDT_MODE", 2.0), ("EDT_VT_TH", 0.3),
                                ("EDT_GND_OVR", -1.0), ("EDT_MODE", 1.0)):
                ground.apply({{"PARAM": BY_ID[name].code, "VALUE": value}})
        ck.before_cycle(float(k))
        fsw.cycle(float(k), sc[k], tet[k], 300.0)
        ck.after_cycle(float(k), k)

fsw = FlightSoftware(cfg)
ck = nvm.Checkpointer(path, fsw, fsync=False)
fly(fsw, ck, 0, 120, GroundCommands(fsw))
fsw2 = FlightSoftware(cfg)               # a restarted edt-fsw: warm from the checkpoint
ck2 = nvm.Checkpointer(path, fsw2, fsync=False)
fly(fsw2, ck2, 150, 170)
rep = w.report()
rep["restart"] = ck2.report()["kind"]
rep["phase_before"] = int(fsw.state["phase"][0])
print(json.dumps(rep))
""")
    assert rep["restart"] == "warm", rep           # the late path was taken
    assert rep["in_loop"] == {} and rep["compiled_in_loop"] == [], rep


def test_first_telemetry_batch_imports_nothing(tmp_path):
    """A saving telemetry worker (edt-fsw's) sends its first batch without importing a
    module: before issue 23 that batch imported pandas (pyarrow's lazy import, via the first
    coloured SeriesLines), holding the GIL 0.5-0.7 s inside the loop."""
    rep = _python(f"""
import json, sys, time
import numpy as np
from firmware_sim import rerun_log
from firmware_sim.cycle import CycleResult
tel = rerun_log.start("save:{tmp_path / 'fsw.rrd'}", None)
before = set(sys.modules)
r = CycleResult(True, 1, np.zeros(4), 0.5, 0.1, 1.0, False, 0, False, False, converged=True)
for k in range(50):
    tel.log_cycle(float(k), k, r)
tel.close()                              # sends the batch (the first) and flushes
print(json.dumps({{"logged": tel.worker.logged, "errors": tel.worker.errors,
                  "new": sorted(set(sys.modules) - before)}}))
""")
    assert rep["logged"] == 50 and rep["errors"] == 0, rep
    assert not [m for m in rep["new"] if m.split(".")[0] in ("pandas", "pyarrow", "rerun")], \
        rep["new"]


def test_unplanned_sorts_silences_and_trips():
    """The classifier itself on a hand-made record: a kill's silence and its trip are planned,
    a silence earlier with its trip and a lone trip are not, misses inside the planned
    silence are not counted."""
    import numpy as np

    n = 100
    t = np.arange(n, dtype=float)
    apply_ns = np.full(n, 1000, np.int64)
    apply_ns[10:35] = -1                         # unplanned silence 10..35
    apply_ns[60:95] = -1                         # the kill at 60 s, back at 95 s
    apply_ns[50] = -1                            # one late command
    wd = np.zeros(n, int)
    wd[13:35] = 1
    wd[63:95] = 1
    wd[80:82] = 0                                # a trip inside the planned silence
    wd[45] = 1                                   # a lone trip
    story = {"silences": [{"from_s": 10.0, "to_s": 35.0}, {"from_s": 60.0, "to_s": 95.0}],
             "faults": [{"name": "fsw_crash_restart", "at_s": 60.0, "end_s": 70.0}]}
    truth = {"t_s": t, "watchdog": wd, "cmd_apply_ns": apply_ns,
             "latency_ns": np.full(n, 1_000_000, np.int64)}
    out = unplanned(story, truth, deadline_ms=100.0)
    assert [s["from_s"] for s in out["silences"]] == [10.0]
    assert out["watchdog_trips"] == [13.0, 45.0] and out["planned_trips"] == [63.0, 82.0]
    assert out["deadline_misses"] == 25 + 1 and not out["clean"]


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


#: The demo's story, shortened: edt-fsw killed at 60 s, a new one 10 s later. At 10x the first
#: telemetry batch (3.4 s of wall after a start) fell ~34 s after each start: inside the run
#: for the first edt-fsw and for the restarted one. 10x, not the demo's 60x: the switch
#: watchdog (3 s of sim) is then 300 ms of wall, above this shared host's scheduling noise
#: (~140 ms), below the stall the lazy import made (0.5-0.7 s on a quiet host).
SHORT_DEMO = short_demo("60:10", 240.0, 10)


@pytest.mark.bus
def test_demo_like_run_has_no_unplanned_event(tmp_path, bus_config):
    """Ground link on, the recording saved (as make demo on a host without a display), edt-fsw
    killed and restarted: the story holds the planned silence and nothing else (no other
    silence, no other switch-watchdog trip). Fails on the main before issue 23 (the first
    telemetry batch's stall after each start)."""
    out = tmp_path / "run"
    scenario = tmp_path / "s.toml"
    scenario.write_text(SHORT_DEMO)
    cmd = [sys.executable, "-m", "bench.commands.run", "--scenario", str(scenario), "--json",
           "--rerun", "save", "--mavlink", f"127.0.0.1:{_free_udp_port()}", "--out", str(out),
           *bus_flags(bus_config)]
    res = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT, env=CHILD_ENV,
                         timeout=240 / 10 + 120 + 3 * STARTUP_BUDGET_S)
    summary = json.loads((out / "summary.json").read_text())
    assert summary["completed"], res.stderr[-3000:]
    assert summary["mavlink"].get("gnd_node") is not None, "the ground link was not on"
    found = of_run(out)
    assert len(found["planned_silences"]) == 1, found       # the kill was seen
    assert found["clean"], (found["events"], res.stderr[-2000:])
    fsw = json.loads((out / "fsw_stats.json").read_text())  # the restarted edt-fsw's
    plant = json.loads((out / "plant_stats.json").read_text())
    assert fsw["restart"]["kind"] == "warm"
    assert fsw["jit"]["in_loop"] == {} and plant["jit"]["in_loop"] == {}


def test_demo_repeat_runs_make_demos_scenario(tmp_path):
    """The benchmark's command line is make demo's (bench.demo) with a bus and a MAVLink port
    of its own and the recording saved; --fault-at moves the demo's kill in a copy of the
    scenario; bad input exits 2."""
    from argparse import Namespace

    from bench.loop import scenario as sc
    from bench.perf import demo_repeat

    args = Namespace(mavlink="on", rerun="save", speed=None, duration=600.0, fault_at=200.0)
    path = demo_repeat.scenario_file(tmp_path, args)
    cmd = demo_repeat.demo_command(tmp_path / "run", args, path)
    assert cmd[1:3] == ["-m", "bench.demo"] and cmd[cmd.index("--rerun") + 1] == "save"
    assert cmd[cmd.index("--mavlink") + 1].startswith("127.0.0.1:") and "udp_host" in cmd
    cfg = sc.resolve(str(path), cli={"run.duration_s": 600.0})
    assert [(f["name"], f["at_s"], f["duration_s"]) for f in cfg["faults"]] == \
        [("fsw_crash_restart", 200.0, 30.0)]
    assert str(cfg["run"]["speed"]) == "60" and cfg["control"]["mode"] == "active"  # the rest: demo's
    assert demo_repeat.main(["-n", "0"]) == 2


def test_a_lead_in_before_the_kill_is_not_a_planned_silence_of_its_own():
    """Missed deadlines running into the kill (a loaded host): one silence from 50 s, the kill
    at 60 s. The silence is the kill's; the lead-in's misses and its trip are not planned."""
    import numpy as np

    n = 120
    t = np.arange(n, dtype=float)
    apply_ns = np.full(n, 1000, np.int64)
    apply_ns[50:100] = -1
    wd = np.zeros(n, int)
    wd[53:100] = 1
    truth = {"t_s": t, "watchdog": wd, "cmd_apply_ns": apply_ns}
    kill = [{"name": "fsw_crash_restart", "at_s": 60.0, "end_s": 70.0}]
    out = unplanned({"silences": [{"from_s": 50.0, "to_s": 100.0}], "faults": kill}, truth,
                    deadline_ms=100.0)
    assert out["silences"] == [] and out["watchdog_trips"] == [53.0]
    assert out["deadline_misses"] == 57 - 50          # 50..56: before the kill's slack
    late = [{"name": "fsw_crash_restart", "at_s": 75.0, "end_s": 80.0}]   # 25 s in: no
    out = unplanned({"silences": [{"from_s": 50.0, "to_s": 100.0}], "faults": late}, truth,
                    deadline_ms=100.0)
    assert [s["from_s"] for s in out["silences"]] == [50.0]
