"""The catalogue's faults on the plant's transmit path, as send hooks.

Each class below is one :class:`bench.faults.hooks.SendHook` (the stages: ``silent``
before anything, ``signals`` before encoding, ``transmit`` on the wire) for one kind of
injection; :func:`hooks_for` makes the hooks of an :class:`bench.faults.spec.Injection`, and
:func:`wrap_plant` the physics faults (a cathode that stops emitting). A window is the steps
with ``at_s <= t_s < at_s + duration_s``; a one-shot fault acts on the first step at or after
``at_s``. Values go in as the DBC's physical units and the codec encodes them with
``saturate=True``, so a saturated reading is written as "beyond the range" and clipped by the
codec to the DBC's limit (this module knows no range or LSB).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import can
import numpy as np

from bench.faults.hooks import SendChain, SendHook

#: Tolerance of a window's end against float step times [s].
EPS_S = 1e-9
#: "beyond any range": the codec clips it to the DBC limit of the signal.
BEYOND_RANGE = 1e12


class Window:
    """The steps of ``[at_s, at_s + duration_s)`` (duration 0: the first step at or after)."""

    def __init__(self, at_s: float, duration_s: float):
        self.at_s, self.duration_s = at_s, duration_s
        self.fired = False

    def active(self, t_s: float) -> bool:
        if self.duration_s > 0:
            return self.at_s - EPS_S <= t_s < self.at_s + self.duration_s - EPS_S
        return t_s >= self.at_s - EPS_S and not self.fired


class _Hook(SendHook):
    def __init__(self, injection, frame: str | None = None):
        self.injection = injection
        self.window = Window(injection.at_s, injection.duration_s)
        self.frame = frame if frame is not None else injection.params.get("frame")


class Silent(_Hook):
    """``frame`` is not produced in the window (a silent sensor, no counter gap)."""

    def silent(self, name, t_s):
        if name == self.frame and self.window.active(t_s):
            self.acted("silent", t_s)
            return True
        return False


class TamFault(_Hook):
    """A TAM reading changed in the window: ``stuck``, ``saturated``, ``bias`` or ``noise``."""

    def __init__(self, injection, mode: str):
        super().__init__(injection, injection.params["tam"])
        self.mode = mode
        self.frozen: tuple | None = None
        p = injection.params
        self.rng = np.random.default_rng(p["seed"]) if mode == "noise" else None

    def signals(self, name, signals, t_s):
        if name != self.frame or not self.window.active(t_s):
            return signals
        out = dict(signals)
        axes = ("BX", "BY", "BZ")
        if self.mode == "stuck":
            if self.frozen is None:
                self.frozen = tuple(signals[a] for a in axes)
            out.update(zip(axes, self.frozen))
        elif self.mode == "saturated":
            out.update({a: math.copysign(BEYOND_RANGE, signals[a]) for a in axes})
            out["STATUS"] = "SATURATED"
        elif self.mode == "bias":
            out.update({a: signals[a] + self.injection.params["bias_nt"] for a in axes})
        else:
            sigma = self.injection.params["sigma_nt"]
            out.update({a: signals[a] + sigma * float(self.rng.standard_normal()) for a in axes})
        self.acted(self.mode, t_s)
        return out


class HkFault(_Hook):
    """EDT_HK in the window: the ammeter reads 0, and for a cathode fault CATHODE = FAULT."""

    def __init__(self, injection, cathode: bool):
        super().__init__(injection, "EDT_HK")
        self.cathode = cathode

    def signals(self, name, signals, t_s):
        if name != "EDT_HK" or not self.window.active(t_s):
            return signals
        out = dict(signals, CURRENT=0.0)
        if self.cathode:
            out["CATHODE"] = "FAULT"
        self.acted("cathode_fault" if self.cathode else "ammeter_zero", t_s)
        return out


class SimTimeJump(_Hook):
    """One SIM_TIME with ``jump_s`` added to its time (STEP unchanged)."""

    def signals(self, name, signals, t_s):
        if name != "SIM_TIME" or not self.window.active(t_s):
            return signals
        self.window.fired = True
        self.acted("jumped", t_s)
        jumped = signals["SIM_TIME_MS"] + int(round(self.injection.params["jump_s"] * 1000.0))
        return dict(signals, SIM_TIME_MS=max(jumped, 0))


class CounterFault(_Hook):
    """The sender's counter of ``frame`` repeats once at ``at_s`` and jumps by half its circle
    at ``at_s + duration_s`` (persistently: the sender carries on from the jumped value)."""

    def __init__(self, injection):
        super().__init__(injection)
        self.repeat = Window(injection.at_s, 0.0)
        self.jump = Window(injection.at_s + injection.duration_s, 0.0)
        self.codec = None

    def bind(self, codec):
        self.codec = codec

    def signals(self, name, signals, t_s):
        if name != self.frame:
            return signals
        modulus = 1 << self.codec.spec(name).counter_bits
        nxt = self.codec.next_counter(name)
        for win, what, counter in ((self.repeat, "repeated", nxt - 1),
                                   (self.jump, "jumped", nxt + modulus // 2)):
            if win.active(t_s):
                win.fired = True
                self.acted(what, t_s)
                return dict(signals, COUNTER=counter % modulus)
        return signals


def _copy(msg: can.Message, data: bytearray) -> can.Message:
    return can.Message(arbitration_id=msg.arbitration_id, is_extended_id=msg.is_extended_id,
                       dlc=msg.dlc, data=data, timestamp=msg.timestamp)


class BitFlip(_Hook):
    """One data bit (0..55, not the CRC byte) flipped in ``count`` frames, one per step."""

    def __init__(self, injection):
        super().__init__(injection)
        self.rng = np.random.default_rng(injection.params["seed"])
        self.last_t: float | None = None

    def transmit(self, name, msg, t_s):
        done = self.counts().get("flipped", 0)
        if name != self.frame or t_s < self.window.at_s - EPS_S or \
                done >= self.injection.params["count"] or t_s == self.last_t:
            return [(name, msg)]
        bit = int(self.rng.integers(0, 56))
        data = bytearray(msg.data)
        data[bit // 8] ^= 1 << (bit % 8)
        self.last_t = t_s
        self.acted("flipped", t_s)
        return [(name, _copy(msg, data))]


class Delay(_Hook):
    """The first ``frame`` at or after ``at_s`` held back for ``duration_s``, then sent at the
    start of the step it is due in (before that step's own frames)."""

    def __init__(self, injection):
        super().__init__(injection)
        self.held: tuple | None = None

    def transmit(self, name, msg, t_s):
        if name == self.frame and not self.window.fired and t_s >= self.window.at_s - EPS_S:
            self.window.fired = True
            self.held = (t_s + self.injection.duration_s, name, msg)
            self.acted("delayed", t_s)
            return []
        return [(name, msg)]

    def release(self, t_s):
        if self.held is not None and t_s >= self.held[0] - EPS_S:
            _due, name, msg = self.held
            self.held = None
            self.acted("released", t_s)
            return [(name, msg)]
        return []


class Reorder(_Hook):
    """In the window, ``frame`` goes out after its step's SIM_TIME instead of before it."""

    def __init__(self, injection):
        super().__init__(injection)
        self.held: list = []

    def transmit(self, name, msg, t_s):
        if name == self.frame and self.window.active(t_s):
            self.held.append((name, msg))
            self.acted("reordered", t_s)
            return []
        if name == "SIM_TIME" and self.held:
            out, self.held = [(name, msg)] + self.held, []
            return out
        return [(name, msg)]


class Duplicate(_Hook):
    """In the window, ``frame`` goes out twice (the same bytes)."""

    def transmit(self, name, msg, t_s):
        if name == self.frame and self.window.active(t_s):
            self.acted("duplicated", t_s)
            return [(name, msg), (name, msg)]
        return [(name, msg)]


def hooks_for(injection) -> list[SendHook]:
    """The send hooks of one injection ([] for faults that do not act on the plant's frames)."""
    n = injection.name
    simple = {"tam_sc_silent": lambda i: Silent(i, "TAM_SC"),
              "tam_tether_silent": lambda i: Silent(i, "TAM_TETHER"),
              "hk_lost": lambda i: Silent(i, "EDT_HK"),
              "tam_stuck": lambda i: TamFault(i, "stuck"),
              "tam_saturated": lambda i: TamFault(i, "saturated"),
              "tam_bias_step": lambda i: TamFault(i, "bias"),
              "tam_noise_burst": lambda i: TamFault(i, "noise"),
              "cathode_fault": lambda i: HkFault(i, cathode=True),
              "ammeter_fail": lambda i: HkFault(i, cathode=False),
              "sim_time_jump": SimTimeJump, "counter_fault": CounterFault, "bit_flip": BitFlip,
              "frame_delay": Delay, "frame_reorder": Reorder, "frame_duplicate": Duplicate}
    make = simple.get(n)
    return [make(injection)] if make is not None else []


class CathodeDown:
    """The plant with a hollow cathode that emits no electrons in the windows given: the
    circuit carries no current whatever the switch does (truth ``current_a`` = 0), while the
    truth's ``switch_closed`` stays the switch's own state."""

    def __init__(self, plant, windows: list[Window]):
        self.inner = plant
        self.windows = windows
        self.closed = bool(getattr(plant, "switch_closed", True))

    def _down(self) -> bool:
        t = float(getattr(self.inner, "t_s", 0.0))
        return any(w.active(t) for w in self.windows)

    def set_switch(self, closed: bool) -> None:
        self.closed = bool(closed)
        self.inner.set_switch(self.closed and not self._down())

    def truth(self) -> dict:
        tr = self.inner.truth()
        tr["switch_closed"] = self.closed
        tr["cathode_down"] = self._down()
        return tr

    def __getattr__(self, name):
        return getattr(self.inner, name)


def wrap_plant(plant, injections):
    """``plant`` wrapped for the physics faults among ``injections`` (or itself)."""
    windows = [Window(i.at_s, i.duration_s) for i in injections if i.name == "cathode_fault"]
    return CathodeDown(plant, windows) if windows else plant


@dataclass
class Faults:
    """The plant's side of a run's injected faults (``cfg["faults"]``, a list of injections).

    :attr:`chain` builds the send hooks once (:func:`hooks_for`);
    :meth:`wrap_plant` puts the physics faults around the plant (cathode).
    """

    injections: list = field(default_factory=list)
    _chain: SendChain | None = field(default=None, repr=False, compare=False)

    @property
    def chain(self) -> SendChain:
        if self._chain is None:
            self._chain = SendChain([h for inj in self.injections for h in hooks_for(inj)])
        return self._chain

    def wrap_plant(self, plant):
        """The plant, wrapped when an injected fault acts on its physics."""
        return wrap_plant(plant, self.injections)

    def reports(self) -> list[dict]:
        return self.chain.reports()

    @classmethod
    def from_config(cls, faults: list) -> "Faults":
        """From a resolved scenario's ``faults`` list (:func:`bench.faults.spec.from_json`)."""
        from bench.faults.spec import from_json
        return cls(injections=from_json(faults or []))
