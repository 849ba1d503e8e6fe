"""Pairing authentic frames with their cryptographic PDUs (SecOC "secured I-PDU collection").

``SIM_TIME``, the measurement frames and the estimate frames travel unchanged (the flight TAM
layout has no room for a MAC); each is followed by a cryptographic PDU of its transmitter
(``PLANT_AUTH``/``FSW_AUTH``: message linker, the step's low 8 bits, a 40-bit truncated
HMAC-SHA256 over the frame's ID, DLC, data and full step; :mod:`protocols.secoc`). A receiver
holds every authentic frame (a *candidate*) until a cryptographic PDU verifies it, and uses
only verified ones. :class:`Pairing` is that holding pen, shared by edt-fsw, the plant and the
recorder; each decides what a pairing means for its own state. Its rules:

* a cryptographic PDU verifies the first held candidate of its link (in arrival order) whose
  MAC matches at the PDU's step (its 8-bit ``STEP`` resolved against the receiver's reference
  step, :func:`protocols.secoc.full_step`): that candidate is authentic, of that step;
* the candidates of that link held *before* the verified one were not followed by their PDU
  (the producer sends it right after each frame), so they are not the producer's (forged,
  replayed under another key or step, or altered) -- unless the receiver lost frames (a full
  receive queue), when the PDU may have been the one lost;
* a PDU that verifies none of the held candidates of its link is forged (``bad_mac``); one
  that finds no candidate of its link at all is *unlinked*: its frame was lost or corrupted
  on the way (a CRC error, a fault injected), which is loss, not forgery, so it is counted
  apart (:attr:`Pairing.unlinked`) and changes nothing;
* a node holds at most :data:`MAX_HELD` candidates per frame: a flood of frames without PDUs
  cannot grow its memory (the oldest is given back, to be refused).

Replay: a frame recorded in another run fails its PDU's MAC (another key); one of this run at
an older step fails it too (the freshness is the step), so neither is ever verified, whatever
its CRC and counter. Pure logic; no I/O.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Callable

from protocols import secoc

#: Candidates held per frame name at most (several steps' worth of a forger's frames).
MAX_HELD = 32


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
    earlier : list of (Frame, object)
        Candidates of the same link held before ``frame``, now dropped unverified.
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
        self._held: dict[str, list[tuple[Any, Any]]] = {}
        self.unlinked: dict[str, int] = {}
        self.verified: dict[str, int] = {}

    def secured(self, name: str) -> bool:
        """True for a frame that a cryptographic PDU authenticates."""
        return self.codec.secured_by(name) is not None

    def hold(self, frame, tag=None) -> list[tuple[Any, Any]]:
        """Hold a candidate; returns the (frame, tag) pairs pushed out (beyond ``max_held``)."""
        held = self._held.setdefault(frame.name, [])
        held.append((frame, tag))
        out = held[:-self.max_held] if len(held) > self.max_held else []
        del held[:len(out)]
        return out

    def holding(self, name: str) -> int:
        """Candidates of frame ``name`` held now."""
        return len(self._held.get(name, ()))

    def first_tag(self, name: str, default=None):
        """The tag of the oldest candidate of ``name`` held (``default`` when none is)."""
        held = self._held.get(name)
        return held[0][1] if held else default

    def pair(self, pdu, reference: Callable[[Any], int | None]) -> Match:
        """Verify the held candidates of ``pdu``'s link with it (see the module docstring).

        ``reference(candidate)``: the step the PDU's 8-bit STEP is resolved against for that
        candidate (its full step is the nearest at or before it); None: cannot tell yet.
        """
        name = self.codec.link_of(pdu)
        held = self._held.get(name, [])
        bits = self.codec.signal(pdu.name, secoc.FRESHNESS_SIGNAL).bits
        lo = int(pdu.signals[secoc.FRESHNESS_SIGNAL])
        for i, (frame, tag) in enumerate(held):
            ref = reference(frame)
            if ref is None or ref < 0:
                continue
            step = secoc.full_step(lo, ref, bits)
            if step >= 0 and self.codec.verify_pdu(pdu, frame, step):
                earlier = held[:i]
                del held[:i + 1]
                self.verified[name] = self.verified.get(name, 0) + 1
                return Match(frame, tag, step, earlier)
        if not held:
            self.unlinked[name] = self.unlinked.get(name, 0) + 1
        return Match()

    def expire(self, older_than) -> list[tuple[Any, Any]]:
        """Remove and return the held candidates whose tag is below ``older_than`` (tags are
        then numbers: e.g. the step count when the candidate arrived)."""
        return self.expire_by(lambda tag: tag < older_than)

    def expire_by(self, old: Callable[[Any], bool]) -> list[tuple[Any, Any]]:
        """Remove and return the held candidates whose tag ``old(tag)`` says are expired."""
        out = []
        for held in self._held.values():
            out += [(f, t) for f, t in held if old(t)]
            held[:] = [(f, t) for f, t in held if not old(t)]
        return out

    def take(self, names=None) -> list[tuple[Any, Any]]:
        """Remove and return every held candidate (of ``names``), in arrival order per name."""
        out = []
        for name in list(self._held) if names is None else names:
            out += self._held.pop(name, [])
        return out

    def counts(self) -> dict:
        """``verified`` and ``unlinked`` PDUs per linked frame name."""
        return {"verified": dict(self.verified), "unlinked": dict(self.unlinked)}
