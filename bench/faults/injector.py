"""Frames an attacker (or a fault campaign) puts on the bench bus: garbage, spoof, replay, babble.

Each function sends on a bus it is given, paces itself against absolute deadlines, and
returns a JSON-able report of what it sent (``sent`` per frame name, or per ID for IDs the
DBC does not know). ``edt-bench inject`` (:mod:`bench.commands.inject`) is the command around
them; the fault catalogue builds on them.

* :func:`garbage` — random frames at a rate: random 11-bit IDs and the bench's own, random
  payloads (optionally with a valid CRC, so that they test more than the CRC), random DLCs,
  remote frames, extended IDs.
* :func:`spoof` — one frame of the DBC with given signals, a valid CRC and the counter that
  continues the genuine producer's (learned by listening), ``STEP`` following the live
  ``SIM_TIME``; an authenticated frame gets a random MAC unless a key is given.
* :func:`replay` — the frames of a candump ``.log`` (e.g. an earlier run's ``bus.log``) with
  their recorded spacing.
* :func:`babble` — one ID as fast as the bus takes it (or at a rate): a babbling-idiot node.
"""
from __future__ import annotations

import random
import time
from pathlib import Path
from typing import Callable

import can

from protocols.codec import Codec, FrameError
from protocols.e2e import frame_crc

MAX_STANDARD_ID = 0x7FF


class Sender:
    """Sends at ``rate_hz`` (None = as fast as possible) for ``duration_s`` on absolute
    deadlines, and counts what went out; an optional ``log`` (candump writer) records it."""

    def __init__(self, bus, codec: Codec, rate_hz: float | None, duration_s: float,
                 log: can.Listener | None = None, clock: Callable[[], float] = time.monotonic):
        self.bus, self.codec, self.log, self.clock = bus, codec, log, clock
        self.period_s = 1.0 / rate_hz if rate_hz else 0.0
        self.duration_s = duration_s
        self.sent: dict[str, int] = {}
        self.errors = 0
        self.t0 = clock()

    def name_of(self, msg: can.Message) -> str:
        spec = None if msg.is_extended_id else self.codec.spec_by_id(msg.arbitration_id)
        if spec is not None:
            return spec.name
        return f"0x{msg.arbitration_id:08X}x" if msg.is_extended_id else \
            f"0x{msg.arbitration_id:03X}"

    def due(self, i: int) -> bool:
        """Wait until frame ``i`` is due; False once the duration is over."""
        target = self.t0 + i * self.period_s
        while True:
            now = self.clock()
            if now - self.t0 >= self.duration_s:
                return False
            if now >= target:
                return True
            # Sleep when ahead by more than a scheduler tick's worth; fast rates go out in
            # short bursts instead of one busy core.
            if target - now > 0.0005:
                time.sleep(min(target - now - 0.0002, 0.05))

    def send(self, msg: can.Message) -> None:
        try:
            self.bus.send(msg)
        except (can.CanError, OSError):
            self.errors += 1
            return
        name = self.name_of(msg)
        self.sent[name] = self.sent.get(name, 0) + 1
        if self.log is not None:
            msg.timestamp = time.time()
            self.log.on_message_received(msg)

    def report(self, mode: str, **extra) -> dict:
        wall = self.clock() - self.t0
        total = sum(self.sent.values())
        return {"mode": mode, "frames": total, "sent": dict(sorted(self.sent.items())),
                "send_errors": self.errors, "duration_s": round(wall, 3),
                "rate_hz": round(total / wall, 1) if wall > 0 else None, **extra}


def wait_for_frame(bus, codec: Codec, name: str, timeout_s: float) -> bool:
    """Listen until a valid frame ``name`` passes (the bench runs); False at the timeout."""
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        msg = bus.recv(timeout=0.1)
        if msg is None:
            continue
        try:
            if codec.decode(msg).name == name:
                return True
        except FrameError:
            continue
    return False


def garbage(sender: Sender, ids: str = "all", valid_crc: bool = False, seed: int | None = None
            ) -> dict:
    """Random frames (see the module docstring). ``ids``: ``all`` (random IDs and the
    bench's), ``bench`` (the DBC's IDs only) or a comma list of IDs (``0x101,0x40``)."""
    rng = random.Random(seed)
    bench_ids = [sender.codec.frame_id(n) for n in sender.codec.names]
    pool = id_pool(ids, bench_ids)
    i = 0
    kinds = {"data": 0, "remote": 0, "extended": 0, "short": 0}
    while sender.due(i):
        i += 1
        arb = rng.choice(pool) if pool else rng.randrange(MAX_STANDARD_ID + 1)
        roll = rng.random()
        if ids == "all" and roll < 0.05:
            kinds["remote"] += 1
            msg = can.Message(arbitration_id=arb, is_extended_id=False, is_remote_frame=True,
                              dlc=8)
        elif ids == "all" and roll < 0.10:
            kinds["extended"] += 1
            msg = can.Message(arbitration_id=rng.randrange(1 << 29), is_extended_id=True,
                              data=rng.randbytes(8))
        elif ids == "all" and roll < 0.15:
            kinds["short"] += 1
            msg = can.Message(arbitration_id=arb, is_extended_id=False,
                              data=rng.randbytes(rng.randrange(8)))
        else:
            kinds["data"] += 1
            data = bytearray(rng.randbytes(8))
            if valid_crc:
                data[7] = frame_crc(arb, data)
            msg = can.Message(arbitration_id=arb, is_extended_id=False, data=data)
        sender.send(msg)
    return sender.report("garbage", ids=ids, valid_crc=valid_crc, kinds=kinds)


def id_pool(ids: str, bench_ids: list[int]) -> list[int]:
    """The IDs garbage draws from (ValueError for a bad ``ids``)."""
    if ids == "all":
        # Half the frames under the bench's IDs, half under random ones.
        return bench_ids * ((MAX_STANDARD_ID + 1) // len(bench_ids)) + \
            list(range(MAX_STANDARD_ID + 1))
    if ids == "bench":
        return bench_ids
    try:
        return [int(x, 0) for x in ids.split(",") if x.strip()]
    except ValueError:
        raise ValueError(f"--ids must be all, bench or a comma list of IDs (got {ids!r})") \
            from None


class _Follower:
    """What the genuine producers say: the last counter per ID, the last SIM_TIME step."""

    def __init__(self, bus, codec: Codec):
        self.bus, self.codec = bus, codec
        self.counter: dict[str, int] = {}
        self.step: int | None = None

    def drain(self) -> None:
        while (msg := self.bus.recv(timeout=0.0)) is not None:
            try:
                frame = self.codec.decode(msg)
            except FrameError:
                continue
            self.counter[frame.name] = frame.counter
            if frame.name == "SIM_TIME":
                self.step = int(frame.signals["STEP"])


def spoof(sender: Sender, name: str, signals: dict, random_mac: bool = True,
          seed: int | None = None) -> dict:
    """Frame ``name`` with ``signals`` at the sender's rate (see the module docstring); an
    authenticated frame gets a random MAC, or (``random_mac=False``) the one the sender's
    codec computes with its key (an insider)."""
    rng = random.Random(seed)
    codec = sender.codec
    spec = codec.spec(name)
    follow = _Follower(sender.bus, Codec())
    wants_step = "STEP" in spec.payload_names and "STEP" not in signals
    i = 0
    while sender.due(i):
        i += 1
        follow.drain()
        values = dict(signals)
        if wants_step:
            values["STEP"] = follow.step if follow.step is not None else 0
        if name in follow.counter:
            values["COUNTER"] = (follow.counter[name] + 1) % (1 << spec.counter_bits)
        if spec.mac_field is not None and random_mac:
            values["MAC"] = rng.randrange(1 << spec.mac_field[1])
        msg = codec.encode(name, saturate=True, **values)
        sender.send(msg)
        if name in follow.counter:
            follow.counter[name] = values["COUNTER"]
    return sender.report("spoof", frame=name, signals=signals,
                         mac="random" if random_mac else "key")


def replay(sender: Sender, path: Path, speed: float = 1.0, from_frame: str | None = None
           ) -> dict:
    """The frames of the candump log ``path`` with their recorded spacing (divided by
    ``speed``), from the log's first frame ``from_frame`` on if given (e.g. EDT_SWITCH_CMD:
    skip a run's start-up handshake); stops at the end of the log or of the duration."""
    msgs = list(can.LogReader(str(path)))
    if from_frame is not None:
        fid = sender.codec.frame_id(from_frame)
        first = next((i for i, m in enumerate(msgs) if m.arbitration_id == fid), len(msgs))
        msgs = msgs[first:]
    if not msgs:
        raise ValueError(f"{path}: no frames to replay")
    t_first = msgs[0].timestamp
    for msg in msgs:
        offset = (msg.timestamp - t_first) / speed
        while sender.clock() - sender.t0 < offset:
            if sender.clock() - sender.t0 >= sender.duration_s:
                break
            time.sleep(min(0.01, max(offset - (sender.clock() - sender.t0), 0.0)))
        if sender.clock() - sender.t0 >= sender.duration_s:
            break
        sender.send(can.Message(arbitration_id=msg.arbitration_id,
                                is_extended_id=msg.is_extended_id,
                                is_remote_frame=msg.is_remote_frame, dlc=msg.dlc,
                                data=msg.data))
    return sender.report("replay", file=str(path), frames_in_log=len(msgs), speed=speed,
                         from_frame=from_frame)


def babble(sender: Sender, arb_id: int = 0x000, data: bytes = bytes(8)) -> dict:
    """One ID at the sender's rate (None: as fast as the bus takes it)."""
    msg = can.Message(arbitration_id=arb_id, is_extended_id=arb_id > MAX_STANDARD_ID,
                      data=data)
    i = 0
    while sender.due(i):
        i += 1
        sender.send(msg)
    return sender.report("babble", id=f"0x{arb_id:03X}")
