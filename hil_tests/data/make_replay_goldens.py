"""Make the replay golden logs of hil_tests/data/replay/ (issue 20). Run from the repository:

    .venv/bin/python hil_tests/data/make_replay_goldens.py [WORK_DIR]

Two closed-loop runs of ``edt-bench run``, each replayed into ``edt-fsw`` against its own
recorded answers (it must be bit-identical: exit 0), then written as a golden log with
``edt-bench replay RUN --golden G --update-golden``:

``demo_600/``
    The ``demo`` scenario (lock-step), its first 600 s (``--duration 600``): the cold start,
    the estimate converged at ~260 s, the Sec. V law acting.
``ground_restart/``
    400 s from the demo's libration, active law, paced at 10x with a signed MAVLink ground
    station on 127.0.0.1 that sets ``EDT_VT_TH`` 0.2 at ~20 s and overrides the switch open
    (``DO_SET_RELAY`` 0) at ~40 s; ``fsw_crash_restart`` kills edt-fsw at 150 s (before the estimate
    converged, ~260 s) and starts a new one 20 s later (it resumes from the checkpoint; the GND node
    sends it the ground's values again).

Both runs are on a bus of the script's own (a random host-only group and port).

Each folder gets ``golden.log.gz`` and the run's ``fsw.toml`` (the ``[fsw]`` table the run's
edt-fsw flew, which a replay of the golden log flies too).
"""
from __future__ import annotations

import json
import os
import random
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
DATA = ROOT / "hil_tests" / "data" / "replay"
ENV = dict(os.environ, EDT_STARTUP_TIMEOUT_S="300")
sys.path.insert(0, str(ROOT / "hil_tests"))
from demo_story import short_demo  # noqa: E402  (hil_tests/demo_story.py)

#: The demo's story in 400 s at 10x, edt-fsw killed at 150 s and a new one 20 s later.
GROUND_SCENARIO = short_demo("150:20", 400.0, 10)
#: A bus of the script's own (never the bench's default group: another run there is foreign
#: frames in this one's log).
BUS = ["-i", "udp_host", "-c", f"239.255.{random.randint(100, 250)}.{random.randint(1, 254)}",
       "--bus-kwargs", f"port={random.randint(40000, 59999)}"]


def bench(*argv, check=True, **kw) -> subprocess.CompletedProcess:
    r = subprocess.run([sys.executable, "-m", "bench.cli", *map(str, argv)], cwd=ROOT,
                       env=ENV, text=True, capture_output=True, **kw)
    if check and r.returncode not in (0,):
        sys.exit(f"{' '.join(map(str, argv))}: exit {r.returncode}\n{r.stderr[-3000:]}")
    return r


def golden(run: Path, name: str, *extra) -> None:
    """Replay the run against its own answers (must be exit 0), then write the golden log."""
    r = bench("replay", run, *extra, "--json")
    report = json.loads(r.stdout)
    print(f"{name}: replay vs recorded: ok={report['ok']} identical={report['identical']} "
          f"steps={report['steps']} outages={report['outages']}")
    out = DATA / name
    out.mkdir(parents=True, exist_ok=True)
    shutil.copyfile(run / "fsw.toml", out / "fsw.toml")
    g = out / "golden.log.gz"
    r = bench("replay", run, *extra, "--golden", g, "--update-golden")
    print(r.stdout.splitlines()[-1])
    print(f"{g}: {g.stat().st_size} bytes")


def ground_run(work: Path) -> Path:
    os.environ["MAVLINK20"] = "1"
    from pymavlink import mavutil

    from protocols.secoc import new_key, write_key_file

    key = new_key()
    write_key_file(work / "mav.key", key)
    (work / "ground.toml").write_text(GROUND_SCENARIO)
    gcs = mavutil.mavlink_connection("udpin:127.0.0.1:0", source_system=255, dialect="common")
    run = work / "ground"
    proc = subprocess.Popen(
        [sys.executable, "-m", "bench.cli", "run", "--scenario", work / "ground.toml", "--out",
         run, "--json", "--rerun", "off", "--mavlink", f"127.0.0.1:{gcs.port.getsockname()[1]}",
         "--mavlink-key", work / "mav.key", *BUS], cwd=ROOT, env=ENV, text=True,
        stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    M = mavutil.mavlink
    try:
        gcs.setup_signing(key, sign_outgoing=True)
        for t_s, send in ((20, lambda: gcs.mav.param_set_send(
                               1, 1, b"EDT_VT_TH", 0.2, M.MAV_PARAM_TYPE_REAL32)),
                          (40, lambda: gcs.mav.command_long_send(
                               1, 1, M.MAV_CMD_DO_SET_RELAY, 0, 0, 0, 0, 0, 0, 0, 0))):
            deadline = time.monotonic() + 600
            while time.monotonic() < deadline:
                m = gcs.recv_match(type="NAMED_VALUE_FLOAT", blocking=True, timeout=0.5)
                if m is not None and m.name == "sim_t_s" and m.value >= t_s:
                    break
            send()
        out, err = proc.communicate(timeout=900)
    finally:
        if proc.poll() is None:
            proc.kill()
        gcs.close()
    if proc.returncode not in (0, 4):     # 4: a fault's own bound, not this script's subject
        sys.exit(f"ground run: exit {proc.returncode}\n{err[-3000:]}")
    summary = json.loads(out)
    print(f"ground run: applied {summary['mavlink']['applied']} ground commands, "
          f"faults {[f['name'] for f in summary['faults']]}")
    return run


def main() -> int:
    work = Path(sys.argv[1]) if len(sys.argv) > 1 else Path(tempfile.mkdtemp())
    work.mkdir(parents=True, exist_ok=True)
    sys.path.insert(0, str(ROOT))
    demo = work / "demo"
    if not (demo / "summary.json").is_file():
        bench("run", "--scenario", "demo", "--speed", "lockstep", "--rerun", "off",
              "--mavlink", "off", "--out", demo, "--json", *BUS, timeout=1800)
    golden(demo, "demo_600", "--duration", "600")
    ground = work / "ground"
    golden(ground if (ground / "summary.json").is_file() else ground_run(work),
           "ground_restart")
    return 0


if __name__ == "__main__":
    sys.exit(main())
