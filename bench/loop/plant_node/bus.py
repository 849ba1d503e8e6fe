"""The plant process's bus I/O: the frames of a step out, the flight software's frames in.

Sending: the four frames of step ``k`` (``TAM_SC``, ``TAM_TETHER``, ``EDT_HK``, ``SIM_TIME``
with ``STEP = k``, in that order) are encoded from the plant's measurement with the codec,
which clips every value to its DBC range (``saturate=True``: the DBC, not this module, knows
the ranges and LSBs), and pass the fault hooks (:mod:`bench.faults.hooks`) on their way
to the bus. Each is authenticated as the plant produced it (after the ``signals`` hooks, before
the wire): its cryptographic PDU ``PLANT_AUTH`` (:mod:`protocols.secured`, freshness ``k``)
follows it onto the bus wherever the ``transmit`` hooks send it -- at once, twice (duplicate),
later (delay, reorder) -- and follows a corrupted copy too (a bit flip on the wire does not
touch the other frame). A send that fails (a full socket buffer) is counted, never fatal.
The step's frames are all made first (:meth:`PlantBus.prepare_step`, before the step's
deadline) and then sent back to back in their order (:meth:`PlantBus.release_step`, at the
deadline): one datagram each, or on a udp_host bus opened with ``batch`` (``--bus-kwargs
batch=1``; ``edt-bench run`` sets it for its own edt-fsw in lock-step) together in one datagram
(:func:`protocols.bus.send_many`; docs/icd.md 2.2), whose emit time is then the batch's.

Receiving happens in the loop's own thread (a blocking ``bus.recv`` with a timeout: no hand-off
between threads, so a command is applied the moment the kernel hands it over; see
``bench/perf/loop_latency.py``), through the receiver the loop configured
(:mod:`bench.loop.plant_node.checks`): a frame under one of the plant's own IDs is foreign (a bus
object never hears its own frames, on udp_host as on SocketCAN, so another node sent it).
"""
from __future__ import annotations

import sys
import time
from collections import OrderedDict
from typing import Callable

import can
import numpy as np

from bench.loop.plant_node.pacing import STALL_MIN_NS
from bench.faults.hooks import SendChain
from protocols.bus import send_many

SENT_FRAMES = ("TAM_SC", "TAM_TETHER", "EDT_HK", "SIM_TIME", "PLANT_AUTH")
#: Frames whose cryptographic PDU is remembered until they leave (a delayed frame may be held
#: up to 60 steps by a fault hook: 4 frames a step).
PDU_MEMORY = 512
#: Longest single blocking receive [s]: the loop checks its stop flag at least this often.
RECV_SLICE_S = 0.25
#: Frames taken from the queue at most once a receive's deadline has passed (what arrived
#: while the plant was not running; a babbling node's flood is cut off there).
DRAIN_MAX = 256
#: Pause after a failed receive [s], so that a dead interface does not spin the loop.
RECV_ERROR_PAUSE_S = 0.01


class PlantBus:
    """Frames out through the fault hooks, frames in through the receiver.

    Parameters
    ----------
    bus : can.BusABC
        The bench bus.
    codec, receiver :
        ``protocols.codec.Codec`` and ``protocols.receiver.Receiver``.
    hooks : SendChain
        The fault hooks of the transmit path.
    clock_ns : callable
        Monotonic clock [ns].
    log : callable
        Where the first few send errors are reported.
    """

    def __init__(self, bus, codec, receiver, hooks: SendChain, clock_ns: Callable[[], int],
                 log: Callable[[str], None] | None = None):
        self.bus = bus
        self.codec = codec
        self.receiver = receiver
        self.hooks = hooks
        hooks.bind(codec)
        self.clock_ns = clock_ns
        self.log = log or (lambda msg: print(msg, file=sys.stderr, flush=True))
        self.sent = {name: 0 for name in SENT_FRAMES}
        self.send_errors = 0
        self.recv_errors = 0
        #: one datagram per step (udp_host ``batch``), else one per frame
        self.batch = bool(getattr(bus, "batch", False))
        #: a step's frames between prepare_step and release_step
        self._outbox: list[tuple[str, object]] | None = None
        # id(message) -> (message, step) of the secured frames lately sent
        self._pdus: OrderedDict[int, tuple] = OrderedDict()

    # ---- sending ---------------------------------------------------------------------------
    def send(self, name: str, t_s: float, step: int | None = None, **signals) -> int | None:
        """Encode and send one frame of step ``step`` (through the hooks; an authenticated one
        followed by its PDU); the time it left [ns], or None."""
        if self.hooks.silent(name, t_s):
            return None
        signals = self.hooks.signals(name, signals, t_s)
        msg = self.codec.encode(name, saturate=True, **signals)
        secured = step is not None and self.codec.secured_by(name) is not None
        if secured:
            self._pdus[id(msg)] = (msg, step)
            while len(self._pdus) > PDU_MEMORY:
                self._pdus.popitem(last=False)
        first_ns = None
        for out_name, out_msg in self.hooks.transmit(name, msg, t_s):
            t_ns = self._put(out_name, out_msg)
            if secured and out_name == name and id(out_msg) not in self._pdus:
                self._put_pdu(id(msg))            # a corrupted copy: the PDU still follows
            if out_name == name and first_ns is None:
                first_ns = t_ns
        return first_ns

    def _put(self, name: str, msg) -> int | None:
        t_ns = self._send(name, msg)
        if id(msg) in self._pdus and self._pdus[id(msg)][0] is msg:
            self._put_pdu(id(msg))
        return t_ns

    def _put_pdu(self, key: int) -> None:
        """The PLANT_AUTH of a secured frame, made as it leaves (a duplicate's has a counter of
        its own, as every frame the plant sends)."""
        msg, step = self._pdus[key]
        self._send("PLANT_AUTH", self.codec.crypto_pdu(msg, step))

    def _send(self, name: str, msg) -> int | None:
        t_ns = self.clock_ns()
        if self._outbox is not None:          # prepared: it leaves with the step's others
            self._outbox.append((name, msg))
            return t_ns
        try:
            self.bus.send(msg)
        except Exception as exc:  # noqa: BLE001 - a full socket buffer must not stop the plant
            self._failed(name, exc)
            return None
        self.sent[name] = self.sent.get(name, 0) + 1
        return t_ns

    def _failed(self, name: str, exc) -> None:
        self.send_errors += 1
        if self.send_errors <= 3:
            self.log(f"plant: send {name} failed: {exc}")

    def _flush(self) -> int | None:
        """Send the queued frames in order: one ``send`` each, back to back, or on a batching
        bus in as few datagrams as it allows. The time the first ``TAM_SC`` left [ns] (a
        batch's: the batch's), None when no copy of it left."""
        out, self._outbox = self._outbox or [], None
        if not self.batch:
            sent = [(name, self._send(name, msg)) for name, msg in out]
            return next((t for name, t in sent if name == "TAM_SC" and t is not None), None)
        t_ns = self.clock_ns()
        failed = {id(msg): exc for msg, exc in send_many(self.bus, [m for _n, m in out])}
        gone: set[str] = set()
        for name, msg in out:
            if id(msg) in failed:
                self._failed(name, failed[id(msg)])
            else:
                self.sent[name] = self.sent.get(name, 0) + 1
                gone.add(name)
        return t_ns if "TAM_SC" in gone else None

    def prepare_step(self, k: int, t_s: float, m: dict, closed: bool, watchdog: bool) -> None:
        """Make the frames of step ``k`` from measurement ``m`` (``Plant.measure()``): encoded,
        through the hooks, each secured one with its PDU, queued in order until
        :meth:`release_step` sends them. So the plant makes them before the step's deadline
        and they leave at it, back to back (the flight software can start on the step one
        encode-and-MAC per frame sooner; docs/architecture.md, "The 1 Hz loop's latency")."""
        self._outbox = []
        for name, msg in self.hooks.release(t_s):
            self._put(name, msg)
        sc = np.asarray(m["tam_sc_nt"], float)
        tet = np.asarray(m["tam_tet_nt"], float)
        self.send("TAM_SC", t_s, k, BX=sc[0], BY=sc[1], BZ=sc[2],
                  STATUS=int(m.get("tam_sc_status", 0)))
        self.send("TAM_TETHER", t_s, k, BX=tet[0], BY=tet[1], BZ=tet[2],
                  STATUS=int(m.get("tam_tet_status", 0)))
        self.send("EDT_HK", t_s, k, CURRENT=float(m.get("current_a", 0.0)) * 1e3,  # A -> mA
                  SWITCH_STATE=int(closed), WATCHDOG=int(watchdog),
                  CATHODE=int(m.get("cathode_status", 1)),
                  DEPLOYED_LEN=float(m.get("deployed_length_m", 0.0)))
        self.send("SIM_TIME", t_s, k, SIM_TIME_MS=int(round(t_s * 1000.0)), STEP=k)  # s -> ms

    def release_step(self) -> int:
        """Send what :meth:`prepare_step` queued; the time TAM_SC left [ns] (the clock after
        the sends, if it did not leave: dropped by a hook, or the send failed)."""
        t_sent = self._flush()
        return t_sent if t_sent is not None else self.clock_ns()

    def emit_step(self, k: int, t_s: float, m: dict, closed: bool, watchdog: bool) -> int:
        """:meth:`prepare_step` and :meth:`release_step` at once."""
        self.prepare_step(k, t_s, m, closed, watchdog)
        return self.release_step()

    # ---- receiving -------------------------------------------------------------------------
    def recv_until(self, deadline_ns: int, done: Callable[[], bool],
                   handle: Callable[[object, int], None], stop: Callable[[], bool],
                   stalled: Callable[[int], int] | None = None,
                   since_ns: int | None = None) -> bool:
        """Receive until ``done()`` or the deadline [ns]; each message goes to
        ``handle(msg, rx_ns)``. True when done, False at the deadline or on ``stop()``.

        Once the deadline has passed, what is already queued is still taken, up to
        :data:`DRAIN_MAX` frames (a frame that arrived while this process was not running is
        late, not lost). More than
        :data:`bench.loop.plant_node.pacing.STALL_MIN_NS` between two looks at the clock beyond what a
        receive was allowed to block (from ``since_ns`` on: when the caller's step began) means
        this process was not running (stopped, starved): ``stalled(gap_ns)`` is told, and the
        deadline moves by the shift [ns] it returns.
        """
        last_ns = since_ns
        drained = 0
        while not done():
            if stop():
                return False
            before = self.clock_ns()
            if stalled is not None and last_ns is not None and before - last_ns > STALL_MIN_NS:
                deadline_ns += stalled(before - last_ns)
            remaining_ns = deadline_ns - before
            timeout_s = min(remaining_ns / 1e9, RECV_SLICE_S) if remaining_ns > 0 else 0.0
            msg = self._recv(timeout_s)
            after = self.clock_ns()
            over_ns = after - before - int(timeout_s * 1e9)
            if stalled is not None and over_ns > STALL_MIN_NS:
                deadline_ns += stalled(over_ns)
            if msg is not None:
                handle(msg, after)          # every frame read is handled, the last one too
            if remaining_ns <= 0:
                drained += 1
                if msg is None or drained >= DRAIN_MAX:  # a flood must not hold the step
                    return False
            last_ns = self.clock_ns()
        return True

    def _recv(self, timeout_s: float):
        """One ``bus.recv``; a bus error (an interface gone down) is counted, never fatal."""
        try:
            return self.bus.recv(timeout=timeout_s)
        except (can.CanError, OSError) as exc:
            self.recv_errors += 1
            if self.recv_errors <= 3:
                self.log(f"plant: receive failed: {exc}")
            time.sleep(RECV_ERROR_PAUSE_S)
            return None
