"""Pairing authentic frames with their cryptographic PDUs (SecOC "secured I-PDU collection").

``SIM_TIME``, the measurement frames and the estimate frames travel unchanged (the flight TAM
layout has no room for a MAC); each is followed by a cryptographic PDU of its transmitter
(``PLANT_AUTH``/``FSW_AUTH``: message linker, the step's low 8 bits, a 40-bit truncated
HMAC-SHA256 over the frame's ID, DLC, data and full step; :mod:`protocols.secoc`). A receiver
holds every authentic frame (a *candidate*) until a cryptographic PDU verifies it, and uses
only verified ones. :class:`Pairing` pairs them; :class:`HoldingPen` (below) is the holding
pen around it that edt-fsw, the plant and the recorder share. The pairing rules:

* a cryptographic PDU verifies the first held candidate of its link (in arrival order) whose
  MAC matches at the PDU's step (its 8-bit ``STEP`` resolved against the receiver's reference
  step, :func:`protocols.secoc.full_step`): that candidate is authentic, of that step;
* the candidates of that link held *before* the verified one were not followed by their PDU
  (the producer sends it right after each frame), so they are not the producer's (forged,
  replayed under another key or step, or altered) -- unless the receiver lost frames (a full
  receive queue), when the PDU may have been the one lost. They are judged only once the
  receiver has accepted the verified frame (:meth:`HoldingPen.settle_earlier`, every caller):
  an old authentic pair replayed between a genuine frame and its PDU verifies, is refused
  as implausible, and leaves the genuine frame held for its own PDU;
* a PDU that verifies none of the held candidates of its link is forged (``bad_mac``); one
  that finds no candidate of its link at all is *unlinked*: its frame was lost or corrupted
  on the way (a CRC error, a fault injected), which is loss, not forgery, so it is counted
  apart (:attr:`Pairing.unlinked`) and changes nothing;
* a node holds at most :data:`MAX_HELD` candidates per frame: a flood of frames without PDUs
  cannot grow its memory (the oldest is given back, to be refused).

Replay: a frame recorded in another run fails its PDU's MAC (another key); one of this run at
an older step fails it too (the freshness is the step), so neither is ever verified, whatever
its CRC and counter.

:class:`HoldingPen` is the receiver side built on it, the one place where edt-fsw
(:class:`firmware_sim.rx_guard.FswGuard`), the plant (``bench.loop.plant_node.checks.EstimateAuth``)
and the recorder (``bench.loop.recorder.bus_monitor.FrameAuth``) hold, pair, expire and account: each
caller keeps only what is its own (the reference step of a PDU, what a verified frame is
then checked against, what it does with it). Its accounting, with a
:class:`protocols.receiver.Receiver`:

* a candidate not followed by its PDU (left behind by a verified one, pushed out beyond
  :data:`MAX_HELD`, or held a whole step) is ``bad_mac`` ("not followed by its PLANT_AUTH"),
  unless the receive queue overflowed since (:meth:`HoldingPen.lost`): then its PDU may be
  what the kernel dropped, so it is ``unjudged_after_loss`` (and in ``after_loss``) and its
  PDU counts as lost;
* a candidate of a producer that may stop between a frame and its PDU
  (:data:`TIMEOUT_IS_LOSS`: edt-fsw, a crash or a hang) held a whole step is lost
  (``timed_out``), not forged; the plant's are ``bad_mac`` (a later step shows it went on);
* a PDU that verifies none of the held candidates of its link is ``bad_mac`` ("verifies no
  held ...") unless the queue overflowed (then ``unjudged_after_loss``: its frame may be
  among the lost); one that finds none is lost (``unlinked``);
* after an overflow, a producer's pairs are not judged (``unjudged_after_loss``, not
  ``bad_mac``) until one of its pairs verifies again (:meth:`HoldingPen.desynced`): what its
  freshness is resolved against (its last frames, the steps the node saw) may have holes;
* an authentic but implausible frame (a replay of this run's, an old step's) is refused with
  its PDU (:meth:`HoldingPen.refuse_pair`), so that neither counts as its producer's.

Pure logic; the drop count comes in as a callable, the verdicts go out to the receiver. The
drop count must be the one stamped on the last frame received (:func:`protocols.bus.rx_drops`),
not the kernel's count now: a reader behind its queue would otherwise see a loss still ahead
of it as one behind, and a loss behind it as none once it marked a step.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Callable, NamedTuple, Protocol

from protocols import secoc
from protocols.loss import Unjudged

#: Candidates held per frame name at most (several steps' worth of a forger's frames).
MAX_HELD = 32
#: Cryptographic PDUs whose producer may stop between a frame and its PDU (edt-fsw: a crash,
#: a hang): their frames held a whole step without one are lost (``timed_out``), not forged.
TIMEOUT_IS_LOSS = frozenset({"FSW_AUTH"})


class Verdicts(Protocol):
    """What a :class:`HoldingPen` tells its receiver (:class:`protocols.receiver.Receiver`
    is one): each settled frame refused for a reason, unjudged after a loss, or lost; and each
    step counted."""

    def refuse(self, frame, reason: str, detail: str) -> None: ...

    def unjudged(self, frame, detail: str) -> None: ...

    def lose(self, name: str) -> None: ...

    def tick(self) -> None: ...


class Held(NamedTuple):
    """One candidate held by :class:`Pairing`: the frame and what its caller held with it."""
    frame: Any
    tag: Any


class PenTag(NamedTuple):
    """What :class:`HoldingPen` holds with a candidate (the :class:`Held` tag it gives
    :class:`Pairing`): the caller's own tag, the pen's step count and the receive-queue drop
    count at the candidate's arrival (None: not judged since arrival)."""
    tag: Any
    step: int
    drops: int | None


@dataclass
class Match:
    """What one cryptographic PDU verified.

    Attributes
    ----------
    frame : Frame or None
        The candidate it verified (None: none).
    tag : object
        What the caller held with that candidate (e.g. the raw message).
    step : int or None
        The full step the MAC verified (the candidate's freshness).
    earlier : list of Held
        Candidates of the same link held before ``frame``: dropped unverified by
        :meth:`Pairing.pair` without ``keep_earlier``, else still held (the caller settles
        them).
    """

    frame: Any = None
    tag: Any = None
    step: int | None = None
    earlier: list = field(default_factory=list)


class Pairing:
    """Candidates held until a cryptographic PDU verifies them (see the module docstring).

    Parameters
    ----------
    codec : protocols.codec.Codec
        With the run's key.
    max_held : int
        Candidates held per frame name at most.
    """

    def __init__(self, codec, max_held: int = MAX_HELD):
        self.codec = codec
        self.max_held = int(max_held)
        self._held: dict[str, list[Held]] = {}
        self.unlinked: dict[str, int] = {}
        self.verified: dict[str, int] = {}

    def secured(self, name: str) -> bool:
        """True for a frame that a cryptographic PDU authenticates."""
        return self.codec.secured_by(name) is not None

    def hold(self, frame, tag=None) -> list[Held]:
        """Hold a candidate; returns the candidates pushed out (beyond ``max_held``)."""
        held = self._held.setdefault(frame.name, [])
        held.append(Held(frame, tag))
        out = held[:-self.max_held] if len(held) > self.max_held else []
        del held[:len(out)]
        return out

    def holding(self, name: str) -> int:
        """Candidates of frame ``name`` held now."""
        return len(self._held.get(name, ()))

    def first_tag(self, name: str, default=None):
        """The tag of the oldest candidate of ``name`` held (``default`` when none is)."""
        held = self._held.get(name)
        return held[0].tag if held else default

    def pair(self, pdu, reference: Callable[[Any], int | None],
             keep_earlier: bool = False) -> Match:
        """Verify the held candidates of ``pdu``'s link with it (see the module docstring).

        ``reference(candidate)``: the step the PDU's 8-bit STEP is resolved against for that
        candidate (its full step is the nearest at or before it); None: cannot tell yet.
        ``keep_earlier``: the candidates before the verified one stay held (``earlier`` lists
        them) until the caller settles them (:meth:`drop_first`).
        """
        name = self.codec.link_of(pdu)
        held = self._held.get(name, [])
        bits = self.codec.signal(pdu.name, secoc.FRESHNESS_SIGNAL).bits
        lo = int(pdu.signals[secoc.FRESHNESS_SIGNAL])
        for i, (frame, tag) in enumerate(held):      # Held
            ref = reference(frame)
            if ref is None or ref < 0:
                continue
            step = secoc.full_step(lo, ref, bits)
            if step >= 0 and self.codec.verify_pdu(pdu, frame, step):
                earlier = held[:i]
                del held[i if keep_earlier else 0:i + 1]
                self.verified[name] = self.verified.get(name, 0) + 1
                return Match(frame, tag, step, earlier)
        if not held:
            self.unlinked[name] = self.unlinked.get(name, 0) + 1
        return Match()

    def drop_first(self, name: str, n: int) -> list[Held]:
        """Remove and return the first ``n`` held candidates of ``name``."""
        held = self._held.get(name, [])
        out = held[:n]
        del held[:n]
        return out

    def expire_by(self, old: Callable[[Any], bool], names=None) -> list[Held]:
        """Remove and return the held candidates (of ``names``, in that order; None: all)
        whose tag ``old(tag)`` says are expired, in arrival order per name."""
        out = []
        for name in list(self._held) if names is None else names:
            held = self._held.get(name)
            if not held:
                continue
            out += [h for h in held if old(h.tag)]
            held[:] = [h for h in held if not old(h.tag)]
        return out

    def counts(self) -> dict:
        """``verified`` and ``unlinked`` PDUs per linked frame name."""
        return {"verified": dict(self.verified), "unlinked": dict(self.unlinked)}


class HoldingPen:
    """A receiver's secured frames held until their PDU verifies them, and the accounting of
    those that never are (see the module docstring).

    Each candidate is held with the caller's tag, the step count and the drop count at its
    arrival. The caller calls :meth:`new_step` (or :meth:`expire`, then :meth:`mark`) once
    per step it adopts.

    Parameters
    ----------
    codec : protocols.codec.Codec
        With the run's key.
    drops : callable
        The bus's cumulative receive-queue overflow count (None: unknown, never a loss).
        Compared for a change, not for growth.
    since_arrival : bool
        True: a loss is judged since the candidate arrived or since the last step, whichever
        is earlier (a candidate held across a step keeps its loss). False: since the last
        step only, and before the first step any known drop count reads as a loss (the node
        cannot yet tell; edt-fsw, whose measurement candidates never outlive a step).
    names : iterable of str
        Frame names whose ``after_loss`` and ``timed_out`` counts start at 0 (the summary
        keys; other names are added when first counted).
    dropped : callable, optional
        ``dropped(frame, tag)`` for every candidate the pen gives up unverified (``bad_mac``,
        ``after_loss`` or ``timed_out``), e.g. to log it.
    max_held : int
        Candidates held per frame name at most.
    """

    def __init__(self, codec, drops=lambda: None, *, since_arrival: bool = True, names=(),
                 dropped: Callable[[Any, Any], None] | None = None, max_held: int = MAX_HELD):
        self.codec = codec
        self.pairing = Pairing(codec, max_held)
        self._drops = drops
        self._since_arrival = bool(since_arrival)
        self._drops_at = drops() if since_arrival else None   # at the last step
        self._dropped = dropped
        self.steps = 0                    # steps so far: a candidate's age
        self.after_loss = dict.fromkeys(names, 0)
        self.timed_out = dict.fromkeys(names, 0)
        self._start = drops()
        self._verified_at: dict[str, int | None] = {}   # PDU name -> drops at its last pair
        # the frames it takes, once (every receiver asks for every frame, several times)
        self._holds = frozenset(n for n in codec.names
                                if codec.secured_by(n) is not None or codec.is_crypto_pdu(n))

    def holds(self, name: str) -> bool:
        """True for a frame this pen takes: a secured frame or a cryptographic PDU."""
        return name in self._holds

    def hold(self, frame, receiver: Verdicts, tag=None) -> None:
        """Hold a candidate (those pushed out beyond ``max_held`` are settled as unverified)."""
        arrival = self._drops() if self._since_arrival else None
        for old in self.pairing.hold(frame, PenTag(tag, self.steps, arrival)):
            self._unverified(old, receiver)

    def pair(self, pdu, reference: Callable[[Any], int | None], receiver: Verdicts) -> Match:
        """Verify the held candidates of ``pdu``'s link with it (:meth:`Pairing.pair`); a PDU
        that verified none is settled here. Returns the match, with the caller's tags; a
        verified PDU and its frame are the caller's to admit or refuse (:meth:`refuse_pair`).

        The candidates held before the verified one stay held until the caller has judged the
        verified frame: it calls :meth:`settle_earlier` when it admits it (before its next
        ``pair``), and nothing when it refuses it as implausible; what is left is judged by
        its own PDU or by :meth:`expire`. So an authentic but old pair (a replay of this
        run's) sent between a genuine frame and its PDU does not condemn the genuine frame
        (measured before: verify's SEC-05 replays at steps 40-44 cost edt-fsw those 5 steps,
        their SIM_TIMEs refused as "not followed by their PLANT_AUTH", 1 run in 4)."""
        match = self.pairing.pair(pdu, reference, keep_earlier=True)
        if match.frame is None:
            name = self.codec.link_of(pdu)
            if not self.pairing.holding(name):
                receiver.lose(pdu.name)     # unlinked: its frame was lost on the way
            elif self.lost(self.pairing.first_tag(name).drops) or self.desynced(pdu.name):
                receiver.unjudged(pdu, f"verifies no held {name}, after a receive-queue "
                                  f"overflow (its {name} may be among the lost)")
            else:
                receiver.refuse(pdu, "bad_mac", f"verifies no held {name}")
            return match
        self._verified_at[pdu.name] = self._drops()
        match.tag = match.tag.tag           # the caller's own tag, out of the PenTag
        return match

    def settle_earlier(self, match: Match, receiver: Verdicts) -> None:
        """The verified frame of :meth:`pair` was admitted: the candidates held before it
        were not followed by their PDU (still the first held: call it before the next pair)."""
        if not match.earlier:
            return
        for old in self.pairing.drop_first(match.frame.name, len(match.earlier)):
            self._unverified(old, receiver)
        match.earlier = [Held(h.frame, h.tag.tag) for h in match.earlier]

    @staticmethod
    def refuse_pair(frame, pdu, receiver, why: str, pdu_label: str | None = None) -> None:
        """An authentic but implausible frame: it and its PDU are refused, so that neither
        counts as received from its producer (``pdu_label``: the PDU's name in the detail)."""
        receiver.refuse(frame, "implausible", why)
        detail = f"the {pdu_label or pdu.name} of a refused {frame.name}"
        receiver.refuse(pdu, "implausible", Unjudged(detail) if isinstance(why, Unjudged)
                        else detail)

    def expire(self, receiver: Verdicts, grace: int = 1, names=None) -> None:
        """Count a step, and settle the candidates (of ``names``; None: all) that have already
        been held over ``grace`` steps before it without their PDU: lost (``timed_out``) for a
        producer of :data:`TIMEOUT_IS_LOSS`, else unverified. ``grace`` 1: held a whole step;
        0: every candidate held now."""
        self.steps += 1
        receiver.tick()                     # the receiver's loss horizon counts steps too
        limit = self.steps - grace
        for old in self.pairing.expire_by(lambda t: t.step < limit, names):
            frame = old.frame
            pdu = self.codec.secured_by(frame.name)
            if pdu not in TIMEOUT_IS_LOSS:
                self._unverified(old, receiver)
                continue
            if self._dropped is not None:
                self._dropped(frame, old.tag.tag)
            self.timed_out[frame.name] = self.timed_out.get(frame.name, 0) + 1
            receiver.lose(pdu)

    def mark(self) -> None:
        """Note the drop count at a step: losses are judged from here."""
        self._drops_at = self._drops()

    def new_step(self, receiver: Verdicts, grace: int = 1, names=None) -> None:
        """A step was adopted: :meth:`expire`, then :meth:`mark`."""
        self.expire(receiver, grace, names)
        self.mark()

    def lossy(self) -> bool:
        """True when the kernel dropped frames since the last step (:meth:`mark`)."""
        now = self._drops()
        return now is not None and now != self._drops_at

    def lost(self, drops_then=None) -> bool:
        """True when frames were dropped since the last step, or (``since_arrival``) since the
        drop count was ``drops_then`` (a candidate's arrival)."""
        now = self._drops()
        return now is not None and (now != self._drops_at or
                                    (self._since_arrival and now != drops_then))

    def desynced(self, pdu: str) -> bool:
        """True when frames were dropped since a pair of ``pdu``'s producer last verified (or
        since the start): what this node resolves that producer's freshness against (its
        last frames, the steps it saw) may have holes, so a pair that does not verify is not
        evidence of forgery until one verifies again."""
        now = self._drops()
        return now is not None and now != self._verified_at.get(pdu, self._start)

    def _unverified(self, held: Held, receiver: Verdicts) -> None:
        """A candidate not followed by its PDU: bad_mac, or loss after an overflow."""
        frame, (tag, _step, drops_then) = held        # Held(frame, PenTag)
        if self._dropped is not None:
            self._dropped(frame, tag)
        pdu = self.codec.secured_by(frame.name)
        if self.lost(drops_then) or self.desynced(pdu):   # its PDU may be among the lost
            self.after_loss[frame.name] = self.after_loss.get(frame.name, 0) + 1
            receiver.unjudged(frame, f"not followed by its {pdu}, after a receive-queue "
                              f"overflow (the {pdu} may be among the lost)")
            receiver.lose(pdu)
            return
        receiver.refuse(frame, "bad_mac", f"not followed by its {pdu}")

    def counts(self) -> dict:
        """``after_loss``, ``timed_out`` and the pairing's ``verified``/``unlinked`` counts."""
        return {"after_loss": dict(self.after_loss), "timed_out": dict(self.timed_out),
                **self.pairing.counts()}
