"""The receive path: decode, authenticate, judge, check the rolling counter; count every reject.

``Receiver.feed(msg)`` returns a :class:`~protocols.codec.Frame` only for a frame that passed
every check; anything else is counted under one reason (see
:data:`protocols.codec.REJECT_REASONS`) and the frame name, and ``None`` comes back. A rejected
frame is never returned, so it can never be used as a measurement.

The checks, in order (the first failing one names the reason):

1. ``foreign``: the frame's ID is one this node produces (``produces``): a bus object never
   hears its own frames (udp_host, SocketCAN), so another node sent it;
2. decoding (:meth:`protocols.codec.Codec.decode`: frame type, ID, DLC, CRC, ranges);
3. ``bad_mac``: an authenticated frame (:mod:`protocols.secoc`) whose MAC fails for the
   freshness the node supplies (``freshness(frame)``), or that no key can verify;
4. ``implausible``: the node's own judgement (``check(frame)`` returns why, or None);
5. the rolling counter (below).

Only a frame that passed 1-4 reaches the counter check, so a forged or replayed frame can never
take over a counter (the genuine sender's next frame would then look like a repeat). A node
that must choose among several candidates for one slot (``defer(frame)`` True) gets them back
before step 5 and settles the one it chose with :meth:`Receiver.settle` (the others with
:meth:`Receiver.refuse`), so that the candidate that arrived first cannot take the counter.

Counter policy (see :mod:`protocols.e2e` for the table): the first frame of an ID is accepted;
delta 1 is accepted; a gap of 2..max_delta is accepted and counted in ``gaps`` and
``lost_frames`` (the data is fresh and CRC-checked; dropping it would only add to the loss); a
repeat (delta 0) is rejected as ``counter_repeat``; a larger delta is rejected as
``counter_jump`` (a late, out-of-order frame or a gap too long to tell apart). After a
``counter_jump`` the receiver re-synchronises when the next frame follows the rejected one
(counted in ``resyncs``), so a sender that restarts costs exactly one frame.

Loss: with ``drops`` (the kernel's drop count stamped on the last frame received,
:func:`protocols.bus.rx_drops`), a frame that follows a receive-queue overflow since its ID's
last accepted frame cannot be judged by its counter (any delta, a repeat too, is what a loss of
that many frames looks like): it is accepted, the counter re-anchored on it and counted in
``reanchored_after_loss`` (and the fewest frames the counter allows in ``lost_frames``: a
repeat, a whole turn of it), never as a counter anomaly. A frame a node could not judge at all
(its PDU, or what its plausibility rests on, may be among the lost: :mod:`protocols.secured`)
is counted under ``unjudged_after_loss`` (:meth:`Receiver.unjudged`), never as forged.

Anything a node would refuse as ``bad_mac``, ``implausible`` or a counter anomaly within the
loss horizon, or with an :class:`~protocols.loss.Unjudged` why, is ``unjudged_after_loss``
instead (:mod:`protocols.loss`).
"""
from __future__ import annotations

import logging
import time
from collections import deque
from typing import Callable, Protocol

import can

from protocols.codec import COUNTER_REASONS, REJECT_REASONS, UNJUDGED, Codec, Frame, FrameError
from protocols.e2e import CounterCheck, check_counter
from protocols.loss import JUDGED_REASONS, LOSS_HORIZON_STEPS, LossHorizon, Unjudged

#: Distinct unknown IDs remembered in ``stats()["unknown_ids"]`` (the rest go under "other").
MAX_UNKNOWN_IDS = 32
#: Reject lines kept per reason, the first ones (``stats()["first_rejects"]``).
FIRST_PER_REASON = 5


class Freshness(Protocol):
    """The node's freshness of a frame: the full step its MAC is checked with."""

    def __call__(self, frame: Frame) -> int: ...


class PlausibilityCheck(Protocol):
    """The node's own judgement of a decoded, authenticated frame: why it is implausible,
    or None."""

    def __call__(self, frame: Frame) -> str | None: ...


class Deferral(Protocol):
    """True: hand the frame back before its counter check (a candidate the node settles
    later, e.g. a secured frame waiting for its PDU)."""

    def __call__(self, frame: Frame) -> bool: ...


class DropCount(Protocol):
    """The kernel's receive-queue drop count stamped on the last frame (None: unknown)."""

    def __call__(self) -> int | None: ...


class _CounterState:
    __slots__ = ("last", "candidate", "drops")

    def __init__(self) -> None:
        self.last: int | None = None
        self.candidate: int | None = None
        self.drops: int | None = None      # the drop count at the last accepted frame


class Receiver:
    """Stateful, exception-free receive path for the bench bus.

    Parameters
    ----------
    codec : Codec, optional
        The codec to decode with (a fresh one by default).
    max_delta : int, optional
        Largest counter gap still accepted; default half the counter circle minus one
        (7 for the 4-bit counters, 127 for the 8-bit one).
    logger : logging.Logger, optional
        Where reject lines go (level WARNING). None: not logged, only counted.
    log_interval_s : float
        At most one reject line per reason per this many seconds; the line after a quiet
        period says how many were suppressed.
    clock : callable
        Monotonic clock for the log rate limit (injected for tests).
    produces : iterable of str
        Frame names this node sends; any frame under their IDs is rejected as ``foreign``.
    freshness : Freshness, optional
        ``freshness(frame) -> int``: the full step an authenticated frame's MAC is checked
        with (default: its STEP signal as it is).
    check : PlausibilityCheck, optional
        ``check(frame) -> str | None``: why a decoded, authenticated frame is implausible.
    defer : Deferral, optional
        ``defer(frame) -> bool``: hand the frame back before its counter check (a candidate);
        the caller settles it later.
    drops : DropCount, optional
        The kernel's drop count stamped on the last frame received (None: unknown): a
        counter is not judged across a loss, nor is anything within the loss horizon (module
        docstring).
    loss_horizon : int
        Steps (:meth:`tick`) after a loss in which :data:`JUDGED_REASONS` are not given.

    Attributes
    ----------
    rejects : dict[str, int]
        Rejected frames per reason (every reason present, zeros included).
    rejects_by_frame : dict[str, dict[str, int]]
        Rejected frames per frame name (``"?"`` for IDs not in the DBC) and reason.
    accepted : dict[str, int]
        Accepted frames per frame name.
    gaps, lost_frames : dict[str, int]
        Accepted frames that followed a counter gap, and the frames the gaps imply were lost.
    resyncs : dict[str, int]
        Counter re-synchronisations after a ``counter_jump``.
    reanchored_after_loss : dict[str, int]
        Frames accepted without a counter verdict: the queue overflowed since their ID's last
        accepted frame.
    unjudged_as : dict[str, int]
        The ``unjudged_after_loss`` frames by the reason they would have had without the loss
        (None of them counts as that reason).
    recent : collections.deque
        The last 20 reject lines (for summaries), independent of the log rate limit.
    first : dict[str, list[str]]
        The first :data:`FIRST_PER_REASON` reject lines of each reason (``stats()``
        ``first_rejects``): what a verdict rests on, kept when a flood fills ``recent``.
    """

    def __init__(self, codec: Codec | None = None, *, max_delta: int | None = None,
                 logger: logging.Logger | None = None, log_interval_s: float = 1.0,
                 clock: Callable[[], float] = time.monotonic, produces=(),
                 freshness: Freshness | None = None,
                 check: PlausibilityCheck | None = None,
                 defer: Deferral | None = None,
                 drops: DropCount | None = None,
                 loss_horizon: int = LOSS_HORIZON_STEPS) -> None:
        self.codec = codec if codec is not None else Codec()
        self.produces = frozenset(produces)
        self._own_ids = {self.codec.frame_id(name): name for name in self.produces}
        self.freshness = freshness
        self.check = check
        self.defer = defer
        self.loss = LossHorizon(drops, loss_horizon)
        self.unjudged_as = self.loss.unjudged_as
        self.max_delta = max_delta
        self.logger = logger
        self.log_interval_s = float(log_interval_s)
        self._clock = clock
        self.rejects: dict[str, int] = dict.fromkeys(REJECT_REASONS, 0)
        self.rejects_by_frame: dict[str, dict[str, int]] = {}
        self.accepted: dict[str, int] = dict.fromkeys(self.codec.names, 0)
        self.gaps: dict[str, int] = dict.fromkeys(self.codec.names, 0)
        self.lost_frames: dict[str, int] = dict.fromkeys(self.codec.names, 0)
        self.resyncs: dict[str, int] = dict.fromkeys(self.codec.names, 0)
        self.reanchored_after_loss: dict[str, int] = dict.fromkeys(self.codec.names, 0)
        self.unknown_ids: dict[str, int] = {}
        self.recent: deque[str] = deque(maxlen=20)
        self.first: dict[str, list[str]] = {}
        self._counters = {name: _CounterState() for name in self.codec.names}
        self._bits = {name: self.codec.spec(name).counter_bits for name in self.codec.names}
        self._last_log: dict[str, float] = {}
        self._suppressed: dict[str, int] = {}

    # -- the receive path ---------------------------------------------------------------
    def feed(self, msg: can.Message | None) -> Frame | None:
        """Check one message; return the frame if accepted, else None (never raises).

        ``None`` in (a ``bus.recv`` timeout) gives ``None`` out and counts nothing, so a loop
        can read ``frame = rx.feed(bus.recv(timeout))``.
        """
        if msg is None:
            return None
        own = self._own_ids.get(getattr(msg, "arbitration_id", None))
        if own is not None and not getattr(msg, "is_extended_id", False):
            self._reject("foreign", own, "a frame under this node's own ID, sent by another")
            return None
        try:
            frame = self.codec.decode(msg)
        except FrameError as exc:
            name = exc.frame_name or self._id_label(msg)
            self._reject(exc.reason, name, exc.detail)
            return None
        except Exception as exc:  # noqa: BLE001 - the receive loop must survive any input
            self._reject("decode_error", self._id_label(msg), f"{type(exc).__name__}: {exc}")
            return None
        try:
            if self.codec.authenticated(frame.name) and not self._mac_ok(frame):
                return None
            if self.check is not None:
                why = self.check(frame)
                if why is not None:
                    self._reject("implausible", frame.name, why)
                    return None
            if self.defer is not None and self.defer(frame):
                return frame
            return self._check_counter(frame)
        except Exception as exc:  # noqa: BLE001
            self._reject("decode_error", frame.name, f"{type(exc).__name__}: {exc}")
            return None

    def _mac_ok(self, frame: Frame) -> bool:
        if not self.codec.has_key:
            self._reject("bad_mac", frame.name, "no key to verify it (give the run's key file)")
            return False
        fresh = self.freshness(frame) if self.freshness is not None else \
            int(frame.signals.get("STEP", -1))
        if fresh < 0 or not self.codec.verify(frame, fresh):
            self._reject("bad_mac", frame.name, f"MAC {frame.mac:#x} does not match "
                         f"(freshness {fresh})")
            return False
        return True

    def _check_counter(self, frame: Frame) -> Frame | None:
        state = self._counters[frame.name]
        bits = self._bits[frame.name]
        outcome, delta = check_counter(state.last, frame.counter, bits, self.max_delta)
        drops = self.loss.drops()
        if outcome in (CounterCheck.REPEAT, CounterCheck.JUMP) and drops is not None and \
                state.last is not None and drops != state.drops:
            # frames of this ID may be among those the kernel dropped: no verdict; as lost,
            # the fewest the counter allows (a repeat: a whole turn of it)
            self.reanchored_after_loss[frame.name] += 1
            self.gaps[frame.name] += 1
            self.lost_frames[frame.name] += (delta - 1) % (1 << bits)
            outcome = CounterCheck.OK
        if outcome is CounterCheck.REPEAT:
            self._reject("counter_repeat", frame.name, f"counter {frame.counter} again")
            return None
        if outcome is CounterCheck.JUMP:
            if state.candidate is not None and \
                    check_counter(state.candidate, frame.counter, bits)[0] is CounterCheck.OK:
                self.resyncs[frame.name] += 1
            else:
                state.candidate = frame.counter
                self._reject("counter_jump", frame.name,
                             f"counter {state.last} -> {frame.counter} (delta {delta})")
                return None
        elif outcome is CounterCheck.GAP:
            self.gaps[frame.name] += 1
            self.lost_frames[frame.name] += delta - 1
        state.last = frame.counter
        state.candidate = None
        state.drops = drops
        self.accepted[frame.name] += 1
        return frame

    def settle(self, frame: Frame) -> Frame | None:
        """The counter check of a deferred candidate: the frame if accepted, else None."""
        return self._check_counter(frame)

    def admit(self, frame: Frame) -> Frame:
        """Count a deferred frame accepted without a counter check (a verified cryptographic
        PDU: its MAC's freshness, the step, already rules out a repeat)."""
        self.accepted[frame.name] += 1
        return frame

    def lose(self, name: str) -> None:
        """Count a frame of ``name`` lost, known otherwise than by a counter gap (a PDU whose
        frame was lost, or one the kernel dropped: :mod:`protocols.secured`)."""
        self.lost_frames[name] = self.lost_frames.get(name, 0) + 1

    def unjudged(self, frame: Frame, detail: str) -> None:
        """Count a frame this node could not judge because it lost frames around it (not
        used; :data:`protocols.codec.UNJUDGED`)."""
        self._reject(UNJUDGED, frame.name, detail)

    def tick(self) -> None:
        """One step of this node (for the loss horizon): call it once per step it counts."""
        self.loss.tick()

    def after_loss(self) -> bool:
        """True within the loss horizon (:meth:`protocols.loss.LossHorizon.after_loss`)."""
        return self.loss.after_loss()

    def refuse(self, frame: Frame, reason: str, detail: str) -> None:
        """Count a deferred candidate as rejected (e.g. ``implausible``); the detail names
        the frame's STEP when it has one (``first_rejects`` then says which step)."""
        step = frame.signals.get("STEP")
        if step is not None and not isinstance(detail, Unjudged):
            detail = f"{detail}; STEP {step}"
        self._reject(reason, frame.name, detail)

    def forget(self, name: str | None = None) -> None:
        """Drop the counter history (of one frame, or all): the next frame counts as first.

        Call it when a sender is known to restart, e.g. a new run.
        """
        for key in ([name] if name else list(self._counters)):
            self._counters[key] = _CounterState()

    # -- bookkeeping ----------------------------------------------------------------------
    @staticmethod
    def _id_label(msg) -> str:
        try:
            if msg.is_error_frame:
                return "error_frame"
            return f"0x{msg.arbitration_id:08X}x" if msg.is_extended_id else \
                f"0x{msg.arbitration_id:03X}"
        except Exception:  # noqa: BLE001 - not even a can.Message
            return "?"

    def _reject(self, reason: str, name: str, detail: str) -> None:
        reason, detail = self.loss.judge(reason, detail)
        self.rejects[reason] = self.rejects.get(reason, 0) + 1
        key = name if name in self.accepted else "?"
        per = self.rejects_by_frame.setdefault(key, {})
        per[reason] = per.get(reason, 0) + 1
        if key == "?" and reason in ("unknown_id", "extended_id"):
            if name in self.unknown_ids or len(self.unknown_ids) < MAX_UNKNOWN_IDS:
                self.unknown_ids[name] = self.unknown_ids.get(name, 0) + 1
            else:
                self.unknown_ids["other"] = self.unknown_ids.get("other", 0) + 1
        line = f"rejected {name}: {reason} ({detail})" if detail else f"rejected {name}: {reason}"
        self.recent.append(line)
        first = self.first.setdefault(reason, [])
        if len(first) < FIRST_PER_REASON:
            first.append(line)
        if self.logger is not None:
            self.log_reject(reason, line)

    def log_reject(self, reason: str, line: str) -> None:
        """Log one short line per reject, at most one per reason per ``log_interval_s``."""
        now = self._clock()
        last = self._last_log.get(reason)
        if last is not None and now - last < self.log_interval_s:
            self._suppressed[reason] = self._suppressed.get(reason, 0) + 1
            return
        self._last_log[reason] = now
        suppressed = self._suppressed.pop(reason, 0)
        if suppressed:
            line = f"{line} [+{suppressed} more {reason} suppressed]"
        self.logger.warning("%s", line)

    @property
    def accepted_total(self) -> int:
        return sum(self.accepted.values())

    @property
    def rejected_total(self) -> int:
        return sum(self.rejects.values())

    def stats(self) -> dict:
        """A JSON-able summary: accepted, rejects per reason and per frame, counter health."""
        return {
            "accepted_total": self.accepted_total,
            "rejected_total": self.rejected_total,
            "accepted": dict(self.accepted),
            "rejects": dict(self.rejects),
            "rejects_by_frame": {k: dict(v) for k, v in self.rejects_by_frame.items()},
            "counter": {
                "gaps": dict(self.gaps),
                "lost_frames": dict(self.lost_frames),
                "resyncs": dict(self.resyncs),
                "reanchored_after_loss": dict(self.reanchored_after_loss),
                "repeats": self.rejects["counter_repeat"],
                "jumps": self.rejects["counter_jump"],
            },
            "unknown_ids": dict(self.unknown_ids),
            "unjudged_as": dict(self.unjudged_as),
            "first_rejects": {k: list(v) for k, v in self.first.items()},
        }


__all__ = ["Receiver", "Unjudged", "COUNTER_REASONS", "REJECT_REASONS", "JUDGED_REASONS",
           "LOSS_HORIZON_STEPS"]
