"""How much slower wall-clock work is here than on the host: a ~5 s probe for the vcan stage.

Usage::

    python tools/vcan_vm/calibrate.py probe -i udp_host -c 239.255.7.7 --bus-kwargs port=47000
    python tools/vcan_vm/calibrate.py ratio HOST.json GUEST.json OUT.json

``probe`` prints one JSON object of three figures, each the best of a few repetitions (the
least disturbed by other load, as ``timeit`` does), in seconds:

``compute_s``
    pure Python work (``sum(range(10**6))``), the plant's and edt-fsw's own share;
``startup_s``
    a fresh interpreter importing numpy and python-can, what each of a HIL run's three
    processes pays before its first frame (in a User-Mode Linux guest every syscall is trapped
    by the guest kernel, so start-up is several times the host's while compute is not);
``roundtrip_s``
    one frame sent to a second process on the given bus and echoed back (median of 100), what
    a lock-step or paced step waits for.

``ratio`` writes ``{"host": ..., "guest": ..., "scale": {"compute": r, "startup": r,
"roundtrip": r}}`` with each ratio guest/host, at least 1 (the tests' bounds are written for
the host; a guest that measures faster does not tighten them). ``tools/vcan_vm/test_vcan.sh``
probes the host on udp_host just before it boots the guest, the guest probes itself on vcan0
at the start of its stage, and ``EDT_WALL_CALIBRATION`` hands the file to the tests
(``hil_tests/wallclock.py``).
"""
from __future__ import annotations

import json
import statistics
import subprocess
import sys
import time

from tool_cli import tool_parser

ROUNDTRIPS = 100
ECHO = r"""
import json, sys, can
bus = can.Bus(**json.loads(sys.argv[1]))
print("ready", flush=True)
while True:
    msg = bus.recv(10.0)
    if msg is None or msg.arbitration_id == 0x7FF:
        break
    bus.send(can.Message(arbitration_id=msg.arbitration_id + 1, data=msg.data,
                         is_extended_id=False))
bus.shutdown()
"""


def _best(fn, reps: int) -> float:
    """The shortest of ``reps`` wall-clock runs of ``fn`` [s]."""
    out = []
    for _ in range(reps):
        t0 = time.perf_counter()
        fn()
        out.append(time.perf_counter() - t0)
    return min(out)


def _roundtrip_s(bus_kwargs: dict) -> float:
    """Median wall time of one frame to an echo process and back on the bus [s]."""
    import can

    echo = subprocess.Popen([sys.executable, "-c", ECHO, json.dumps(bus_kwargs)],
                            stdout=subprocess.PIPE, text=True)
    try:
        bus = can.Bus(**bus_kwargs)
        assert echo.stdout.readline().strip() == "ready"
        times = []
        for k in range(ROUNDTRIPS + 10):
            t0 = time.perf_counter()
            bus.send(can.Message(arbitration_id=0x100, data=k.to_bytes(8, "little"),
                                 is_extended_id=False))
            while True:  # the echo of this frame (an ID 0x101 with the same data)
                msg = bus.recv(5.0)
                if msg is None:
                    raise RuntimeError("no echo within 5 s")
                if msg.arbitration_id == 0x101 and bytes(msg.data) == k.to_bytes(8, "little"):
                    break
            if k >= 10:  # the first ones warm both processes' paths up
                times.append(time.perf_counter() - t0)
        bus.send(can.Message(arbitration_id=0x7FF, data=b"", is_extended_id=False))
        bus.shutdown()
        return statistics.median(times)
    finally:
        try:
            echo.wait(10)
        except subprocess.TimeoutExpired:
            echo.kill()


def probe(bus_kwargs: dict) -> dict:
    """The three figures of the module doc, for this machine and bus."""
    compute_s = _best(lambda: sum(range(10**6)), 7)
    startup_s = _best(lambda: subprocess.run([sys.executable, "-c", "import numpy, can"],
                                             check=True), 2)
    return {"compute_s": compute_s, "startup_s": startup_s,
            "roundtrip_s": _roundtrip_s(bus_kwargs)}


def ratio(host: dict, guest: dict) -> dict:
    """Each figure guest/host, at least 1 (module doc)."""
    scale = {name[:-2]: max(1.0, guest[name] / host[name]) for name in host}
    return {"host": host, "guest": guest, "scale": scale}


def _bus_kwargs(args) -> dict:
    kw = {"interface": args.interface, "channel": args.channel, "receive_own_messages": False}
    for item in args.bus_kwargs:
        key, _, value = item.partition("=")
        kw[key] = int(value) if value.isdigit() else value
    return kw


def main(argv=None) -> int:
    ap, sub = tool_parser(__doc__)
    p = sub.add_parser("probe", help="print this machine's figures as JSON")
    p.add_argument("-i", "--interface", required=True, help="python-can interface")
    p.add_argument("-c", "--channel", required=True, help="python-can channel")
    p.add_argument("--bus-kwargs", nargs="*", default=[], metavar="K=V")
    r = sub.add_parser("ratio", help="write the guest/host ratios")
    r.add_argument("host")
    r.add_argument("guest")
    r.add_argument("out")
    args = ap.parse_args(argv)
    if args.cmd == "probe":
        try:
            print(json.dumps(probe(_bus_kwargs(args))))
        except (RuntimeError, OSError, subprocess.CalledProcessError) as exc:
            print(f"error: calibrate: {exc}", file=sys.stderr)
            return 1
        return 0
    try:
        host = json.loads(open(args.host).read())
        guest = json.loads(open(args.guest).read())
    except (OSError, ValueError) as exc:
        print(f"error: calibrate: {exc}", file=sys.stderr)
        return 2
    with open(args.out, "w") as fh:
        json.dump(ratio(host, guest), fh, indent=1)
    print(json.dumps(ratio(host, guest)["scale"]))
    return 0


if __name__ == "__main__":
    sys.exit(main())
