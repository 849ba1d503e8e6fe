"""Benchmark: the MAVLink ground link of a real run, seen from a pymavlink ground station.

Starts ``edt-bench run`` (passive, constant ionosphere, ``--speed`` as given) on a host-only
udp_host bus of its own, with its ground link pointed at a signed pymavlink station on
127.0.0.1, and prints:

* the heartbeat period [s of wall time] (min / median / max over the run);
* for ``--toggles`` DO_SET_RELAY commands (relay 0 alternately open and closed): the wall time
  to COMMAND_ACK IN_PROGRESS (the GND_CMD frame on the bus), to the final COMMAND_ACK
  (ACCEPTED once edt-fsw's FSW_PARAMS showed the override) and to the telemetry's
  RELAY_STATUS showing the new state [ms], and, from the recording, the steps from each
  GND_CMD to the first EDT_HK of the new state;
* the host's load (``uptime``) in the same run, since the figures follow it.

Example::

    python -m bench.perf.ground_link --speed 10 --toggles 10
"""
from __future__ import annotations

import argparse
import json
import os
import random
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def _stats(values: list[float], fmt: str = "{:.3f}") -> str:
    if not values:
        return "n/a"
    return (f"min {fmt.format(min(values))} median {fmt.format(statistics.median(values))} "
            f"max {fmt.format(max(values))} (n {len(values)})")


def _steps_to_state(out: Path) -> list[int]:
    """Per GND_CMD override in bus.log: steps from the step on the bus when it came (the
    last SIM_TIME before it) to the first EDT_HK with the commanded state."""
    import can

    from protocols.codec import Codec
    codec, last, pending, steps = Codec(), -1, None, []
    for msg in can.LogReader(str(out / "bus.log")):
        f = codec.decode(msg)
        if f.name == "SIM_TIME":
            last = f.signals["SIM_TIME_MS"] // 1000
        elif f.name == "GND_CMD" and f.signals["PARAM"] == 0:
            pending = (last, int(f.signals["VALUE"]))   # the step on the bus when it came
        elif f.name == "EDT_HK" and pending and f.signals["SWITCH_STATE"] == pending[1]:
            steps.append(last + 1 - pending[0])
            pending = None
    return steps


def _station(gcs, key: bytes, toggles: int, mavlink) -> dict:
    m = mavlink
    if gcs.recv_match(type="HEARTBEAT", blocking=True, timeout=120) is None:
        raise SystemExit("error: no heartbeat from the bench within 120 s")
    gcs.setup_signing(key, sign_outgoing=True)
    ack_ms, relayed_ms, seen_ms, results, beats = [], [], [], [], [time.monotonic()]
    while True:       # the loop steps (the first steps wait for edt-fsw's start-up)
        msg = gcs.recv_match(blocking=True, timeout=120)
        if msg is None:
            raise SystemExit("error: the bench sent no telemetry within 120 s")
        if msg.get_type() == "HEARTBEAT":
            beats.append(time.monotonic())
        if msg.get_type() == "NAMED_VALUE_FLOAT" and msg.name == "sim_t_s" and msg.value >= 2:
            break
    for i in range(toggles):
        state = i % 2            # open, closed, open, ...
        t0 = time.monotonic()
        gcs.mav.command_long_send(1, 1, m.MAV_CMD_DO_SET_RELAY, 0, 0, state, 0, 0, 0, 0, 0)
        acked = False
        deadline = t0 + 10.0
        while time.monotonic() < deadline:
            msg = gcs.recv_match(blocking=True, timeout=0.1)
            if msg is None:
                continue
            kind = msg.get_type()
            if kind == "HEARTBEAT":
                beats.append(time.monotonic())
            elif kind == "COMMAND_ACK" and msg.result == m.MAV_RESULT_IN_PROGRESS:
                relayed_ms.append(1e3 * (time.monotonic() - t0))
            elif kind == "COMMAND_ACK" and not acked:
                acked = True
                ack_ms.append(1e3 * (time.monotonic() - t0))
                results.append(msg.result)
            elif kind == "RELAY_STATUS" and acked and msg.on == state:
                seen_ms.append(1e3 * (time.monotonic() - t0))
                break
    return {"ack_ms": ack_ms, "relayed_ms": relayed_ms, "seen_ms": seen_ms, "beats": beats,
            "accepted": sum(r == m.MAV_RESULT_ACCEPTED for r in results)}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bench.perf.ground_link",
                                 description=__doc__.split("\n\n")[0])
    ap.add_argument("--speed", default="10", help="edt-bench run --speed (default 10)")
    ap.add_argument("--toggles", type=int, default=10, help="DO_SET_RELAY commands (default 10)")
    args = ap.parse_args(argv)
    os.environ["MAVLINK20"] = "1"
    from pymavlink import mavutil

    from protocols.secoc import new_key, write_key_file
    mavutil.set_dialect("common")
    tmp = Path(tempfile.mkdtemp(prefix="edt-ground-link-"))
    key = new_key()
    write_key_file(tmp / "mav.key", key)
    gcs = mavutil.mavlink_connection("udpin:127.0.0.1:0", source_system=255, dialect="common")
    group = f"239.255.{random.randint(0, 255)}.{random.randint(1, 254)}"
    duration_s = 3600 if args.speed == "lockstep" else 1e6
    run = subprocess.Popen(
        [sys.executable, "-m", "bench.commands.run", "--speed", args.speed, "--duration",
         f"{duration_s:g}", "--rerun", "off", "--json", "--out", str(tmp / "run"),
         "-i", "udp_host", "-c", group, "--bus-kwargs", f"port={random.randint(40000, 59999)}",
         "--mavlink", f"127.0.0.1:{gcs.port.getsockname()[1]}", "--mavlink-key",
         str(tmp / "mav.key")], cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL,
        text=True)
    try:
        res = _station(gcs, key, args.toggles, mavutil.mavlink)
    finally:
        run.send_signal(2)
        stdout, _ = run.communicate(timeout=120)
    load = subprocess.run(["uptime"], capture_output=True, text=True).stdout.strip()
    mav = json.loads(stdout).get("mavlink", {})
    beats = res["beats"][1:]
    periods = [b - a for a, b in zip(beats, beats[1:])]
    print(f"speed {args.speed}; {load}")
    print(f"heartbeat period s     {_stats(periods)}")
    print(f"command -> ACK IN_PROGRESS (relayed) ms {_stats(res['relayed_ms'], '{:.0f}')}")
    print(f"command -> final COMMAND_ACK (applied) ms {_stats(res['ack_ms'], '{:.0f}')}; "
          f"{res['accepted']} of {len(res['ack_ms'])} ACCEPTED")
    print(f"command -> RELAY_STATUS ms {_stats(res['seen_ms'], '{:.0f}')}")
    print(f"GND_CMD -> EDT_HK steps    {_stats(_steps_to_state(tmp / 'run'), '{:.0f}')}")
    print(f"summary mavlink: sent {mav.get('sent')} received {mav.get('received')} accepted "
          f"{mav.get('accepted')} applied {mav.get('applied')} rejected "
          f"{mav.get('rejected', {}).get('total')}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
