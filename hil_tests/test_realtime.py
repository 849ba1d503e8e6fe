"""``run.rt_priority`` (``edt-bench run --rt-priority N``, bench.loop.realtime): the plant's
loop thread and the flight software under SCHED_FIFO N, refused with ``error:`` and exit 2
where the process may not, before the run folder is made."""
from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from bench.errors import BenchError
from bench.loop import realtime
from hil_tests.conftest import bus_config_to_cli
from hil_tests.fsw_c_build import BINARY, build

ROOT = Path(__file__).resolve().parents[1]
C_CMD = f"{BINARY} -i {{interface}} -c {{channel}} --bus-kwargs port={{port}} --key-file {{key_file}}"


def _run(args, prefix=()) -> subprocess.CompletedProcess:
    return subprocess.run([*prefix, sys.executable, "-m", "bench.commands.run", *args],
                          cwd=ROOT, capture_output=True, text=True, timeout=120)


def test_a_priority_out_of_range_is_refused(tmp_path):
    r = _run(["--rt-priority", "99", "--duration", "5", "--out", str(tmp_path / "run")])
    assert r.returncode == 2 and "error:" in r.stderr and "0..98" in r.stderr, r.stderr
    assert not (tmp_path / "run").exists()


def test_a_process_without_the_right_is_refused_before_anything_is_made(tmp_path):
    """Without root's CAP_SYS_NICE (dropped from the bounding set by util-linux's setpriv) and
    with RLIMIT_RTPRIO 0, SCHED_FIFO is refused: exit 2, the reason and the way out named."""
    if shutil.which("prlimit") is None:
        pytest.skip("no prlimit (util-linux) to set RLIMIT_RTPRIO 0 with")
    prefix = []
    if os.geteuid() == 0:
        if shutil.which("setpriv") is None:
            pytest.skip("root, and no setpriv to drop CAP_SYS_NICE with")
        prefix = ["setpriv", "--bounding-set=-sys_nice", "--inh-caps=-sys_nice"]
    r = subprocess.run([*prefix, "prlimit", "--rtprio=0", sys.executable, "-m",
                        "bench.commands.run", "--rt-priority", "10", "--duration", "5",
                        "--out", str(tmp_path / "run")],
                       cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert r.returncode == 2, (r.returncode, r.stderr)
    assert "error:" in r.stderr and "CAP_SYS_NICE" in r.stderr and "SCHED_FIFO" in r.stderr
    assert not (tmp_path / "run").exists()


def test_check_passes_priority_0_anywhere_and_names_the_priority():
    realtime.check(0)
    try:
        realtime.check(10)
    except BenchError as exc:
        assert "10" in str(exc) and "CAP_SYS_NICE" in str(exc)
    assert realtime.describe().startswith("SCHED_")    # this thread: unchanged by the probe
    assert realtime.describe() == "SCHED_OTHER"


@pytest.mark.bus
def test_the_plant_loop_and_the_flight_software_run_under_sched_fifo(tmp_path, bus_config):
    """A paced run of edt-fsw-c with --rt-priority 10: the summary says both ran under
    SCHED_FIFO 10, and the run is ok; the same run without it, under SCHED_OTHER."""
    try:
        realtime.check(10)
    except BenchError as exc:
        pytest.skip(str(exc))
    build("fsw-c")
    runs = {}
    for name, extra in (("rt", ["--rt-priority", "10"]), ("normal", [])):
        out = tmp_path / name
        r = _run(["--speed", "10", "--duration", "20", "--rerun", "off", "--mavlink", "off",
                  "--json", "--out", str(out), "--fsw", C_CMD, *extra,
                  *bus_config_to_cli(bus_config)])
        assert r.returncode == 0, r.stderr[-2000:]
        runs[name] = json.loads(r.stdout)
    assert runs["rt"]["scheduler"] == {"rt_priority": 10, "plant_loop": "SCHED_FIFO 10",
                                       "fsw": "SCHED_FIFO 10"}
    assert runs["normal"]["scheduler"] == {"rt_priority": 0, "plant_loop": "SCHED_OTHER",
                                           "fsw": "SCHED_OTHER"}
    assert runs["rt"]["ok"] and runs["rt"]["steps"] == 20
