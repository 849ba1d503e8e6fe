"""Put frames on the bench bus as an attacker or a faulty node would, and say what was sent.

For testing the bench's defences (bus_integrity in the run summary, exit code 3 of
edt-bench run) and for fault campaigns. Same bus flags as every bench command; the bus line on
stderr says where the frames go. One JSON object on stdout: the mode, frames sent per frame
name (or per ID outside the DBC), send errors, duration and rate.

modes:
  garbage   random frames at --rate: random 11-bit IDs and the bench's, random payloads,
            remote frames, extended IDs, short DLCs (--ids bench: only the DBC's IDs with
            random payloads; --crc valid: with a correct CRC, so they test the checks behind it)
  spoof     one DBC frame with given signals, a valid CRC and the counter continuing the
            genuine producer's; STEP follows the live SIM_TIME; a MAC frame gets a random MAC
            unless --key-file gives the run's key
  replay    the frames of a candump log (e.g. an earlier run's bus.log), with their spacing
  babble    one ID (default 0x000, the highest priority) as fast as the bus takes it

examples:
  edt-bench inject spoof EDT_SWITCH_CMD SWITCH_CMD=OPEN REASON=0 --rate 5 --duration 30
  edt-bench inject garbage --rate 500 --duration 30 --crc valid
  edt-bench inject replay runs/<ts>/bus.log --after-frame SIM_TIME
  edt-bench inject babble --id 0x000 --rate 30000 --duration 10 -i udp_host -c 239.255.1.2

Exit codes: 0 sent, 2 bad input, 4 --after-frame's frame never came.
"""
from __future__ import annotations

import json
import sys
from pathlib import Path

HELP = "put garbage, spoofed, replayed or babbling frames on the bench bus (prints JSON)"


def add_arguments(parser) -> None:
    from firmware_sim.options import add_key_file_argument
    from protocols.bus import add_bus_arguments

    from bench.options import add_seed_argument

    add_bus_arguments(parser)
    parser.add_argument("mode", choices=("garbage", "spoof", "replay", "babble"),
                        help="what to send (see the description)")
    parser.add_argument("args", nargs="*", metavar="ARG",
                        help="spoof: FRAME SIGNAL=VALUE ...; replay: FILE")
    parser.add_argument("--rate", default=None, metavar="HZ|max",
                        help="frames per second (default: garbage 500, spoof 5, babble max; "
                        "replay keeps the log's spacing)")
    parser.add_argument("--duration", type=float, default=10.0, metavar="S",
                        help="seconds of wall time to send (default 10)")
    parser.add_argument("--after-frame", metavar="NAME",
                        help="first wait until a valid frame NAME is on the bus (the bench runs)")
    parser.add_argument("--wait-s", type=float, default=120.0, metavar="S",
                        help="how long --after-frame waits (default 120)")
    parser.add_argument("--ids", default="all", help="garbage: all, bench or a list 0x101,0x40")
    parser.add_argument("--crc", choices=("random", "valid"), default="random",
                        help="garbage: random CRC bytes (default) or valid ones")
    parser.add_argument("--id", default="0x000", help="babble: the ID (default 0x000)")
    parser.add_argument("--speed", type=float, default=1.0,
                        help="replay: time factor (2 = twice as fast; default 1)")
    parser.add_argument("--from-frame", metavar="NAME",
                        help="replay: start at the log's first frame NAME (e.g. EDT_SWITCH_CMD "
                        "skips the recorded run's start-up handshake)")
    add_key_file_argument(parser, "spoof: a MAC made with it (an insider); without one, a "
                          "random MAC", env=False)
    add_seed_argument(parser, "the random IDs, payloads and MACs of garbage and spoof (Python's "
                      "random.Random(N))", shown="none: fresh draws each time")
    parser.add_argument("--log", metavar="FILE.log",
                        help="also write every frame sent to this candump log")


def _rate(args) -> float | None:
    default = {"garbage": 500.0, "spoof": 5.0, "babble": None, "replay": None}[args.mode]
    if args.rate is None:
        return default
    if str(args.rate).lower() == "max":
        return None
    try:
        rate = float(args.rate)
    except ValueError:
        rate = -1.0
    if not rate > 0:
        from bench.errors import BenchError
        raise BenchError(f"--rate must be a positive number or max (got {args.rate!r})")
    return rate


def _signals(items: list[str]) -> dict:
    from bench.errors import BenchError

    out = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or not key:
            raise BenchError(f"spoof: signals are NAME=VALUE (got {item!r})")
        try:
            out[key] = int(value, 0)
        except ValueError:
            try:
                out[key] = float(value)
            except ValueError:
                out[key] = value            # an enum label, e.g. SWITCH_CMD=OPEN
    return out


def run(args) -> int:
    import can

    from bench.errors import BenchError
    from bench.faults import injector
    from protocols.bus import BusOpenError, open_bus
    from protocols.codec import Codec, FrameError

    rate = _rate(args)
    key = None
    if args.key_file:
        from protocols.secoc import KeyFileError, load_key_file
        try:
            key = load_key_file(args.key_file)
        except KeyFileError as exc:
            raise BenchError(str(exc)) from None
    codec = Codec(key=key)
    job = _job(args, codec, injector)
    try:
        bus, why = open_bus(args)
    except BusOpenError as exc:
        raise BenchError(str(exc)) from None
    print(f"edt-bench inject: {why}", file=sys.stderr, flush=True)
    log = can.CanutilsLogWriter(args.log, channel="inject") if args.log else None
    try:
        if args.after_frame and not injector.wait_for_frame(bus, Codec(), args.after_frame,
                                                            args.wait_s):
            print(f"edt-bench inject: no {args.after_frame} on the bus within "
                  f"{args.wait_s:g} s; nothing sent", file=sys.stderr)
            return 4
        sender = injector.Sender(bus, codec, rate, args.duration, log=log)
        try:
            report = job(sender)
        except FrameError as exc:
            raise BenchError(f"spoof: {exc}") from None
    finally:
        if log is not None:
            log.stop()
        bus.shutdown()
    report["bus"] = why
    print(json.dumps(report))
    return 0


def _job(args, codec, injector):
    """The mode's function of a Sender, with its arguments checked before the bus opens."""
    from bench.errors import BenchError

    if args.mode == "garbage":
        try:
            injector.id_pool(args.ids, [codec.frame_id(n) for n in codec.names])
        except ValueError as exc:
            raise BenchError(str(exc)) from None
        return lambda s: injector.garbage(s, args.ids, args.crc == "valid", args.seed)
    if args.mode == "spoof":
        if not args.args:
            raise BenchError("spoof needs a frame name, e.g. spoof EDT_SWITCH_CMD SWITCH_CMD=OPEN")
        name, signals = args.args[0], _signals(args.args[1:])
        try:
            codec.spec(name)
        except Exception as exc:  # noqa: BLE001 - FrameError: unknown frame
            raise BenchError(str(exc)) from None
        return lambda s: injector.spoof(s, name, signals, random_mac=not codec.has_key,
                                        seed=args.seed)
    if args.mode == "replay":
        if len(args.args) != 1 or not Path(args.args[0]).is_file():
            raise BenchError(f"replay needs one candump log file (got {args.args or 'none'})")
        path = Path(args.args[0])
        if args.from_frame:
            try:
                codec.spec(args.from_frame)
            except Exception as exc:  # noqa: BLE001 - FrameError: unknown frame
                raise BenchError(str(exc)) from None
        return lambda s: injector.replay(s, path, args.speed, args.from_frame)
    try:
        arb = int(args.id, 0)
    except ValueError:
        raise BenchError(f"--id must be an integer like 0x000 (got {args.id!r})") from None
    return lambda s: injector.babble(s, arb)


if __name__ == "__main__":
    from bench.cli import run_standalone as _main
    sys.exit(_main(sys.modules[__name__], "edt-bench inject"))
