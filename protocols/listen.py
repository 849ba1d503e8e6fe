"""A decoding peer: receive bench frames, check them, print one JSON line per event.

Used as the second process of ``edt-bench stream-demo`` and the two-process tests, and handy
by hand::

    python -m protocols.listen -i udp_host                 # until Ctrl-C or stdin closes
    python -m protocols.listen --bus-json '{"interface": "socketcan", "channel": "vcan0"}' \\
        --expect TAM_SC=200 --expect TAM_TETHER=200

Lines on stdout (JSON objects, one per line):

* ``{"event": "ready", "bus": "<why>"}`` once the bus is open (send after this);
* ``{"event": "frame", "name", "counter", "t_rx_s", "signals"}`` per accepted frame, where
  ``t_rx_s`` is this host's ``time.time()`` at reception;
* ``{"event": "reject", "line"}`` per rejected frame;
* ``{"event": "summary", "stats": Receiver.stats()}`` at the end.

It ends when every ``--expect``\\ ed count has arrived, on SIGINT/SIGTERM, when stdout's
reader goes away, or (with ``--until-stdin-closes``) ``--drain-s`` after stdin reaches
end-of-file: the sender closes it when done, and it closes when the sender dies. Exit code 0;
2 when the bus cannot be opened (the reason on stderr).
"""
from __future__ import annotations

import argparse
import json
import os
import signal
import sys
import threading
import time

from protocols.bus import BusOpenError, add_bus_arguments, open_bus
from protocols.codec import Codec
from protocols.receiver import Receiver


def _parse_expect(items: list[str] | None) -> dict[str, int]:
    expect: dict[str, int] = {}
    for item in items or []:
        name, _, n = item.partition("=")
        if not n.isdigit():
            raise SystemExit(f"error: --expect wants NAME=COUNT (got {item!r})")
        expect[name] = int(n)
    return expect


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m protocols.listen",
                                description=__doc__.split("\n\n")[0])
    add_bus_arguments(p)
    p.add_argument("--bus-json", help="the whole can.Bus config as JSON (overrides -i/-c)")
    p.add_argument("--expect", action="append", metavar="NAME=COUNT",
                   help="stop when COUNT accepted frames of NAME arrived (repeatable)")
    p.add_argument("--until-stdin-closes", action="store_true",
                   help="also stop --drain-s after stdin reaches end-of-file (the sender "
                   "holds a pipe to stdin and closes it when done)")
    p.add_argument("--drain-s", type=float, default=1.0,
                   help="with --until-stdin-closes: keep receiving this long [s] after "
                   "stdin closed (default 1.0)")
    p.add_argument("--exit-after", type=int, default=0, help=argparse.SUPPRESS)
    return p


def _emit(obj: dict) -> bool:
    """Write one JSON line; False when the reader has gone (broken pipe)."""
    try:
        sys.stdout.write(json.dumps(obj) + "\n")
        sys.stdout.flush()
    except (BrokenPipeError, OSError, ValueError):
        return False
    return True


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    expect = _parse_expect(args.expect)
    try:
        config = json.loads(args.bus_json) if args.bus_json else args
        bus, why = open_bus(config)
    except (BusOpenError, ValueError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    stdin_closed = threading.Event()
    stop = threading.Event()

    def watch_stdin() -> None:
        try:
            while sys.stdin.read(4096):
                pass
        except (OSError, ValueError):
            pass
        stdin_closed.set()

    if args.until_stdin_closes:
        threading.Thread(target=watch_stdin, daemon=True).start()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    rx = Receiver(Codec())
    _emit({"event": "ready", "bus": why})
    accepted = 0
    closed_at = None
    try:
        while not stop.is_set():
            msg = bus.recv(timeout=0.05)
            rejected_before = rx.rejected_total
            frame = rx.feed(msg)
            if frame is not None:
                accepted += 1
                if not _emit({"event": "frame", "name": frame.name, "counter": frame.counter,
                              "t_rx_s": time.time(), "signals": frame.signals}):
                    break
                if args.exit_after and accepted >= args.exit_after:
                    os._exit(3)  # test hook: a decoder that dies mid-stream, no summary
            elif rx.rejected_total > rejected_before:
                _emit({"event": "reject", "line": rx.recent[-1]})
            if expect and all(rx.accepted.get(k, 0) >= n for k, n in expect.items()):
                break
            if stdin_closed.is_set():
                closed_at = closed_at or time.monotonic()
                if time.monotonic() - closed_at >= args.drain_s:
                    break
    finally:
        _emit({"event": "summary", "stats": rx.stats()})
        bus.shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
