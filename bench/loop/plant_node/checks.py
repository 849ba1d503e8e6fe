"""What the plant accepts from the bus: only answers to the steps it emitted, once per step.

The plant knows which steps it emitted (``SIM_TIME``) and how often (the start-up handshake
repeats step 0). A frame of the flight software is plausible only when its ``STEP`` (resolved
against the last emitted step) is a step the plant emitted, and it does not answer that step
more often than the step was emitted. So:

* ``EDT_SWITCH_CMD`` (authenticated; its freshness is the same resolved step): applied only
  when it answers a step the plant emitted, the first answer to it, and a step newer than the
  last command applied (:meth:`PlantChecks.command`); an answer to an earlier step than the
  one just emitted is *late* (counted; applied at its arrival, as the flight software's
  latest word, unless a newer one was applied already); one answer too many is implausible.
  An answer to the *next* step, not emitted yet, is *early*: it could only come from a flight
  software that took a ``SIM_TIME`` the plant had not sent for the plant's (edt-fsw now
  authenticates ``SIM_TIME`` by its ``PLANT_AUTH``, so this is defence in depth); its MAC
  (freshness: that step) proves it is edt-fsw's own, so it is held (:meth:`PlantChecks.hold`, counted) and applied when the plant emits that step, instead
  of being lost and letting the watchdog take the switch. Any step further ahead resolves to
  one 2**16 steps back and fails its MAC;
* ``FSW_STATE_ANG``/``FSW_STATE_RATE``/``FSW_HEALTH``: stored beside the truth only for the step
  of the last accepted command, applied or late (the current step of the estimate pipeline:
  they follow their command on the bus), and only once; an
  estimate for an older step is late, one whose command never came is *unanchored* (both
  counted, not stored). A second frame claiming a row already filled makes the row untrusted:
  the row is cleared (NaN in ``truth.npz``) and the frame counted as implausible. The flight
  software may leave FSW_STATE_* out (before its estimate has converged): their rows stay NaN,
  and an FSW_STATE_* of a step whose FSW_HEALTH says ``CONVERGED = 0`` was not the flight
  software's: it is withdrawn from its row and counted (``withdrawn``, implausible); one that
  comes after its step's FSW_HEALTH (edt-fsw sends the health last) is implausible.

* ``FSW_PARAMS`` (the ground parameters edt-fsw's law used, for the GND node): like an
  estimate it belongs to the step of the last accepted command, verified by its ``FSW_AUTH``,
  for a step the plant emitted, once; the plant does nothing with it.

* ``GND_CMD`` (the GND node's ground command, for edt-fsw; authenticated): its 8-bit ``STEP``
  is resolved against the last emitted step (it names a ``SIM_TIME``, not a flight-software
  cycle); plausible for a step the plant emitted, once; the plant does nothing with it.

A frame under one of the plant's own IDs is foreign (``Receiver(produces=...)``).

Authentication comes first (:class:`EstimateAuth`): ``FSW_STATE_ANG``, ``FSW_STATE_RATE`` and
``FSW_HEALTH`` are each followed by edt-fsw's cryptographic PDU ``FSW_AUTH``
(:mod:`protocols.secured`); such a frame is held until its PDU verifies it, and only then
judged by the rules above and counter-checked. So a forged or replayed estimate can neither
reach ``truth.npz`` nor, by claiming a row twice, clear the real one. A candidate left behind
by a later verified frame of its kind is rejected as ``bad_mac`` (after a receive-queue
overflow it is counted apart: its PDU may have been what the kernel dropped); one whose PDU
did not come within a step is dropped as lost (``timed_out``): edt-fsw may have stopped
between the two.
"""
from __future__ import annotations

from protocols.secoc import full_step
from protocols.secured import HoldingPen

ESTIMATE_FRAMES = ("FSW_STATE_ANG", "FSW_STATE_RATE", "FSW_HEALTH")


class PlantChecks:
    """The plant's plausibility rules (see the module docstring).

    Parameters
    ----------
    codec : protocols.codec.Codec
        For the widths of the STEP signals.
    records : bench.loop.plant_node.records.StepRecords
        Where estimates are stored (a duplicate clears its row).
    """

    def __init__(self, codec, records):
        self.records = records
        self._bits = {name: next((s.bits for s in codec.spec(name).signals if s.name == "STEP"),
                                 None) for name in codec.names}
        self.emitted: dict[int, int] = {}                  # step -> SIM_TIME sends
        self.answers: dict[tuple[str, int], int] = {}      # (frame, step) -> accepted answers
        self.last_emitted = -1
        self.est_step = -1            # the step of the last accepted command
        self.last_applied = -1        # the step of the last command applied
        self.late = dict.fromkeys(("EDT_SWITCH_CMD",) + ESTIMATE_FRAMES, 0)
        self.unanchored = dict.fromkeys(ESTIMATE_FRAMES, 0)
        self.withdrawn = dict.fromkeys(ESTIMATE_FRAMES[:2], 0)
        self.early = 0                # commands for the next step, held until it is emitted
        self._held: tuple[object, int] | None = None    # (frame, step) of the held command

    def emitted_step(self, k: int) -> None:
        """The plant sent SIM_TIME of step ``k`` (again, in the handshake)."""
        self.emitted[k] = self.emitted.get(k, 0) + 1
        self.last_emitted = max(self.last_emitted, k)

    def step_of(self, frame) -> int | None:
        """The full step a frame's STEP names, resolved against the last emitted step (the
        narrow STEP of FSW_STATE_* against the step of the command before it)."""
        bits = self._bits.get(frame.name)
        if bits is None or "STEP" not in frame.signals:
            return None
        # GND_CMD's narrow STEP names a SIM_TIME step, not a cycle of the flight software
        narrow = bits < self._bits["SIM_TIME"] and frame.name != "GND_CMD"
        ref = self.est_step if narrow and self.est_step >= 0 else max(self.last_emitted, 0)
        if frame.name == "EDT_SWITCH_CMD":
            ref = self.last_emitted + 1           # a command may answer the next step (early)
        return full_step(frame.signals["STEP"], ref, bits)

    def freshness(self, frame) -> int:
        """Freshness of EDT_SWITCH_CMD's MAC: its step, resolved (-1 = none)."""
        step = self.step_of(frame)
        return -1 if step is None else step

    def check(self, frame) -> str | None:
        """Why the frame is implausible, or None (the receiver calls this before its counter
        check). A duplicate estimate clears its row."""
        step = self.step_of(frame)
        if step is None:
            return None
        if frame.name == "EDT_SWITCH_CMD" and step == self.last_emitted + 1:
            if self.answers.get((frame.name, step), 0):
                return f"a second early {frame.name} for step {step}"
            return None                           # early: held (see hold)
        if step not in self.emitted:
            return f"{frame.name} for step {step}, but the plant emitted up to {self.last_emitted}"
        if frame.name in self.withdrawn and self.answers.get(("FSW_HEALTH", step), 0) >= \
                self.answers.get(("EDT_SWITCH_CMD", step), 0):
            # edt-fsw sends a cycle's FSW_STATE_* after its command, before its FSW_HEALTH
            return f"{frame.name} for step {step} after that step's FSW_HEALTH"
        if self.answers.get((frame.name, step), 0) >= self.emitted[step]:
            if frame.name in ESTIMATE_FRAMES and 0 <= step < self.records.n:
                self.records.forget_estimate(frame.name, step)
            return f"a second {frame.name} for step {step}"
        return None

    def accepted(self, frame) -> int | None:
        """Count an accepted frame's answer; returns its step."""
        step = self.step_of(frame)
        if step is not None:
            self.answers[(frame.name, step)] = self.answers.get((frame.name, step), 0) + 1
        return step

    def command(self, step: int) -> bool:
        """True when an accepted command answering ``step`` is to be applied (see the module
        docstring). It anchors the estimate frames that follow it to its step either way."""
        self.est_step = max(self.est_step, step)
        if self.answers.get(("EDT_SWITCH_CMD", step), 0) != 1:
            return False
        if step < self.last_emitted:
            self.late["EDT_SWITCH_CMD"] += 1
        if step <= self.last_applied:
            return False
        self.last_applied = step
        return True

    def estimate(self, name: str, step: int) -> bool:
        """True when the estimate frame of ``step`` is stored (see the module docstring)."""
        if step == self.est_step:
            return self.answers.get((name, step), 0) == 1 and 0 <= step < self.records.n
        if step < self.est_step:
            self.late[name] += 1
        else:
            self.unanchored[name] += 1
        return False

    def health(self, step: int, signals: dict) -> None:
        """FSW_HEALTH of ``step`` stored: with ``CONVERGED = 0`` the step has no estimate, so an
        FSW_STATE_* stored for it is withdrawn."""
        if int(signals.get("CONVERGED", 1)) or not 0 <= step < self.records.n:
            return
        for name in self.withdrawn:
            if self.answers.get((name, step), 0):
                self.records.forget_estimate(name, step)
                self.withdrawn[name] += 1

    def hold(self, frame, step: int) -> bool:
        """Keep an accepted command for the step not emitted yet (True: held)."""
        if step <= self.last_emitted:
            return False
        self._held = (frame, step)
        self.early += 1
        return True

    def take_held(self, k: int):
        """The held command once step ``k`` is emitted: (frame, step) if it answers ``k``."""
        held, self._held = self._held, None
        return held if held is not None and held[1] == k else None

    def counts(self) -> dict:
        return {"late": dict(self.late), "unanchored": dict(self.unanchored),
                "withdrawn": dict(self.withdrawn), "early": {"EDT_SWITCH_CMD": self.early}}


class EstimateAuth:
    """The plant's side of the holding pen for the flight software's secured frames (module
    docstring; the holding, pairing, expiry and their accounting:
    :class:`protocols.secured.HoldingPen`). What is the plant's own: a PDU is resolved at the
    step :meth:`PlantChecks.step_of` names, and a verified frame must be of that step and pass
    :meth:`PlantChecks.check` before its counter check.

    Parameters
    ----------
    codec : protocols.codec.Codec
        With the run's key.
    checks : PlantChecks
        The plausibility rules a verified frame then passes (``check``, ``step_of``).
    drops : callable
        The plant bus's cumulative receive-queue overflow count (None: unknown).
    """

    def __init__(self, codec, checks: PlantChecks, drops=lambda: None):
        self.codec = codec
        self.checks = checks
        self.pen = HoldingPen(codec, drops, names=ESTIMATE_FRAMES + ("FSW_PARAMS",))
        self.timed_out = self.pen.timed_out     # per frame: held a step without its FSW_AUTH

    def defer(self, frame) -> bool:
        """The receiver's ``defer``: secured frames and their PDUs wait here."""
        return self.pen.holds(frame.name)

    def check(self, frame) -> str | None:
        """The receiver's ``check``: the plausibility of the frames that are not held."""
        return None if self.defer(frame) else self.checks.check(frame)

    def receive(self, msg, receiver):
        """One message off the plant's bus through ``receiver``: the frame to use (one the
        receiver passed, or a secured one its FSW_AUTH verified), else None."""
        frame = receiver.feed(msg)
        if frame is not None and self.defer(frame):
            frame = self.take(frame, receiver)
        return frame

    def take(self, frame, receiver):
        """Hold a candidate or pair a PDU; the verified, plausible, counter-checked frame a
        PDU authenticated, else None."""
        if not self.codec.is_crypto_pdu(frame.name):
            self.pen.hold(frame, receiver)
            return None
        match = self.pen.pair(frame, self.checks.step_of, receiver)
        if match.frame is None:
            return None
        name = match.frame.name
        why = self.checks.check(match.frame)
        if why is None and match.step != self.checks.step_of(match.frame):
            why = f"{name} of step {self.checks.step_of(match.frame)} authenticated for " \
                  f"step {match.step}"
        if why is not None:
            # authentic but implausible (a replay of this run's): neither counts as received
            self.pen.refuse_pair(match.frame, frame, receiver, why)
            return None
        self.pen.settle_earlier(match, receiver)
        receiver.admit(frame)           # its MAC's freshness, not a counter, rules out a repeat
        return receiver.settle(match.frame)

    def new_step(self, receiver) -> None:
        """The plant emits a step: candidates held for a whole step without their PDU go, as
        lost, not forged: edt-fsw may have stopped between a frame and its PDU (a crash, a
        hang). A forged one is refused all the same, and edt-fsw counts it (its own ID)."""
        self.pen.new_step(receiver)

    def counts(self) -> dict:
        return self.pen.counts()
