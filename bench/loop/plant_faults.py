"""Fault injection on the plant's transmit path: a chain of per-frame send hooks.

Every frame the plant sends passes through a :class:`SendChain` of :class:`SendHook` objects,
in order, before it reaches the bus. Two places to act:

* :meth:`SendHook.silent` — before encoding: the producer does not produce the frame at all
  (a silent sensor; its rolling counter does not advance, so receivers see no gap);
* :meth:`SendHook.transmit` — on the wire, after encoding: pass the frame on, drop it (a loss:
  receivers see a counter gap), corrupt a copy, duplicate it, or hold it back and hand it out
  later from :meth:`SendHook.transmit` or :meth:`SendHook.release` (delay, reorder). It returns
  the frames to send *now* in place of the one it was given. Each hook counts what it did (:meth:`SendHook.counts`); the
chain sums the counts for ``plant_stats.json`` (``faults``).

Today's scenario faults (``[faults]`` in a scenario, :class:`Faults`) are two hooks:
:class:`DropWindow` (TAM_TETHER silent for a window of sim time) and :class:`CorruptCrc` (the
CRC byte of N frames flipped from a sim time on). The process-level faults (kill or pause
``edt-fsw``) live in the supervisor.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import can

#: (frame name, message) pairs leaving a hook.
Outgoing = list[tuple[str, can.Message]]


class SendHook:
    """One stage of the plant's transmit path; the defaults pass every frame on unchanged.

    Subclasses override :meth:`transmit` (and :meth:`release` if they hold frames back).
    ``t_s`` is the simulation time of the step the frame belongs to [s].
    """

    def silent(self, name: str, t_s: float) -> bool:
        """True: the frame is not produced at all this step (checked before encoding)."""
        return False

    def transmit(self, name: str, msg: can.Message, t_s: float) -> Outgoing:
        """The frames to send now in place of ``msg``: ``[]`` drops it."""
        return [(name, msg)]

    def release(self, t_s: float) -> Outgoing:
        """Frames held back that are due at the start of the step at ``t_s``."""
        return []

    def counts(self) -> dict[str, int]:
        """What this hook did so far, e.g. ``{"dropped": 3}``."""
        return {}


class SendChain:
    """The hooks in order; frames pass through every one of them."""

    def __init__(self, hooks: list[SendHook] | tuple[SendHook, ...] = ()) -> None:
        self.hooks = list(hooks)

    def add(self, hook: SendHook) -> SendHook:
        """Append ``hook`` (after the existing ones); returns it."""
        self.hooks.append(hook)
        return hook

    def silent(self, name: str, t_s: float) -> bool:
        """True when any hook keeps the frame from being produced (every hook is asked, so
        each counts its own)."""
        return any([hook.silent(name, t_s) for hook in self.hooks])

    def transmit(self, name: str, msg: can.Message, t_s: float) -> Outgoing:
        out: Outgoing = [(name, msg)]
        for hook in self.hooks:
            out = [pair for n, m in out for pair in hook.transmit(n, m, t_s)]
        return out

    def release(self, t_s: float) -> Outgoing:
        """Held frames due now; a frame released by one hook still passes the later ones."""
        out: Outgoing = []
        for i, hook in enumerate(self.hooks):
            for name, msg in hook.release(t_s):
                pending = [(name, msg)]
                for later in self.hooks[i + 1:]:
                    pending = [p for n, m in pending for p in later.transmit(n, m, t_s)]
                out += pending
        return out

    def counts(self) -> dict[str, int]:
        """The hooks' counts summed by key."""
        total: dict[str, int] = {}
        for hook in self.hooks:
            for key, n in hook.counts().items():
                total[key] = total.get(key, 0) + n
        return total


@dataclass
class DropWindow(SendHook):
    """``frame`` is not produced in the steps with ``at_s <= t_s < at_s + for_s`` (sim time):
    a sensor gone silent (no counter gap, unlike a frame lost on the bus)."""

    frame: str
    at_s: float
    for_s: float
    dropped: int = 0

    def silent(self, name, t_s):
        if name == self.frame and self.at_s <= t_s < self.at_s + self.for_s:
            self.dropped += 1
            return True
        return False

    def counts(self):
        return {"dropped": self.dropped}


@dataclass
class CorruptCrc(SendHook):
    """Flip the CRC byte (the last byte of every bench frame) of ``count`` frames ``frame``
    from sim time ``at_s`` on."""

    frame: str
    at_s: float
    count: int
    corrupted: int = 0

    def transmit(self, name, msg, t_s):
        if name == self.frame and t_s >= self.at_s and self.corrupted < self.count:
            data = bytearray(msg.data)
            data[-1] ^= 0xA5
            msg = can.Message(arbitration_id=msg.arbitration_id, is_extended_id=False,
                              dlc=msg.dlc, data=data, timestamp=msg.timestamp)
            self.corrupted += 1
        return [(name, msg)]

    def counts(self):
        return {"corrupted": self.corrupted}


@dataclass
class Faults:
    """The scenario's ``[faults]`` on the plant's side (sim times in s; bench/loop/scenario.py).

    A negative time disables a fault. :attr:`chain` builds the hooks once; ``dropped`` and
    ``corrupted`` read their counts.
    """

    drop_tam_tether_at_s: float = -1.0
    drop_tam_tether_for_s: float = 0.0
    corrupt_crc_frame: str = ""
    corrupt_crc_at_s: float = -1.0
    corrupt_crc_count: int = 0
    _chain: SendChain | None = field(default=None, repr=False, compare=False)

    @property
    def chain(self) -> SendChain:
        if self._chain is None:
            hooks: list[SendHook] = []
            if self.drop_tam_tether_at_s >= 0:
                hooks.append(DropWindow("TAM_TETHER", self.drop_tam_tether_at_s,
                                        self.drop_tam_tether_for_s))
            if self.corrupt_crc_frame and self.corrupt_crc_at_s >= 0:
                hooks.append(CorruptCrc(self.corrupt_crc_frame, self.corrupt_crc_at_s,
                                        self.corrupt_crc_count))
            self._chain = SendChain(hooks)
        return self._chain

    @property
    def dropped(self) -> int:
        return self.chain.counts().get("dropped", 0)

    @property
    def corrupted(self) -> int:
        return self.chain.counts().get("corrupted", 0)

    @classmethod
    def from_config(cls, fl: dict) -> "Faults":
        """From a resolved scenario's ``faults`` table."""
        return cls(drop_tam_tether_at_s=fl["drop_tam_tether_at_s"],
                   drop_tam_tether_for_s=fl["drop_tam_tether_for_s"],
                   corrupt_crc_frame=fl["corrupt_crc_frame"],
                   corrupt_crc_at_s=fl["corrupt_crc_at_s"],
                   corrupt_crc_count=fl["corrupt_crc_count"])
