"""What a node may not judge after it lost frames: the loss horizon and :class:`Unjudged`.

A node judges a frame against what it heard before: its clock, its counters, the steps it saw
answered, the PDUs it holds for. When its receive queue overflows (the kernel's drop count,
stamped on each frame: :func:`protocols.bus.rx_drops`) that history has holes, and a frame
that looks forged, implausible, repeated or out of order may only be one whose context was
lost. Such a frame is still refused (never used) but counted as ``unjudged_after_loss``
(:data:`protocols.codec.UNJUDGED`), never as ``bad_mac``, ``implausible`` or a counter
anomaly, in two ways:

* the loss horizon (:class:`LossHorizon`): for :data:`LOSS_HORIZON_STEPS` steps (``tick``,
  once per step the node counts) from the step the drop count changed, every refusal for one
  of :data:`JUDGED_REASONS` is unjudged (what it would have been is kept in ``unjudged_as``);
* beyond the horizon a check can still say it cannot judge, with an :class:`Unjudged` why:
  the recorder's monitor for an answer to a step whose SIM_TIME it lost (an edt-fsw working
  through a backlog answers such steps long after the loss), the holding pen for a pair of a
  producer none of whose pairs verified since the loss
  (:meth:`protocols.secured.HoldingPen.desynced`).

Foreign and malformed frames (``foreign``, CRC, unknown ID ...) are judged by the frame alone
and stay what they are. A forger who overflows one observer's queue thus hides from that
observer only, and the run is not ``ok`` either way (the summary's ``recording_incomplete``).
"""
from __future__ import annotations

from typing import Callable

from protocols.codec import COUNTER_REASONS, UNJUDGED
from protocols.plausibility import MAX_STEP_GAP

#: Reasons that rest on what the node heard before (not on the frame alone).
JUDGED_REASONS = ("bad_mac", "implausible") + COUNTER_REASONS
#: Steps after a loss in which those reasons are not given: a loss can hide up to the
#: SIM_TIME counter's tolerated gap (:data:`protocols.plausibility.MAX_STEP_GAP`), so frames
#: naming a step that far back may still be judged against the holes; the step it is seen in
#: counts too.
LOSS_HORIZON_STEPS = MAX_STEP_GAP + 1


class Unjudged(str):
    """A check's answer (a ``why``) that says the frame cannot be judged: what its verdict
    rests on (a SIM_TIME, the producer's last frames) may be among the frames this node lost.
    A refusal with one is ``unjudged_after_loss`` whatever the horizon says."""

    __slots__ = ()


class LossHorizon:
    """The loss horizon of one node (module docstring).

    Parameters
    ----------
    drops : callable or None
        The drop count stamped on the last frame received (None, or returning None: unknown,
        never a loss).
    horizon : int
        :data:`LOSS_HORIZON_STEPS`.
    """

    def __init__(self, drops: Callable[[], int | None] | None, horizon: int = LOSS_HORIZON_STEPS):
        self._drops = drops
        self.horizon = int(horizon)
        self.ticks = 0                      # steps counted
        self._last = 0                      # the drop count last seen (a change: a loss)
        self._loss_tick: int | None = None  # the step of the last loss
        self.unjudged_as: dict[str, int] = dict.fromkeys(JUDGED_REASONS, 0)

    def drops(self) -> int | None:
        return self._drops() if self._drops is not None else None

    def tick(self) -> None:
        """One step of the node."""
        self.after_loss()
        self.ticks += 1

    def after_loss(self) -> bool:
        """True within the horizon: the drop count changed fewer than ``horizon`` steps ago."""
        drops = self.drops()
        if drops is not None and drops != self._last:
            self._last = drops
            self._loss_tick = self.ticks
        return self._loss_tick is not None and self.ticks - self._loss_tick < self.horizon

    def judge(self, reason: str, detail: str) -> tuple[str, str]:
        """The (reason, detail) a refusal is counted under: ``unjudged_after_loss`` for a
        :data:`JUDGED_REASONS` one within the horizon or with an :class:`Unjudged` detail."""
        if reason not in self.unjudged_as or not (isinstance(detail, Unjudged) or
                                                  self.after_loss()):
            return reason, detail
        self.unjudged_as[reason] += 1
        return UNJUDGED, f"would be {reason} ({detail})" + (
            "" if isinstance(detail, Unjudged) else
            f", but within {self.horizon} steps of a receive-queue overflow")


__all__ = ["JUDGED_REASONS", "LOSS_HORIZON_STEPS", "LossHorizon", "Unjudged"]
