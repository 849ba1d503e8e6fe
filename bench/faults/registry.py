"""The shape of a catalogue entry (:class:`FaultSpec`) and of its parameters (:class:`Param`).

The entries themselves are in :mod:`bench.faults.catalogue`; this module only says what an
entry holds, so the catalogue reads as a table.
"""
from __future__ import annotations

import difflib
import math
from dataclasses import dataclass, field
from typing import Any

from bench.errors import BenchError

#: Where a fault acts, in the order the docs list them.
LAYERS = {
    "sensor": "a sensor reading, before the frame is encoded (plant transmit path)",
    "frame": "a frame on the plant's transmit path, after encoding",
    "plant": "the plant's physics",
    "process": "a process of the run (the supervisor signals, kills or restarts it)",
    "link": "the bus interface itself",
    "storage": "the run folder",
    "attack": "a third node on the bus (edt-bench inject, started by the supervisor)",
}


_KIND = {int: "an integer", float: "a number", str: "a string"}


@dataclass(frozen=True)
class Param:
    """One fault parameter of a scenario table (``bit_flip = { count = 5 }``)."""

    default: Any
    help: str
    choices: tuple | None = None
    lo: float | None = None
    hi: float | None = None

    def check(self, fault: str, name: str, value: Any, where: str) -> Any:
        label = f"faults.{fault}.{name}"
        if self.choices is not None:
            if value not in self.choices:
                raise BenchError(f"{where}: {label} must be one of "
                                 f"{', '.join(repr(c) for c in self.choices)} (got {value!r})")
            return value
        kind = type(self.default)
        if kind is float and isinstance(value, int) and not isinstance(value, bool):
            value = float(value)
        if isinstance(value, bool) or not isinstance(value, kind):
            raise BenchError(f"{where}: {label} must be {_KIND[kind]} (got {value!r})")
        if isinstance(value, float) and not math.isfinite(value):
            raise BenchError(f"{where}: {label} must be finite (got {value!r})")
        if self.lo is not None and not self.lo <= value <= self.hi:
            raise BenchError(f"{where}: {label} must be in {self.lo:g}..{self.hi:g} "
                             f"(got {value:g})")
        return value


@dataclass(frozen=True)
class FaultSpec:
    """One catalogue entry: what is injected, the reaction it must produce, its bound.

    Attributes
    ----------
    name : str
        The catalogue name (``--fault NAME``, a ``[faults]`` key).
    layer : str
        One of :data:`LAYERS`.
    injected : str
        What the bench does, in one or two sentences.
    reaction : str
        The expected reaction with its bound, as the docs print it; ``{...}`` fields are
        filled from :attr:`bound` so that the text and the check use the same numbers.
    test : str
        The HIL test that asserts it (``hil_tests/FILE.py::NAME``).
    at_s : float
        Default start [s of simulation time].
    duration_s : float
        Default duration (0 for a one-shot fault, see :attr:`has_duration`).
    duration : str
        What the duration means and its unit, e.g. ``"silent for, s (sim)"``.
    duration_range : (float, float)
        Allowed durations [s].
    params : dict[str, Param]
        The fault's own parameters (scenario tables only).
    bound : dict[str, float]
        The numbers of the bound (seconds of simulation time unless named otherwise).
    bus_related : bool
        It exercises the bus (the receivers' checks, the link), not only the plant.
    vcan_test : str
        The test that runs it on SocketCAN vcan0 in the micro-VM (``make test-vcan``), or ""
        when it runs on udp_host only.
    needs : str
        What the machine must allow (e.g. root for a network namespace), or "".
    """

    name: str
    layer: str
    injected: str
    reaction: str
    test: str
    at_s: float = 60.0
    duration_s: float = 0.0
    duration: str = ""
    duration_range: tuple = (0.0, 0.0)
    params: dict = field(default_factory=dict)
    bound: dict = field(default_factory=dict)
    bus_related: bool = False
    needs: str = ""
    vcan_test: str = ""

    @property
    def has_duration(self) -> bool:
        return bool(self.duration)

    def reaction_text(self) -> str:
        """:attr:`reaction` with the numbers of :attr:`bound` filled in."""
        return self.reaction.format(**self.bound)

    def check_params(self, given: dict, where: str) -> dict:
        """Every parameter, defaults filled in; BenchError for an unknown or bad one."""
        out = {}
        for name in given:
            if name not in self.params:
                hint = difflib.get_close_matches(name, self.params, n=1)
                sugg = f"; did you mean {hint[0]!r}?" if hint else ""
                have = ", ".join(["at_s"] + (["duration_s"] if self.has_duration else [])
                                 + list(self.params))
                raise BenchError(f"{where}: faults.{self.name}: unknown parameter {name!r}"
                                 f"{sugg} (it takes {have})")
        for name, p in self.params.items():
            out[name] = p.check(self.name, name, given[name], where) if name in given \
                else p.default
        return out

    def as_json(self) -> dict:
        """The entry as ``edt-bench faults --json`` prints it."""
        return {"name": self.name, "layer": self.layer, "injected": self.injected,
                "reaction": self.reaction_text(), "bound": dict(self.bound),
                "test": self.test, "default_at_s": self.at_s,
                "default_duration_s": self.duration_s if self.has_duration else None,
                "duration": self.duration or None,
                "duration_range_s": list(self.duration_range) if self.has_duration else None,
                "params": {k: {"default": p.default, "help": p.help,
                               **({"choices": list(p.choices)} if p.choices else {}),
                               **({"range": [p.lo, p.hi]} if p.lo is not None else {})}
                           for k, p in self.params.items()},
                "bus_related": self.bus_related, "vcan_test": self.vcan_test or None,
                "needs": self.needs or None}
