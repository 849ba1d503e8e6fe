"""One injected fault (:class:`Injection`) and the two ways to ask for one.

From the command line, ``edt-bench run --fault NAME[@T_S][:DURATION_S]`` (repeatable)::

    --fault tam_stuck                 # the catalogue's default time and duration
    --fault tam_stuck@120:30          # at t = 120 s of simulation time, for 30 s
    --fault fsw_crash_restart@30:10   # killed at 30 s, a new edt-fsw 10 s (sim) later

From a scenario, the ``[faults]`` table takes the same names as keys; a value is a start time,
a ``"T_S[:DURATION_S]"`` string, a table with ``at_s``, ``duration_s`` and the fault's own
parameters (``edt-bench faults`` lists them), or a list of those for a fault injected more
than once::

    [faults]
    tam_tether_silent = "100:30"
    bit_flip = { at_s = 200, count = 5, frame = "TAM_SC" }
    fsw_hang = [30, "200:5"]

Every value is checked against the catalogue (:mod:`bench.faults.catalogue`): an unknown name
suggests the nearest one, a time or parameter out of range names the allowed range, and the
error carries the file and line (``error: my.toml line 7: faults.tam_stuk: unknown fault; did
you mean 'tam_stuck'?``). Times are in seconds of simulation time unless the catalogue says
the duration is wall time (a stalled plant has no simulation time).
"""
from __future__ import annotations

import difflib
import math
import re
from dataclasses import dataclass, field
from typing import Any

from bench.errors import BenchError

_CLI = re.compile(r"^(?P<name>[A-Za-z0-9_]+)(?:@(?P<at>[^:@]+))?(?::(?P<dur>[^:@]+))?$")
#: Old ``[faults]`` keys and what replaced them (a clear error, not a silent ignore).
LEGACY_KEYS = {
    "drop_tam_tether_at_s": 'tam_tether_silent = "T:D"',
    "drop_tam_tether_for_s": 'tam_tether_silent = "T:D"',
    "corrupt_crc_frame": 'bit_flip = { at_s = T, count = N, frame = "TAM_SC" }',
    "corrupt_crc_at_s": 'bit_flip = { at_s = T, count = N, frame = "TAM_SC" }',
    "corrupt_crc_count": 'bit_flip = { at_s = T, count = N, frame = "TAM_SC" }',
    "kill_fsw_at_s": "fsw_crash = T (or fsw_crash_restart = \"T:D\")",
    "pause_fsw_at_s": 'fsw_hang = "T:D"',
    "pause_fsw_for_s": 'fsw_hang = "T:D"',
}


@dataclass(frozen=True)
class Injection:
    """One fault to inject: a catalogue name, when, for how long, with which parameters.

    Attributes
    ----------
    name : str
        Catalogue name (:data:`bench.faults.catalogue.CATALOGUE`).
    at_s : float
        Start [s of simulation time].
    duration_s : float
        How long (the catalogue's ``duration`` says of what; 0 for one-shot faults).
    params : dict
        The fault's own parameters, every one present (defaults filled in).
    source : str
        Where it was asked for (``command line``, ``my.toml line 7``).
    """

    name: str
    at_s: float
    duration_s: float
    params: dict = field(default_factory=dict)
    source: str = ""

    @property
    def end_s(self) -> float:
        return self.at_s + self.duration_s

    def label(self) -> str:
        """``NAME@T:D``, the command-line spelling."""
        return f"{self.name}@{self.at_s:g}:{self.duration_s:g}"

    def as_json(self) -> dict:
        return {"name": self.name, "at_s": self.at_s, "duration_s": self.duration_s,
                "params": dict(self.params), "source": self.source}

    @classmethod
    def from_json(cls, d: dict) -> "Injection":
        return cls(d["name"], float(d["at_s"]), float(d["duration_s"]), dict(d.get("params", {})),
                   d.get("source", ""))


def _spec(name: str, where: str):
    from bench.faults.catalogue import CATALOGUE

    spec = CATALOGUE.get(name)
    if spec is None:
        if name in LEGACY_KEYS:
            raise BenchError(f"{where}: faults.{name} was replaced by the fault catalogue: write "
                             f"{LEGACY_KEYS[name]} (edt-bench faults lists every fault)")
        hint = difflib.get_close_matches(name, CATALOGUE, n=1)
        sugg = f"; did you mean {hint[0]!r}?" if hint else ""
        raise BenchError(f"{where}: faults.{name}: unknown fault{sugg} (edt-bench faults lists "
                         f"them: {', '.join(CATALOGUE)})")
    return spec


def _seconds(text: Any, what: str, where: str, label: str) -> float:
    if isinstance(text, bool):
        raise BenchError(f"{where}: {label}: {what} must be a number of seconds (got {text!r})")
    try:
        value = float(text)
    except (TypeError, ValueError):
        raise BenchError(f"{where}: {label}: {what} must be a number of seconds "
                         f"(got {text!r})") from None
    if not math.isfinite(value) or value < 0:
        raise BenchError(f"{where}: {label}: {what} must be a finite number >= 0 "
                         f"(got {text!r})")
    return value


def make(name: str, at_s: Any = None, duration_s: Any = None, params: dict | None = None,
         where: str = "command line") -> Injection:
    """A checked :class:`Injection` (catalogue defaults for what is not given)."""
    spec = _spec(name, where)
    label = f"faults.{name}"
    at = spec.at_s if at_s is None else _seconds(at_s, "the start time", where, label)
    if duration_s is None:
        dur = spec.duration_s
    elif not spec.has_duration:
        raise BenchError(f"{where}: {label} takes no duration (it is one event; "
                         f"{spec.name}@T_S)")
    else:
        dur = _seconds(duration_s, "the duration", where, label)
    lo, hi = spec.duration_range
    if spec.has_duration and not lo <= dur <= hi:
        raise BenchError(f"{where}: {label}: the duration ({spec.duration}) must be in "
                         f"{lo:g}..{hi:g} s (got {dur:g})")
    return Injection(name, at, dur, spec.check_params(params or {}, where), where)


def parse_cli(text: str) -> Injection:
    """``NAME[@T_S][:DURATION_S]`` -> :class:`Injection` (BenchError with the rule if not)."""
    m = _CLI.match(text.strip())
    if not m:
        raise BenchError(f"--fault {text!r}: expected NAME[@T_S][:DURATION_S], e.g. "
                         f"tam_stuck@120:30 (edt-bench faults lists the names)")
    return make(m["name"], m["at"], m["dur"], None, f"--fault {text}")


def _one(name: str, value: Any, where: str) -> Injection:
    if isinstance(value, dict):
        params = dict(value)
        return make(name, params.pop("at_s", None), params.pop("duration_s", None), params,
                    where)
    if isinstance(value, str):
        m = re.match(r"^@?(?P<at>[^:@]+)(?::(?P<dur>[^:@]+))?$", value.strip())
        if not m:
            raise BenchError(f"{where}: faults.{name}: expected \"T_S[:DURATION_S]\" or a table "
                             f"{{ at_s = ..., duration_s = ... }} (got {value!r})")
        return make(name, m["at"], m["dur"], None, where)
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        return make(name, value, None, None, where)
    raise BenchError(f"{where}: faults.{name}: expected a start time, \"T_S[:DURATION_S]\", a "
                     f"table or a list of those (got {value!r})")


def from_table(table: dict, where_of) -> list[Injection]:
    """The injections of a scenario's ``[faults]`` table.

    ``where_of(key)`` gives the place to name in an error (``file line N``).
    """
    if not isinstance(table, dict):
        raise BenchError(f"{where_of(None)}: faults must be a table [faults]")
    out: list[Injection] = []
    for name, value in table.items():
        where = where_of(name)
        values = value if isinstance(value, list) else [value]
        if not values:
            raise BenchError(f"{where}: faults.{name}: an empty list injects nothing")
        out += [_one(name, v, where) for v in values]
    return out


def from_json(items: list) -> list[Injection]:
    """Injections from a resolved configuration (``config.json``), checked again."""
    if not isinstance(items, list):
        raise BenchError("faults in the resolved configuration must be a list")
    out = []
    for d in items:
        inj = Injection.from_json(d)
        out.append(make(inj.name, inj.at_s, inj.duration_s if _spec(inj.name, inj.source)
                        .has_duration else None, inj.params, inj.source or "config.json"))
    return out
