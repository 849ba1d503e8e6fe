"""edt-fsw's receive rules: only authenticated, plausible frames move its state.

The plant sends, per step k, ``TAM_SC``, ``TAM_TETHER``, ``EDT_HK`` and ``SIM_TIME``, each
followed by its cryptographic PDU ``PLANT_AUTH`` (SecOC style, :mod:`protocols.secured`;
the measurement frames keep the flight TAM layout). :class:`FswGuard` is the ``check`` /
``defer`` / ``freshness`` trio the protocol receiver calls, plus what edt-fsw does with the
holding pen it shares with the plant and the recorder (:class:`protocols.secured.HoldingPen`:
holding, pairing, expiry and the accounting of what is never verified):

* ``SIM_TIME`` and the measurements are candidates (held before their counter check) until a
  ``PLANT_AUTH`` verifies them. A cycle starts only with an authenticated ``SIM_TIME``; a
  replayed one (another run's key, or an old step: the freshness is the step) never verifies,
  so it can neither be adopted nor take the counter. Candidates not followed by their PDU are
  rejected as ``bad_mac`` (unless this process lost frames: a PDU may have been lost).
* The authenticated ``SIM_TIME`` must then be the plant's next step
  (:class:`protocols.plausibility.StepClock`: time consistent with the step, the next step,
  step 0 again during the start-up handshake, a few ahead only after this process's receive
  queue overflowed); an implausible one (the plant's own clock fault) is rejected and
  counted, never adopted. The node gets the *full* step number in ``STEP``.
* At that ``SIM_TIME`` its measurements are paired with their PDUs at its step: a verified
  measurement of an older step (delayed, reordered) is implausible; of several verified ones
  of one kind for the step (a duplicate) the last that passes the counter check is used and
  the others are implausible. After a receive-queue overflow (``drops``) older ones are the
  plant's frames of a step whose ``SIM_TIME`` was lost: settled in order, not used.
* ``GND_CMD`` carries its own MAC; its plausibility is :class:`protocols.ground_cmd.CommandWindow`.
"""
from __future__ import annotations

from protocols.ground_cmd import FRAME as GROUND_FRAME, CommandWindow
from protocols.plausibility import StepClock
from protocols.secoc import full_step
from protocols.secured import HoldingPen

WINDOW_FRAMES = ("TAM_SC", "TAM_TETHER", "EDT_HK")
CRYPTO_PDU = "PLANT_AUTH"
#: Half the 16-bit STEP circle: a step is resolved to the nearest one with its low bits.
HALF_STEP_CIRCLE = 1 << 15


class FswGuard:
    """The flight software's authentication and plausibility rules (module docstring).

    Parameters
    ----------
    period_ms : float
        The plant's step [ms of simulation time].
    codec : protocols.codec.Codec
        With the run's key (to verify the plant's cryptographic PDUs).
    drops : callable, optional
        The bus's cumulative receive-queue overflow count (None: unknown).
    """

    def __init__(self, period_ms: float, codec, drops=lambda: None):
        self.clock = StepClock(period_ms)
        # losses judged since the last step: the measurements are all settled at each step
        self.pen = HoldingPen(codec, drops, since_arrival=False,
                              names=WINDOW_FRAMES + ("SIM_TIME",))
        self.pairing = self.pen.pairing       # its verified/unlinked counts
        self.after_loss = self.pen.after_loss  # held over a receive-queue overflow
        self._pdus: list = []                 # measurement PDUs since the last SIM_TIME
        self.contested = dict.fromkeys(WINDOW_FRAMES, 0)
        self.ground = CommandWindow()

    # ---- the receiver's hooks -----------------------------------------------------------
    def freshness(self, frame) -> int:
        """The receiver's ``freshness``: a ground command's step resolved against the clock."""
        if frame.name == GROUND_FRAME:
            return self.ground.full_step(frame.signals["STEP"], self.clock.step)
        return int(frame.signals.get("STEP", -1))

    def check(self, frame) -> str | None:
        """The receiver's ``check``: why ``frame`` is implausible, or None (SIM_TIME is
        judged once authenticated, in :meth:`take`)."""
        if frame.name == GROUND_FRAME:
            return self.ground.check(frame.signals, self.clock.step)
        return None

    @staticmethod
    def defer(frame) -> bool:
        """The receiver's ``defer``: the plant's frames wait for their PDUs."""
        return frame.name in WINDOW_FRAMES or frame.name in ("SIM_TIME", CRYPTO_PDU)

    # ---- the holding pen ----------------------------------------------------------------
    def take(self, frame, receiver):
        """A deferred frame: hold a candidate, or pair a PDU. Returns the SIM_TIME a PDU
        authenticated once it is plausible and passed its counter check, else None."""
        if frame.name != CRYPTO_PDU:
            self.pen.hold(frame, receiver)
            return None
        if self.pen.codec.link_of(frame) != "SIM_TIME":
            self._pdus.append(frame)          # paired at the step's SIM_TIME
            return None
        # the SIM_TIMEs held before the verified one are judged once it is admitted: a
        # replayed pair between a genuine SIM_TIME and its PLANT_AUTH must not condemn it
        match = self.pen.pair(frame, self._sim_time_reference, receiver)
        if match.frame is None:
            return None
        sim = match.frame
        why, k = self.clock.check(sim.signals["SIM_TIME_MS"], sim.signals["STEP"],
                                  lossy=self.pen.lossy())
        if why is None and k != match.step:
            why = f"SIM_TIME of step {k} authenticated for step {match.step}"
        if why is not None:
            # authentic but implausible (a replay of this run's, an old step's)
            self.pen.refuse_pair(sim, frame, receiver, why)
            return None
        self.pen.settle_earlier(match, receiver)
        receiver.admit(frame)
        return receiver.settle(sim)

    def _sim_time_reference(self, sim) -> int:
        """The step a SIM_TIME's PDU is resolved against: the step the candidate claims (its
        MAC then tells whether the plant sent it for that step; the clock judges it after),
        from its time, or -- a time inconsistent with its step -- its 16-bit STEP nearest the
        clock."""
        own = self.clock.full_step(sim.signals["SIM_TIME_MS"], sim.signals["STEP"])
        if own is not None:
            return own
        return full_step(int(sim.signals["STEP"]), (self.clock.step or 0) + HALF_STEP_CIRCLE,
                         16)

    def step(self, sim_time, receiver) -> tuple[list, int]:
        """An accepted SIM_TIME: adopt its step and choose its measurements (paired with their
        PDUs at that step, settled with ``receiver``); returns (the measurements, the step)."""
        k = self.clock.full_step(sim_time.signals["SIM_TIME_MS"], sim_time.signals["STEP"])
        self.clock.commit(k)
        lossy = self.pen.lossy()
        verified: dict[str, list] = {}
        # a measurement held before a verified one stays held for its own PDU (a replayed
        # pair between a genuine frame and its PDU must not condemn it); what no PDU
        # verified is judged by the expiry below
        for pdu in self._pdus:
            match = self.pen.pair(pdu, lambda _f: k, receiver)
            if match.frame is not None:
                verified.setdefault(match.frame.name, []).append((match.frame, match.step, pdu))
        self._pdus = []
        self.pen.expire(receiver, grace=0, names=WINDOW_FRAMES)   # the rest: never verified
        chosen = [self._choose(name, cands, receiver, lossy, k)
                  for name, cands in verified.items()]
        self.pen.mark()
        return [f for f in chosen if f is not None], k

    def _choose(self, name: str, cands: list, receiver, lossy: bool, k: int):
        """The measurement of step ``k`` among the verified candidates of one kind."""
        current = []
        for frame, step, pdu in cands:
            if step == k:
                receiver.admit(pdu)
                current.append(frame)
            elif lossy:
                # the plant's frame of a step whose SIM_TIME was lost here: keep the counter
                self.after_loss[name] += 1
                receiver.admit(pdu)
                receiver.settle(frame)
            else:
                self.pen.refuse_pair(frame, pdu, receiver, f"a {name} of step {step} at step {k}")
        if len(current) <= 1:
            return receiver.settle(current[0]) if current else None
        # the same step's frame twice (a duplicate): the last that passes the counter is used
        self.contested[name] += 1
        pick = None
        for frame in reversed(current):
            if pick is None and receiver.settle(frame) is not None:
                pick = frame
            elif frame is not pick:
                receiver.refuse(frame, "implausible", f"a second {name} in one step")
        return pick

    def counts(self) -> dict:
        return {"reanchors": self.clock.reanchors, "contested_steps": dict(self.contested),
                "held_over_a_loss": dict(self.after_loss),
                "crypto_pdus": self.pairing.counts()}
