"""Fault injection on the plant's transmit path: a chain of per-frame send hooks.

Every frame the plant sends passes through a :class:`SendChain` of :class:`SendHook` objects,
in order, before it reaches the bus. Three places to act:

* :meth:`SendHook.silent` — before anything: the producer does not produce the frame at all
  (a silent sensor; its rolling counter does not advance, so receivers see no gap);
* :meth:`SendHook.signals` — before encoding: change what the producer puts in the frame (a
  stuck, biased, noisy or saturated reading, a wrong status, a jumped clock, a counter that
  repeats or jumps); the codec then encodes it with a valid CRC, clipping to the DBC range;
* :meth:`SendHook.transmit` — on the wire, after encoding: pass the frame on, drop it (a loss:
  receivers see a counter gap), corrupt a copy, duplicate it, or hold it back and hand it out
  later from :meth:`SendHook.transmit` or :meth:`SendHook.release` (delay, reorder). It
  returns the frames to send *now* in place of the one it was given.

Each hook counts what it did and when (:meth:`SendHook.report`); ``plant_stats.json`` gets the
list under ``faults``. This module is the interface the loop imports (``bench.faults`` imports
no loop module); the catalogue's hooks, and :class:`bench.faults.send_hooks.Faults` that builds
a run's chain from its injections and wraps the plant for the faults of its physics, are in
:mod:`bench.faults.send_hooks`. The process-level faults live in the supervisor
(:mod:`bench.faults.process`).
"""
from __future__ import annotations

import can

#: (frame name, message) pairs leaving a hook.
Outgoing = list[tuple[str, can.Message]]


class SendHook:
    """One stage of the plant's transmit path; the defaults pass every frame on unchanged.

    ``t_s`` is the simulation time of the step the frame belongs to [s]. A hook made for an
    injection keeps it in :attr:`injection` and what it did in :attr:`counts_` (with the
    simulation times of its first and last action).
    """

    injection = None

    def bind(self, codec) -> None:
        """The codec of the plant (for hooks that read counters or ranges)."""

    def silent(self, name: str, t_s: float) -> bool:
        """True: the frame is not produced at all this step (checked before encoding)."""
        return False

    def signals(self, name: str, signals: dict, t_s: float) -> dict:
        """The signal values to encode in place of ``signals`` (DBC units)."""
        return signals

    def transmit(self, name: str, msg: can.Message, t_s: float) -> Outgoing:
        """The frames to send now in place of ``msg``: ``[]`` drops it."""
        return [(name, msg)]

    def release(self, t_s: float) -> Outgoing:
        """Frames held back that are due at the start of the step at ``t_s``."""
        return []

    def counts(self) -> dict[str, int]:
        """What this hook did so far, e.g. ``{"silent": 3}``."""
        return dict(getattr(self, "counts_", {}))

    def acted(self, what: str, t_s: float, n: int = 1) -> None:
        """Count ``n`` of ``what`` at simulation time ``t_s``."""
        c = self.__dict__.setdefault("counts_", {})
        c[what] = c.get(what, 0) + n
        span = self.__dict__.setdefault("span_s", [t_s, t_s])
        span[0], span[1] = min(span[0], t_s), max(span[1], t_s)

    def report(self) -> dict:
        """``{name, at_s, duration_s, counts, first_s, last_s}`` for ``plant_stats.json``."""
        inj = self.injection
        span = getattr(self, "span_s", [None, None])
        return {"name": inj.name if inj else type(self).__name__,
                "at_s": inj.at_s if inj else None,
                "duration_s": inj.duration_s if inj else None,
                "counts": self.counts(), "first_s": span[0], "last_s": span[1]}


class SendChain:
    """The hooks in order; frames pass through every one of them."""

    def __init__(self, hooks: list[SendHook] | tuple[SendHook, ...] = ()) -> None:
        self.hooks = list(hooks)

    def add(self, hook: SendHook) -> SendHook:
        """Append ``hook`` (after the existing ones); returns it."""
        self.hooks.append(hook)
        return hook

    def bind(self, codec) -> None:
        for hook in self.hooks:
            hook.bind(codec)

    def silent(self, name: str, t_s: float) -> bool:
        """True when any hook keeps the frame from being produced (every hook is asked, so
        each counts its own)."""
        return any([hook.silent(name, t_s) for hook in self.hooks])

    def signals(self, name: str, signals: dict, t_s: float) -> dict:
        for hook in self.hooks:
            signals = hook.signals(name, signals, t_s)
        return signals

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

    def reports(self) -> list[dict]:
        """One :meth:`SendHook.report` per hook made for an injection."""
        return [hook.report() for hook in self.hooks if hook.injection is not None]
