"""Two processes on a real bus: one streams TAM frames accelerated, the other decodes them.

Runs once per bus through the ``bus_config`` fixture (EDT_TEST_BUS=udp_host on the host,
socketcan in the vcan micro-VM). On a quiet bus no frame may be lost and the counters must be
continuous.
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
import threading
import time

import can
import pytest

import wallclock

from bench.commands.stream_demo import synthetic_field_nt
from protocols.codec import Codec

pytestmark = pytest.mark.bus

N_CYCLES = 200
RATE_HZ = 100.0
# The budget is for start-up, not for the stream (2 s at 100 Hz), times the vcan stage's measured
# start-up slowdown (wallclock.py).
BUDGET_S = wallclock.budget_s(90.0, "startup")


def run_demo(bus_args: list[str], *extra: str) -> tuple[int, dict, str]:
    # The command's own entry point: `edt-bench` would also import every other command.
    cmd = [sys.executable, "-m", "bench.commands.stream_demo", "--json",
           "--startup-timeout", str(BUDGET_S / 2), *extra, *bus_args]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=BUDGET_S)
    return proc.returncode, json.loads(proc.stdout), proc.stderr


def test_stream_demo_loses_nothing_and_counters_are_continuous(bus_cli_args):
    rc, out, err = run_demo(bus_cli_args, "--rate", str(RATE_HZ), "--count", str(N_CYCLES))
    assert out["sent"] == {"TAM_SC": N_CYCLES, "TAM_TETHER": N_CYCLES}, err
    assert out["received"] == out["sent"], err
    assert out["rejected"] == 0 and out["value_mismatches"] == 0, err
    assert out["counter_continuous"] and out["counter"]["gaps"]["TAM_SC"] == 0
    assert out["ok"] and rc == 0, err
    assert "SYNTHETIC" in out["what"]
    # Both processes read one host clock; the latency is real and far below a cycle
    # (measured ~0.5 ms on udp_host; the bound only guards against nonsense).
    assert 0 <= out["latency_ms"]["p50"] < 1000.0 / RATE_HZ * 10


def test_dead_decoder_is_reported_not_hung(bus_cli_args):
    t0 = time.monotonic()
    rc, out, err = run_demo(bus_cli_args, "--rate", str(RATE_HZ), "--count", str(N_CYCLES),
                            "--decoder-exit-after", "10")
    assert rc == 1 and not out["ok"]
    assert "decoder process" in out["error"] and "exited with code 3" in out["error"]
    assert "error: " in err
    assert out["sent"]["TAM_SC"] < N_CYCLES                # it stopped sending
    assert time.monotonic() - t0 < BUDGET_S                # and did not hang


def test_second_process_decodes_what_this_one_streams(bus_config):
    """This test process is the sender; ``protocols.listen`` is the decoder."""
    cmd = [sys.executable, "-m", "protocols.listen", "--bus-json", json.dumps(bus_config),
           "--until-stdin-closes", "--drain-s", "2",
           f"--expect=TAM_SC={N_CYCLES}", f"--expect=TAM_TETHER={N_CYCLES}"]
    proc = subprocess.Popen(cmd, stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    watchdog = threading.Timer(BUDGET_S, proc.kill)  # a hung decoder fails, never hangs
    watchdog.start()
    try:
        ready = json.loads(proc.stdout.readline() or "{}")
        assert ready.get("event") == "ready", proc.stderr.read()
        bus = can.Bus(**bus_config)
        codec = Codec()
        sent = []
        try:
            t0 = time.monotonic()
            for cycle in range(N_CYCLES):
                while time.monotonic() < t0 + cycle / RATE_HZ:
                    time.sleep(0.0005)
                sc, tet = synthetic_field_nt(cycle)
                for name, b in (("TAM_SC", sc), ("TAM_TETHER", tet)):
                    bus.send(codec.encode(name, BX=b[0], BY=b[1], BZ=b[2], STATUS=0))
                    sent.append((name, b))
        finally:
            bus.shutdown()
        out, err = proc.communicate(timeout=BUDGET_S)
    finally:
        watchdog.cancel()
        if proc.poll() is None:
            proc.kill()
    events = [json.loads(line) for line in out.splitlines()]
    frames = [e for e in events if e["event"] == "frame"]
    summary = [e for e in events if e["event"] == "summary"][-1]["stats"]
    assert len(frames) == len(sent) == 2 * N_CYCLES, err
    for name in ("TAM_SC", "TAM_TETHER"):
        got = [f for f in frames if f["name"] == name]
        assert [f["counter"] for f in got] == [i % 16 for i in range(N_CYCLES)]
        want = [b for n, b in sent if n == name]
        for f, b in zip(got, want):
            # Decoded within half the 2 nT LSB of what was sent (round-to-nearest).
            assert all(abs(f["signals"][k] - v) <= 1.0 + 1e-9
                       for k, v in zip(("BX", "BY", "BZ"), b))
    assert summary["rejected_total"] == 0
    assert summary["counter"]["lost_frames"]["TAM_SC"] == 0
