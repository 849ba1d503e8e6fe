"""The recorder's judge of the whole bus: one producer per frame, once per step.

The supervisor's recorder is a passive third node: it sends nothing and sees every frame. On
a bus where each frame has one producer (the DBC's transmitter) and one cycle per simulation
step (its ``GenMsgCycleTime`` equals ``SIM_TIME``'s), a frame that is not the next of its kind
is evidence of a second producer or of a forged frame. :class:`BusMonitor` is the
``check``/``freshness`` pair a :class:`protocols.receiver.Receiver` calls for every decoded
frame (after its MAC, before its counter):

* ``SIM_TIME`` must be the plant's next step (:class:`protocols.plausibility.StepClock`);
* the plant's other frames (``TAM_SC``, ``TAM_TETHER``, ``EDT_HK``) once per step: they precede
  their ``SIM_TIME`` (their *slot* is its step), so they are candidates (:meth:`defer`) until
  it arrives, and of several of one kind the recorder keeps the last that passes the counter
  (:meth:`bench.loop.recorder.node.Recorder` chooses; the others count as ``too_fast`` and
  implausible);
* the flight software's frames answer a step the plant emitted (``STEP`` resolved against
  the last ``SIM_TIME``), at most as often as that step's ``SIM_TIME`` was sent (the start-up
  handshake repeats step 0), and not a step older than :data:`MEMORY_STEPS`; their slot is
  that step. ``FSW_STATE_*`` (a 4-bit ``STEP``) belong to their producer's current cycle:
  between the cycle's ``EDT_SWITCH_CMD`` and its ``FSW_HEALTH`` (the order edt-fsw sends).

A frame that breaks "once per cycle" counts in ``too_fast`` (frames faster than the DBC cycle
time) and *contests* its slot: one of the two frames was not its producer's, and nothing tells
which, so the recorder keeps neither (:meth:`BusMonitor.contested`). So does an estimate
(``FSW_STATE_*``) of a step whose ``FSW_HEALTH`` says the estimate had not converged (the
flight software does not send those). The authenticated frames' freshness is their ``STEP``
resolved against the last ``SIM_TIME`` step (the nearest step with those low bits).

When the kernel dropped frames from the recorder's receive queue since the last ``SIM_TIME``
(``drops``), a ``SIM_TIME`` may be missing: several plant frames of a kind before the next
``SIM_TIME`` are then all kept, and a flight-software frame up to
:data:`protocols.plausibility.MAX_STEP_GAP` steps ahead of the last ``SIM_TIME`` as answering
one the recorder missed. The steps the clock skipped across a loss are remembered (holes): a
flight-software frame answering one of them, however late (edt-fsw may work through a
backlog), and a SIM_TIME further ahead than that across a loss, are not judged
(:class:`protocols.receiver.Unjudged`: ``unjudged_after_loss``). Loss is counted, not
mistaken for a second producer.
"""
from __future__ import annotations

from collections import OrderedDict

from protocols.plausibility import MAX_STEP_GAP, StepClock
from protocols.loss import Unjudged
from protocols.secoc import full_step

PLANT_WINDOW_FRAMES = ("TAM_SC", "TAM_TETHER", "EDT_HK")
ESTIMATES = ("FSW_STATE_ANG", "FSW_STATE_RATE")
#: Steps whose SIM_TIME count the monitor remembers (older answers are implausible).
MEMORY_STEPS = 1024

Slot = tuple[str, int]


class BusMonitor:
    """Plausibility of every frame on the bench bus, as a passive listener sees it.

    Parameters
    ----------
    codec : protocols.codec.Codec
        The bench codec (for the STEP widths).
    step_s : float
        The plant's simulation step [s].
    drops : callable, optional
        The recorder's bus's cumulative receive-queue overflow count (None: unknown).
    """

    def __init__(self, codec, step_s: float = 1.0, drops=lambda: None):
        self.codec = codec
        self._drops = drops
        self._drops_at_step = None
        self.clock = StepClock(period_ms=step_s * 1000.0)
        self.too_fast = dict.fromkeys(codec.names, 0)
        self.withdrawn = dict.fromkeys(ESTIMATES, 0)
        self._window = frozenset(PLANT_WINDOW_FRAMES)
        self._emitted: OrderedDict[int, int] = OrderedDict()   # step -> SIM_TIMEs seen
        self._answers: dict[Slot, int] = {}
        self._answer_names: set[str] = set()     # the frame names of _answers' slots
        self._contested: set[Slot] = set()
        self._bits = {name: next((s.bits for s in codec.spec(name).signals if s.name == "STEP"),
                                 None) for name in codec.names}
        self._full_bits = self._bits["SIM_TIME"]
        self._sender = {m.name: tuple(m.senders) for m in codec.db.messages}
        self._last_full: dict[tuple, int] = {}   # transmitter -> its last full-width STEP
        self._holes: list[tuple[int, int]] = []   # steps skipped across a loss (first, last)

    @property
    def step(self) -> int:
        """The last adopted SIM_TIME step (-1 before the first)."""
        return -1 if self.clock.step is None else self.clock.step

    def slot(self, frame) -> Slot | None:
        """(frame name, step) a frame stands for; None for a frame without one."""
        name = frame.name
        if name == "SIM_TIME":
            k = self.clock.full_step(frame.signals["SIM_TIME_MS"], frame.signals["STEP"])
            return None if k is None else (name, k)
        if name in self._window:
            return name, self.step + 1
        bits = self._bits.get(name)
        if bits is None:
            return None
        if bits < self._full_bits and self._sender[name] in self._last_full:
            # A narrow STEP (FSW_STATE_*: 4 bits) belongs to the step of the frame with a full
            # STEP its producer sent before it (the cycle's EDT_SWITCH_CMD): at or before it.
            return name, full_step(frame.signals["STEP"], self._last_full[self._sender[name]],
                                   bits)
        # The nearest step with these low bits (a command may answer a SIM_TIME this
        # recorder lost, so it can be ahead of the last one seen).
        half = 1 << (bits - 1)
        ref = max(self.step, 0) + half - 1
        return name, max(ref - ((ref - int(frame.signals["STEP"])) % (1 << bits)), 0)

    def freshness(self, frame) -> int:
        """Freshness of an authenticated frame: its step resolved against the last SIM_TIME."""
        slot = self.slot(frame)
        return -1 if slot is None else slot[1]

    def contested(self, slot: Slot | None) -> bool:
        """True when a second frame claimed ``slot`` (or its estimate was withdrawn)."""
        return slot in self._contested

    def check(self, frame) -> str | None:
        """Why ``frame`` is implausible, or None (see the module docstring)."""
        name = frame.name
        if name == "SIM_TIME":
            lossy = self.lossy()
            why, k = self.clock.check(frame.signals["SIM_TIME_MS"], frame.signals["STEP"],
                                      lossy=lossy)
            if why is not None and lossy and k is not None and k > self.step:
                return Unjudged(why)         # the plant's clock, ahead across a longer loss
            return why
        slot = self.slot(frame)
        if name in self._window:
            return None                      # a candidate: the recorder chooses at SIM_TIME
        if slot is None:
            return None                      # a frame without a step: range checks only
        step = slot[1]
        if self._bits[name] < self._full_bits:
            why = self._in_cycle(name, step)
            if why is not None:
                return why
        emitted = self._emitted.get(step)
        if emitted is None and self.in_hole(step):
            return Unjudged(f"{name} for step {step}, whose SIM_TIME was among the frames "
                            f"this recorder lost")
        if emitted is None:
            if not (self.step < step <= self.step + MAX_STEP_GAP and self.lossy()):
                return f"{name} for step {step}, but the last SIM_TIME was step {self.step}"
            emitted = 1                      # its SIM_TIME was lost on the way here
        if self._answers.get(slot, 0) >= emitted:
            return self._contest(slot, f"{name} for step {step} more often than its SIM_TIME")
        return None

    def defer(self, frame) -> bool:
        """The receiver's ``defer``: the plant's measurement frames are candidates."""
        return frame.name in self._window

    def refused_candidate(self, name: str) -> None:
        """A candidate the recorder did not keep: a frame faster than its cycle."""
        self.too_fast[name] += 1

    def lossy(self) -> bool:
        """True when the kernel dropped frames for this recorder since the last SIM_TIME."""
        now = self._drops()
        return now is not None and now != self._drops_at_step

    def in_hole(self, step: int) -> bool:
        """True for a step the clock skipped across a loss (its SIM_TIME lost here)."""
        return any(lo <= step <= hi for lo, hi in self._holes)

    def _in_cycle(self, name: str, step: int) -> str | None:
        """Why a narrow-STEP frame is not part of its producer's current cycle (or None)."""
        current = self._last_full.get(self._sender[name])
        open_cycle = self._answers.get(("EDT_SWITCH_CMD", step), 0) > \
            self._answers.get(("FSW_HEALTH", step), 0)
        if current is None or (step == current and open_cycle):
            return None
        if self.lossy():
            return None                      # its cycle's other frames may have been lost here
        return f"{name} for step {step} outside its producer's cycle (step {current})"

    def _contest(self, slot: Slot, why: str) -> str:
        self.too_fast[slot[0]] += 1
        self._contested.add(slot)
        return why

    def commit(self, frame) -> None:
        """Count an accepted frame (it passed :meth:`check` and the counter)."""
        name = frame.name
        if name == "SIM_TIME":
            self._new_step(self.slot(frame)[1])
        elif name not in self._window:
            slot = self.slot(frame)
            if slot is not None:
                self._answers[slot] = self._answers.get(slot, 0) + 1
                self._answer_names.add(slot[0])
                if self._bits[name] == self._full_bits:
                    self._last_full[self._sender[name]] = slot[1]
            if name == "FSW_HEALTH" and not int(frame.signals.get("CONVERGED", 1)):
                for est in ESTIMATES:               # the FSW sends none while not converged
                    if self._answers.get((est, slot[1]), 0):
                        self._contested.add((est, slot[1]))
                        self.withdrawn[est] += 1

    def _new_step(self, k: int) -> None:
        last = self.clock.step
        if last is not None and k > last + 1 and self.lossy():
            self._holes.append((last + 1, k - 1))
            self._holes = [h for h in self._holes if h[1] > k - MEMORY_STEPS]
        self.clock.commit(k)
        self._drops_at_step = self._drops()
        self._emitted[k] = self._emitted.get(k, 0) + 1
        self._emitted.move_to_end(k)
        while len(self._emitted) > MEMORY_STEPS:
            old, _n = self._emitted.popitem(last=False)
            for name in self._answer_names:    # the old step's slots (not a scan of all)
                self._answers.pop((name, old), None)
            self._contested = {s for s in self._contested if s[1] > old}


class FrameAuth:
    """The recorder's side of the holding pen: secured frames wait for their cryptographic PDU.

    ``SIM_TIME``, the measurements and the estimates are each followed by their producer's PDU
    (``PLANT_AUTH``/``FSW_AUTH``). The holding, pairing, expiry and their accounting are the
    pen's (:class:`protocols.secured.HoldingPen`: candidates not followed by their PDU within
    a step are ``bad_mac`` -- the plant's; edt-fsw's are lost, ``timed_out``; counted apart
    after a receive-queue overflow). What is the recorder's own: a candidate's PDU is resolved
    at the step its slot names, and a verified frame becomes one the :class:`BusMonitor`
    judges only at that step (a measurement of an older step -- delayed, reordered -- is
    implausible; after a receive-queue overflow a newer one is the plant's and kept);
    everything refused is handed back by :meth:`rejected` for ``bus_rejected.log``.

    Parameters
    ----------
    codec : protocols.codec.Codec
        With the run's key.
    monitor : BusMonitor
        The plausibility a verified frame then passes.
    drops : callable
        The recorder's bus's cumulative receive-queue overflow count (None: unknown).
    """

    def __init__(self, codec, monitor: BusMonitor, drops=lambda: None):
        from protocols.secured import HoldingPen

        self.codec = codec
        self.monitor = monitor
        self._rejected: list = []
        self.pen = HoldingPen(codec, drops,
                              dropped=lambda _frame, msg: self._rejected.append(msg))

    def defer(self, frame) -> bool:
        """The receiver's ``defer``: secured frames and PDUs wait here."""
        return self.pen.holds(frame.name)

    def check(self, frame) -> str | None:
        """The receiver's ``check``: the monitor's, for the frames that are not held."""
        return None if self.defer(frame) else self.monitor.check(frame)

    def rejected(self) -> list:
        """The messages refused since the last call (for bus_rejected.log)."""
        out, self._rejected = self._rejected, []
        return out

    def take(self, frame, msg, receiver):
        """Hold a candidate, or pair a PDU: ``(message, frame, PDU message)`` of the frame it
        verified once that frame is plausible (its counter is the caller's), else None."""
        if not self.codec.is_crypto_pdu(frame.name):
            self.pen.hold(frame, receiver, msg)
            return None
        match = self.pen.pair(frame, self._reference, receiver)
        if match.frame is None:
            self._rejected.append(msg)
            return None
        cand, cand_msg = match.frame, match.tag
        why = self._wrong_step(cand, match.step) or self.monitor.check(cand)
        if why is not None:
            # authentic but implausible (a replay of this run's): neither is its producer's now
            self.pen.refuse_pair(cand, frame, receiver, why, pdu_label="PDU")
            self._rejected += [cand_msg, msg]
            return None
        self.pen.settle_earlier(match, receiver)
        receiver.admit(frame)           # its MAC's freshness, not a counter, rules out a repeat
        return cand_msg, cand, msg

    def _reference(self, frame) -> int | None:
        """The step a candidate's PDU STEP is resolved against (its nearest at or before)."""
        m = self.monitor
        if frame.name == "SIM_TIME":        # the step it claims (the MAC says if truly)
            own = m.clock.full_step(frame.signals["SIM_TIME_MS"], frame.signals["STEP"])
            return own if own is not None else \
                full_step(int(frame.signals["STEP"]), max(m.step, 0) + (1 << 15), 16)
        if m.defer(frame):                  # the nearest step: half the 8-bit circle ahead
            return m.step + (1 << 7)
        slot = m.slot(frame)
        return None if slot is None else slot[1]

    def _wrong_step(self, frame, step: int) -> str | None:
        """Why a verified frame's step is not the one its slot names (None: it is)."""
        m = self.monitor
        if frame.name == "SIM_TIME":
            own = m.clock.full_step(frame.signals["SIM_TIME_MS"], frame.signals["STEP"])
            return None if own is None or own == step else \
                f"SIM_TIME of step {own} authenticated for step {step}"
        expected = m.step + 1 if m.defer(frame) else m.slot(frame)[1]
        if step == expected or (m.defer(frame) and step > expected and m.lossy()):
            return None
        if m.defer(frame) and step == m.step == 0:
            return None                     # the start-up handshake repeats step 0
        return f"a {frame.name} of step {step} in the slot of step {expected}"

    def new_step(self, receiver, everything: bool = False) -> None:
        """A SIM_TIME was adopted: candidates held a whole step without their PDU go (at the
        end of the run: all)."""
        self.pen.new_step(receiver, grace=0 if everything else 1)

    def counts(self) -> dict:
        return self.pen.counts()
