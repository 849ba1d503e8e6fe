"""Stream TAM_SC and TAM_TETHER frames of a SYNTHETIC rotating field to a second process.

The plant-less frame stream: this process encodes the two magnetometer frames of the flight
protocol (protocols/edt.dbc) once per cycle and sends them on the bench bus; a second process
(``python -m protocols.listen``, started here) decodes them with the receive path of the
flight software (CRC, counter and range checks). Per frame it prints what was sent, received
and rejected and whether the rolling counters stayed continuous; at the end a summary with
the loss, the rejects and the host-side latency (both processes read the same clock).

The field is NOT the plant: a 30 000 nT vector turning once per 60 cycles, the tether TAM
seeing it rotated by 20 degrees about z. Its only job is to exercise the bus and the codec.

examples:
  edt-bench stream-demo                          10 cycles at 1 Hz (the flight rate)
  edt-bench stream-demo --rate 100 --count 200   accelerated, 400 frames
  edt-bench stream-demo --json -i udp_multicast  one JSON object on stdout
"""
from __future__ import annotations

import argparse
import json
import math
import queue
import subprocess
import sys
import threading
import time
from collections import deque

from bench.errors import BenchError

HELP = "plant-less TAM frame stream (synthetic field) decoded by a second process"

FRAMES = ("TAM_SC", "TAM_TETHER")
FIELD_NT = 30000.0          # |B| of the synthetic field [nT]
PERIOD_CYCLES = 60.0        # one turn per 60 cycles
TETHER_TILT_RAD = math.radians(20.0)
LSB_NT = 2.0                # TAM_* BX/BY/BZ scale in edt.dbc


def synthetic_field_nt(cycle: int) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
    """The synthetic field (spacecraft TAM, tether TAM) in nT at cycle ``cycle``. Not physics."""
    phase = 2.0 * math.pi * cycle / PERIOD_CYCLES
    sc = (FIELD_NT * math.cos(phase), FIELD_NT * math.sin(phase),
          0.3 * FIELD_NT * math.sin(phase / 3.0))
    c, s = math.cos(TETHER_TILT_RAD), math.sin(TETHER_TILT_RAD)
    tet = (c * sc[0] - s * sc[1], s * sc[0] + c * sc[1], sc[2])
    return sc, tet


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from protocols.bus import add_bus_arguments

    parser.add_argument("--rate", type=float, default=1.0, metavar="HZ",
                        help="cycles per second; each cycle sends TAM_SC and TAM_TETHER "
                        "(default 1 Hz, the flight rate; e.g. 100 to accelerate)")
    parser.add_argument("--count", type=int, default=10, metavar="N",
                        help="number of cycles, i.e. N frames of each kind (default 10)")
    parser.add_argument("--json", action="store_true",
                        help="print one JSON summary object on stdout (progress on stderr)")
    parser.add_argument("--startup-timeout", type=float, default=30.0, metavar="S",
                        help="how long to wait for the decoder process to open the bus "
                        "[s] (default 30; the vcan micro-VM is slow)")
    parser.add_argument("--decoder-exit-after", type=int, default=0, help=argparse.SUPPRESS)
    add_bus_arguments(parser)


class InFlight:
    """Sent frames not yet seen by the decoder, per frame name, in sending order.

    The bus keeps the order of one ID's frames, so a received frame belongs to the oldest
    unmatched send with its counter, and the sends before it were lost. This holds however far
    the decoder lags, even beyond a counter wrap (16 frames), where a lookup by counter alone
    would pair a frame with a newer send.
    """

    def __init__(self, names) -> None:
        self._q: dict[str, deque] = {n: deque() for n in names}

    def sent(self, name: str, counter: int, t_s: float, values) -> None:
        self._q[name].append((counter, t_s, values))

    def unsend(self, name: str) -> None:
        """Forget the last send (it failed)."""
        self._q[name].pop()

    def match(self, name: str, counter: int):
        """(send time, values) of the received frame, or (None, None) if none matches."""
        q = self._q[name]
        while q and q[0][0] != counter:
            q.popleft()
        return q.popleft()[1:] if q else (None, None)


class _Decoder:
    """The decoding peer process and the threads reading its output."""

    def __init__(self, config: dict, count: int, drain_s: float, exit_after: int) -> None:
        cmd = [sys.executable, "-m", "protocols.listen", "--bus-json", json.dumps(config),
               "--until-stdin-closes", "--drain-s", f"{drain_s:.3f}"]
        cmd += [f"--expect={name}={count}" for name in FRAMES]
        if exit_after:
            cmd += ["--exit-after", str(exit_after)]
        self.proc = subprocess.Popen(cmd, stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                     stderr=subprocess.PIPE, text=True, bufsize=1)
        self.events: queue.Queue = queue.Queue()
        self.stderr_tail: deque[str] = deque(maxlen=8)
        threading.Thread(target=self._read_stdout, daemon=True).start()
        threading.Thread(target=self._read_stderr, daemon=True).start()

    def _read_stdout(self) -> None:
        for line in self.proc.stdout:
            try:
                self.events.put(json.loads(line))
            except json.JSONDecodeError:
                self.stderr_tail.append(line.rstrip())
        self.events.put({"event": "eof"})

    def _read_stderr(self) -> None:
        for line in self.proc.stderr:
            self.stderr_tail.append(line.rstrip())

    def died(self) -> str | None:
        """None while alive; else a one-line account of its death."""
        code = self.proc.poll()
        if code is None:
            return None
        tail = " | ".join(self.stderr_tail) or "no output on stderr"
        return f"decoder process (pid {self.proc.pid}) exited with code {code} ({tail})"

    def close_input(self) -> None:
        try:
            self.proc.stdin.close()
        except OSError:
            pass

    def stop(self) -> None:
        self.close_input()
        try:
            self.proc.wait(timeout=5)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()


def run(args: argparse.Namespace) -> int:
    from protocols.bus import BusOpenError, open_bus, resolve_bus_config
    from protocols.codec import Codec

    if not args.rate > 0 or not math.isfinite(args.rate):
        raise BenchError(f"--rate must be a positive number of cycles per second (got {args.rate})")
    if args.count < 1:
        raise BenchError(f"--count must be at least 1 (got {args.count})")
    out = sys.stderr if args.json else sys.stdout

    def say(text: str) -> None:
        print(text, file=out, flush=True)

    try:
        config, why = resolve_bus_config(args)
    except BusOpenError as exc:
        raise BenchError(str(exc)) from None
    if config["interface"] == "virtual":
        raise BenchError("the virtual interface cannot reach a second process; use "
                         "-i udp_multicast or -i socketcan (vcan0)")
    try:
        json.dumps(config)
    except TypeError:
        raise BenchError("this bus configuration cannot be handed to the decoder process; "
                         "use plain -i/-c/--bus-kwargs options") from None
    say(f"stream-demo: {why}")
    say("stream-demo: SYNTHETIC rotating field (not the plant): "
        f"{FIELD_NT:.0f} nT, one turn per {PERIOD_CYCLES:.0f} cycles")
    try:
        bus, _ = open_bus(config)
    except BusOpenError as exc:
        raise BenchError(str(exc)) from None
    period_s = 1.0 / args.rate
    decoder = _Decoder(config, args.count, drain_s=max(1.0, 3.0 * period_s),
                       exit_after=args.decoder_exit_after)
    codec = Codec()
    sent = dict.fromkeys(FRAMES, 0)
    received = dict.fromkeys(FRAMES, 0)
    send_errors = 0
    in_flight = InFlight(FRAMES)
    latencies_ms: list[float] = []
    mismatches = 0
    rejects: list[str] = []
    counters_seen: dict[str, list[int]] = {n: [] for n in FRAMES}
    summary: dict | None = None
    error: str | None = None

    def handle(ev: dict) -> None:
        nonlocal mismatches, summary
        kind = ev.get("event")
        if kind == "frame" and ev.get("name") in received:
            name, ctr = ev["name"], ev["counter"]
            received[name] += 1
            counters_seen[name].append(ctr)
            t_sent, values = in_flight.match(name, ctr)
            lat = ""
            if t_sent is not None:
                latencies_ms.append((ev["t_rx_s"] - t_sent) * 1e3)
                lat = f"  latency {latencies_ms[-1]:6.2f} ms"
                got = tuple(ev["signals"][k] for k in ("BX", "BY", "BZ"))
                # The codec rounds to the 2 nT LSB: decoded is within 1 nT of what was sent.
                if any(abs(g - v) > LSB_NT / 2 + 1e-9 for g, v in zip(got, values)):
                    mismatches += 1
            seq = counters_seen[name]
            cont = "ok" if len(seq) < 2 or (seq[-1] - seq[-2]) % 16 == 1 else "GAP"
            say(f"  {name:<10} ctr {ctr:2d}  sent {sent[name]:4d}  received "
                f"{received[name]:4d}  rejected {len(rejects):3d}  counter {cont}{lat}")
        elif kind == "reject":
            rejects.append(ev.get("line", "?"))
            say(f"  reject: {rejects[-1]}")
        elif kind == "summary":
            summary = ev.get("stats")

    t_start = time.monotonic()
    try:
        deadline = time.monotonic() + args.startup_timeout
        while True:
            try:
                ev = decoder.events.get(timeout=0.1)
            except queue.Empty:
                ev = None
            if ev and ev.get("event") == "ready":
                say(f"stream-demo: decoder ready (pid {decoder.proc.pid})")
                break
            if decoder.died() or (ev and ev.get("event") == "eof"):
                time.sleep(0.2)  # let stderr drain into the tail
                raise BenchError(f"{decoder.died() or 'decoder closed its output'} before it "
                                 "opened the bus")
            if time.monotonic() > deadline:
                raise BenchError(f"decoder process did not open the bus within "
                                 f"{args.startup_timeout:g} s (see --startup-timeout)")
        t0 = time.monotonic()
        for cycle in range(args.count):
            target = t0 + cycle * period_s
            while True:
                dead = decoder.died()
                if dead:
                    raise _PeerDied(dead)
                try:
                    handle(decoder.events.get(timeout=max(0.0, min(0.05, target - time.monotonic()))))
                except queue.Empty:
                    pass
                if time.monotonic() >= target:
                    break
            sc, tet = synthetic_field_nt(cycle)
            for name, b in zip(FRAMES, (sc, tet)):
                counter = codec.next_counter(name)
                msg = codec.encode(name, BX=b[0], BY=b[1], BZ=b[2], STATUS="VALID")
                try:
                    in_flight.sent(name, counter, time.time(), b)
                    bus.send(msg)
                    sent[name] += 1
                except Exception as exc:  # noqa: BLE001 - a full buffer must not end the demo
                    in_flight.unsend(name)
                    send_errors += 1
                    say(f"  send {name} failed: {exc}")
        decoder.close_input()
        end = time.monotonic() + max(5.0, 5 * period_s)
        while summary is None and time.monotonic() < end:
            try:
                ev = decoder.events.get(timeout=0.1)
            except queue.Empty:
                if decoder.died() and decoder.events.empty():
                    break
                continue
            if ev.get("event") == "eof":
                break
            handle(ev)
        if summary is None:
            error = decoder.died() or "decoder gave no summary"
            error = f"{error}: no summary from the decoder"
    except _PeerDied as exc:
        error = (f"the {exc} while streaming (after {sum(received.values())} frames "
                 f"received); sending stopped")
    finally:
        decoder.stop()
        bus.shutdown()

    lost = {n: sent[n] - received[n] for n in FRAMES}
    counter = (summary or {}).get("counter", {})
    continuous = bool(summary) and all(
        counter.get("gaps", {}).get(n, 1) == 0 for n in FRAMES) and \
        counter.get("repeats", 1) == 0 and counter.get("jumps", 1) == 0
    lat_sorted = sorted(latencies_ms)
    result = {
        "what": "plant-less TAM frame stream; SYNTHETIC rotating field, not the plant",
        "bus": why,
        "interface": config["interface"],
        "channel": config.get("channel"),
        "rate_hz": args.rate,
        "count": args.count,
        "sent": sent,
        "received": received,
        "lost": lost,
        "send_errors": send_errors,
        "rejected": len(rejects),
        "rejects": (summary or {}).get("rejects", {}),
        "value_mismatches": mismatches,
        "counter_continuous": continuous,
        "counter": counter,
        "latency_ms": {
            "n": len(lat_sorted),
            "p50": round(lat_sorted[len(lat_sorted) // 2], 3) if lat_sorted else None,
            "max": round(lat_sorted[-1], 3) if lat_sorted else None,
        },
        "duration_s": round(time.monotonic() - t_start, 3),
        "error": error,
    }
    result["ok"] = error is None and not any(lost.values()) and not rejects and \
        continuous and mismatches == 0 and send_errors == 0
    if args.json:
        print(json.dumps(result))
    verdict = "all frames arrived, counters continuous" if result["ok"] else "PROBLEMS"
    say(f"stream-demo: sent {sent}, received {received}, rejected {len(rejects)}, "
        f"latency p50 {result['latency_ms']['p50']} ms max {result['latency_ms']['max']} ms: "
        f"{verdict}")
    if error:
        print(f"error: {error}", file=sys.stderr)
    return 0 if result["ok"] else 1


class _PeerDied(Exception):
    pass


def main(argv: list[str] | None = None) -> int:
    """``python -m bench.commands.stream_demo``: the command without loading every other
    ``edt-bench`` command (and numba with them); tests and slow machines use this."""
    from bench.loop.standalone import main as standalone_main

    return standalone_main(sys.modules[__name__], "python -m bench.commands.stream_demo", argv)


if __name__ == "__main__":
    sys.exit(main())
