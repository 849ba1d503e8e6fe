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
  (:meth:`bench.loop.recorder.Recorder` chooses; the others count as ``too_fast`` and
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
one the recorder missed. Loss is counted, not mistaken for a second producer.
"""
from __future__ import annotations

from collections import OrderedDict

from protocols.plausibility import MAX_STEP_GAP, StepClock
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
        self._contested: set[Slot] = set()
        self._bits = {name: next((s.bits for s in codec.spec(name).signals if s.name == "STEP"),
                                 None) for name in codec.names}
        self._full_bits = self._bits["SIM_TIME"]
        self._sender = {m.name: tuple(m.senders) for m in codec.db.messages}
        self._last_full: dict[tuple, int] = {}   # transmitter -> its last full-width STEP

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
            why, _k = self.clock.check(frame.signals["SIM_TIME_MS"], frame.signals["STEP"],
                                       lossy=self.lossy())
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
                if self._bits[name] == self._full_bits:
                    self._last_full[self._sender[name]] = slot[1]
            if name == "FSW_HEALTH" and not int(frame.signals.get("CONVERGED", 1)):
                for est in ESTIMATES:               # the FSW sends none while not converged
                    if self._answers.get((est, slot[1]), 0):
                        self._contested.add((est, slot[1]))
                        self.withdrawn[est] += 1

    def _new_step(self, k: int) -> None:
        self.clock.commit(k)
        self._drops_at_step = self._drops()
        self._emitted[k] = self._emitted.get(k, 0) + 1
        self._emitted.move_to_end(k)
        while len(self._emitted) > MEMORY_STEPS:
            old, _n = self._emitted.popitem(last=False)
            self._answers = {s: n for s, n in self._answers.items() if s[1] != old}
            self._contested = {s for s in self._contested if s[1] > old}
