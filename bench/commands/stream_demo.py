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
  edt-bench stream-demo --json -i udp_host       one JSON object on stdout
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

    from bench.options import add_json_argument

    parser.add_argument("--rate", type=float, default=1.0, metavar="HZ",
                        help="cycles per second; each cycle sends TAM_SC and TAM_TETHER "
                        "(default 1 Hz, the flight rate; e.g. 100 to accelerate)")
    parser.add_argument("--count", type=int, default=10, metavar="N",
                        help="number of cycles, i.e. N frames of each kind (default 10)")
    add_json_argument(parser, "the summary")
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


class _Tally:
    """What was sent and what the decoder reported, frame by frame."""

    def __init__(self, codec, say) -> None:
        from bench.wire_format import tam_lsb_nt

        self.codec = codec
        self.say = say
        # The codec rounds to the TAM LSB: a decoded value is within half of it of the sent one.
        self.tolerance_nt = tam_lsb_nt(codec) / 2 + 1e-9
        self.sent = dict.fromkeys(FRAMES, 0)
        self.received = dict.fromkeys(FRAMES, 0)
        self.send_errors = 0
        self.in_flight = InFlight(FRAMES)
        self.latencies_ms: list[float] = []
        self.mismatches = 0
        self.rejects: list[str] = []
        self.counters_seen: dict[str, list[int]] = {n: [] for n in FRAMES}
        self.summary: dict | None = None

    def send_cycle(self, bus, cycle: int) -> None:
        """Encode and send this cycle's TAM_SC and TAM_TETHER (a failed send is counted)."""
        sc, tet = synthetic_field_nt(cycle)
        for name, b in zip(FRAMES, (sc, tet)):
            counter = self.codec.next_counter(name)
            msg = self.codec.encode(name, BX=b[0], BY=b[1], BZ=b[2], STATUS="VALID")
            try:
                self.in_flight.sent(name, counter, time.time(), b)
                bus.send(msg)
                self.sent[name] += 1
            except Exception as exc:  # noqa: BLE001 - a full buffer must not end the demo
                self.in_flight.unsend(name)
                self.send_errors += 1
                self.say(f"  send {name} failed: {exc}")

    def handle(self, ev: dict) -> None:
        """One event line of the decoder: a frame, a reject or its summary."""
        kind = ev.get("event")
        if kind == "frame" and ev.get("name") in self.received:
            self._frame(ev)
        elif kind == "reject":
            self.rejects.append(ev.get("line", "?"))
            self.say(f"  reject: {self.rejects[-1]}")
        elif kind == "summary":
            self.summary = ev.get("stats")

    def _frame(self, ev: dict) -> None:
        name, ctr = ev["name"], ev["counter"]
        self.received[name] += 1
        self.counters_seen[name].append(ctr)
        t_sent, values = self.in_flight.match(name, ctr)
        lat = ""
        if t_sent is not None:
            self.latencies_ms.append((ev["t_rx_s"] - t_sent) * 1e3)
            lat = f"  latency {self.latencies_ms[-1]:6.2f} ms"
            got = tuple(ev["signals"][k] for k in ("BX", "BY", "BZ"))
            if any(abs(g - v) > self.tolerance_nt for g, v in zip(got, values)):
                self.mismatches += 1
        seq = self.counters_seen[name]
        cont = "ok" if len(seq) < 2 or (seq[-1] - seq[-2]) % 16 == 1 else "GAP"
        self.say(f"  {name:<10} ctr {ctr:2d}  sent {self.sent[name]:4d}  received "
                 f"{self.received[name]:4d}  rejected {len(self.rejects):3d}  counter {cont}{lat}")

    def result(self, args, config: dict, why: str, error: str | None, duration_s: float) -> dict:
        """The JSON summary of the run; ``ok`` when nothing was lost, rejected or altered."""
        lost = {n: self.sent[n] - self.received[n] for n in FRAMES}
        counter = (self.summary or {}).get("counter", {})
        continuous = bool(self.summary) and all(
            counter.get("gaps", {}).get(n, 1) == 0 for n in FRAMES) and \
            counter.get("repeats", 1) == 0 and counter.get("jumps", 1) == 0
        lat_sorted = sorted(self.latencies_ms)
        result = {
            "what": "plant-less TAM frame stream; SYNTHETIC rotating field, not the plant",
            "bus": why,
            "interface": config["interface"],
            "channel": config.get("channel"),
            "rate_hz": args.rate,
            "count": args.count,
            "sent": self.sent,
            "received": self.received,
            "lost": lost,
            "send_errors": self.send_errors,
            "rejected": len(self.rejects),
            "rejects": (self.summary or {}).get("rejects", {}),
            "value_mismatches": self.mismatches,
            "counter_continuous": continuous,
            "counter": counter,
            "latency_ms": {
                "n": len(lat_sorted),
                "p50": round(lat_sorted[len(lat_sorted) // 2], 3) if lat_sorted else None,
                "max": round(lat_sorted[-1], 3) if lat_sorted else None,
            },
            "duration_s": round(duration_s, 3),
            "error": error,
        }
        result["ok"] = error is None and not any(lost.values()) and not self.rejects and \
            continuous and self.mismatches == 0 and self.send_errors == 0
        return result


def _bus_config(args) -> tuple[dict, str]:
    """The resolved bus configuration, refused if the decoder process cannot share it."""
    from protocols.bus import BusOpenError, resolve_bus_config

    try:
        config, why = resolve_bus_config(args)
    except BusOpenError as exc:
        raise BenchError(str(exc)) from None
    if config["interface"] == "virtual":
        raise BenchError("the virtual interface cannot reach a second process; use "
                         "-i udp_host or -i socketcan (vcan0)")
    try:
        json.dumps(config)
    except TypeError:
        raise BenchError("this bus configuration cannot be handed to the decoder process; "
                         "use plain -i/-c/--bus-kwargs options") from None
    return config, why


def _wait_ready(decoder: _Decoder, timeout_s: float, say) -> None:
    """Until the decoder reports that it has opened the bus (BenchError if it cannot)."""
    deadline = time.monotonic() + timeout_s
    while True:
        try:
            ev = decoder.events.get(timeout=0.1)
        except queue.Empty:
            ev = None
        if ev and ev.get("event") == "ready":
            say(f"stream-demo: decoder ready (pid {decoder.proc.pid})")
            return
        if decoder.died() or (ev and ev.get("event") == "eof"):
            time.sleep(0.2)  # let stderr drain into the tail
            raise BenchError(f"{decoder.died() or 'decoder closed its output'} before it "
                             "opened the bus")
        if time.monotonic() > deadline:
            raise BenchError(f"decoder process did not open the bus within "
                             f"{timeout_s:g} s (see --startup-timeout)")


def _stream(decoder: _Decoder, bus, tally: _Tally, count: int, period_s: float) -> None:
    """Send ``count`` cycles at absolute deadlines, handling decoder events in between."""
    t0 = time.monotonic()
    for cycle in range(count):
        target = t0 + cycle * period_s
        while True:
            dead = decoder.died()
            if dead:
                raise _PeerDied(dead)
            try:
                tally.handle(decoder.events.get(
                    timeout=max(0.0, min(0.05, target - time.monotonic()))))
            except queue.Empty:
                pass
            if time.monotonic() >= target:
                break
        tally.send_cycle(bus, cycle)


def _drain(decoder: _Decoder, tally: _Tally, period_s: float) -> str | None:
    """Close the decoder's input and read its last frames and summary; an error or None."""
    decoder.close_input()
    end = time.monotonic() + max(5.0, 5 * period_s)
    while tally.summary is None and time.monotonic() < end:
        try:
            ev = decoder.events.get(timeout=0.1)
        except queue.Empty:
            if decoder.died() and decoder.events.empty():
                break
            continue
        if ev.get("event") == "eof":
            break
        tally.handle(ev)
    if tally.summary is None:
        return f"{decoder.died() or 'decoder gave no summary'}: no summary from the decoder"
    return None


def run(args: argparse.Namespace) -> int:
    from protocols.bus import BusOpenError, open_bus
    from protocols.codec import Codec

    if not args.rate > 0 or not math.isfinite(args.rate):
        raise BenchError(f"--rate must be a positive number of cycles per second (got {args.rate})")
    if args.count < 1:
        raise BenchError(f"--count must be at least 1 (got {args.count})")
    out = sys.stderr if args.json else sys.stdout

    def say(text: str) -> None:
        print(text, file=out, flush=True)

    config, why = _bus_config(args)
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
    tally = _Tally(Codec(), say)
    error: str | None = None
    t_start = time.monotonic()
    try:
        _wait_ready(decoder, args.startup_timeout, say)
        _stream(decoder, bus, tally, args.count, period_s)
        error = _drain(decoder, tally, period_s)
    except _PeerDied as exc:
        error = (f"the {exc} while streaming (after {sum(tally.received.values())} frames "
                 f"received); sending stopped")
    finally:
        decoder.stop()
        bus.shutdown()
    result = tally.result(args, config, why, error, time.monotonic() - t_start)
    if args.json:
        print(json.dumps(result))
    verdict = "all frames arrived, counters continuous" if result["ok"] else "PROBLEMS"
    say(f"stream-demo: sent {tally.sent}, received {tally.received}, rejected "
        f"{len(tally.rejects)}, latency p50 {result['latency_ms']['p50']} ms max "
        f"{result['latency_ms']['max']} ms: {verdict}")
    if error:
        print(f"error: {error}", file=sys.stderr)
    return 0 if result["ok"] else 1


class _PeerDied(Exception):
    pass


def main(argv: list[str] | None = None) -> int:
    """``python -m bench.commands.stream_demo``: the command without loading every other
    ``edt-bench`` command (and numba with them); tests and slow machines use this."""
    from bench.cli import run_standalone as standalone_main

    return standalone_main(sys.modules[__name__], "python -m bench.commands.stream_demo", argv)


if __name__ == "__main__":
    sys.exit(main())
