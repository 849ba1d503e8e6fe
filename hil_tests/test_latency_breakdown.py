"""``python -m bench.perf.latency_breakdown``: a paced run's latency cut into its segments, on
a synthetic run folder whose times are known (hil_tests/replay_logs.py's bus.log: one frame
every 0.1 ms, TAM_SC first, SIM_TIME's PDU then the command; a truth.npz made to match)."""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from bench.perf.latency_breakdown import breakdown
from hil_tests.replay_logs import bench_log

ROOT = Path(__file__).resolve().parents[1]
STEPS = 8
SILENT = (3,)                 # no answer: left out


def _run_folder(tmp_path: Path) -> Path:
    bench_log(tmp_path / "bus.log", STEPS, silent=SILENT)
    emit = 5_000_000_000 + np.arange(STEPS, dtype=np.int64) * 50_000_000
    rx = emit + 1_500_000 + np.arange(STEPS) * 10_000        # read 1.5 ms (+10 us a step)
    apply = rx + 200_000
    rx[list(SILENT)] = -1
    apply[list(SILENT)] = -1
    np.savez(tmp_path / "truth.npz", emit_ns=emit, cmd_rx_ns=rx, cmd_apply_ns=apply)
    return tmp_path


def test_each_segment_is_its_closed_form(tmp_path):
    b = breakdown(_run_folder(tmp_path))
    expect_steps = [k for k in range(1, STEPS) if k not in SILENT]
    assert b["steps"] == expect_steps and b["left_out"] == len(SILENT)
    s = {name: np.asarray(v) for name, v in b["segments"].items()}
    # TAM_SC at t0, its PDU, TAM_TETHER, PDU, EDT_HK, PDU, SIM_TIME at t0 + 0.6 ms
    assert s["plant sends"] == pytest.approx(0.6, abs=2e-3)
    # SIM_TIME, its PDU, then the command: 0.2 ms
    assert s["flight software"] == pytest.approx(0.2, abs=2e-3)
    reads = 1.5 + np.asarray(expect_steps) * 0.01
    assert s["plant wakes"] == pytest.approx(reads - 0.8, abs=2e-3)
    assert s["plant takes"] == pytest.approx(0.2, abs=1e-9)
    assert s["total"] == pytest.approx(reads + 0.2, abs=1e-9)
    assert s["total"] == pytest.approx(s["plant sends"] + s["flight software"]
                                       + s["plant wakes"] + s["plant takes"], abs=1e-9)


def test_the_command_prints_the_table_and_refuses_what_is_not_a_run(tmp_path):
    run = tmp_path / "run"
    run.mkdir()
    _run_folder(run)
    r = subprocess.run([sys.executable, "-m", "bench.perf.latency_breakdown", str(run),
                        "--json", "--worst", "2"], cwd=ROOT, capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    rep = json.loads(r.stdout)
    assert rep["segments_ms"]["total"]["n"] == STEPS - 1 - len(SILENT)
    assert [w["step"] for w in rep["worst"]] == [7, 6]        # the read grows with k
    r = subprocess.run([sys.executable, "-m", "bench.perf.latency_breakdown", str(tmp_path)],
                       cwd=ROOT, capture_output=True, text=True)
    assert r.returncode == 2 and r.stderr.startswith("error:") and "bus.log" in r.stderr
