"""The replay's answers against a reference: per signal, per step, within a tolerance.

The reference is a golden log (``--golden``) or the replayed log's own recorded answers. Both
sides are ``{step: [Frame, ...]}``; the frames compared are the flight software's outputs
(:data:`bench.replay.log.ANSWERS`), each signal of their payload but ``STEP`` (which names the
step) and the MAC. Modelled on ArduPilot's ``Tools/Replay/check_replay.py``: every field
compared, a tolerance, message counts.

**Tolerance.** Per signal, in raw LSBs of the DBC: by default one LSB of its scale for a
scaled quantity (``ALPHA``: 1e-6 rad, ``NIS``: 0.05 ...) and exact (0) for a discrete one (an
enumeration such as ``REASON``, a flag, a count such as ``RESETS``): a one-LSB change of a
decision is another decision. A TOML file overrides it, in the signal's own units::

    [FSW_STATE_ANG]
    ALPHA = 5e-6          # rad
    [FSW_HEALTH]
    NIS = 0.1

**Counts.** Per frame: the steps whose frame the reference has and the replay not
(``missing``), the other way round (``extra``), and the first such step. A step where the
recorder refused the original's frame (``bus_rejected.log``: a new edt-fsw's first frames
after a restart are counter jumps to it), or the last step before an outage (the original was
killed in the middle of its answers; the replay's flight software is stopped after them), has
no reference value there: the replay's frame is counted as ``no_reference``, neither compared
nor extra.

**Per signal:** frames compared, the largest and the RMS difference (replay - reference, in
the signal's units), how many exceed the tolerance and the first step that does. The diff is
``ok`` when no signal exceeds its tolerance and no frame is missing or extra.
"""
from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

from bench.errors import BenchError
from bench.replay.log import ANSWERS

#: Signals of the answers that are not outputs: the step they name, the MAC.
NOT_OUTPUTS = ("STEP", "MAC")


@dataclass
class SignalDiff:
    """One output signal's comparison."""

    name: str                  # FRAME.SIGNAL
    unit: str
    scale: float
    tolerance_lsb: int
    compared: int = 0
    beyond: int = 0
    first_step: int | None = None
    max_abs: float = 0.0
    max_step: int | None = None
    _sum_sq: float = 0.0

    @property
    def rms(self) -> float:
        return math.sqrt(self._sum_sq / self.compared) if self.compared else 0.0

    def add(self, k: int, replay: float, reference: float) -> None:
        d = float(replay) - float(reference)
        lsb = abs(round(d / self.scale))
        self.compared += 1
        self._sum_sq += d * d
        if abs(d) > self.max_abs:
            self.max_abs, self.max_step = abs(d), k
        if lsb > self.tolerance_lsb:
            self.beyond += 1
            if self.first_step is None:
                self.first_step = k

    def as_dict(self) -> dict:
        return {"signal": self.name, "unit": self.unit, "compared": self.compared,
                "max_abs": self.max_abs, "max_step": self.max_step, "rms": self.rms,
                "tolerance": self.tolerance_lsb * self.scale,
                "tolerance_lsb": self.tolerance_lsb, "beyond": self.beyond,
                "first_step": self.first_step}


@dataclass
class FrameCount:
    """One answer frame's presence per step."""

    name: str
    reference: int = 0
    replay: int = 0
    missing: list = field(default_factory=list)
    extra: list = field(default_factory=list)
    refused: int = 0          # replay answers where the reference has none to give

    @property
    def first_step(self) -> int | None:
        steps = self.missing[:1] + self.extra[:1]
        return min(steps) if steps else None

    def as_dict(self) -> dict:
        return {"frame": self.name, "reference": self.reference, "replay": self.replay,
                "missing": len(self.missing), "extra": len(self.extra),
                "no_reference": self.refused,
                "first_step": self.first_step, "missing_steps": self.missing[:20],
                "extra_steps": self.extra[:20]}


def output_signals(codec) -> list[tuple[str, object]]:
    """(FRAME.SIGNAL, SignalSpec) of every output signal, in DBC order."""
    out = []
    for name in ANSWERS:
        for sig in codec.spec(name).signals:
            if sig.name not in NOT_OUTPUTS:
                out.append((f"{name}.{sig.name}", sig))
    return out


def discrete(sig) -> bool:
    """An enumeration, a flag or a count: compared exactly."""
    return bool(sig.labels) or sig.choices is not None or sig.scale == 1


def default_tolerances(codec) -> dict[str, int]:
    """FRAME.SIGNAL -> tolerance [LSB]: 1 for a scaled signal, 0 for a discrete one."""
    return {n: 0 if discrete(sig) else 1 for n, sig in output_signals(codec)}


def load_tolerances(path: str | Path, codec) -> dict[str, int]:
    """The defaults with a TOML file's overrides (module docstring); BenchError if bad."""
    tol = default_tolerances(codec)
    specs = dict(output_signals(codec))
    try:
        table = tomllib.loads(Path(path).read_text())
    except OSError as exc:
        raise BenchError(f"--tolerance {path}: {exc.strerror or exc}") from None
    except tomllib.TOMLDecodeError as exc:
        raise BenchError(f"--tolerance {path}: not TOML: {exc}") from None
    for frame, signals in table.items():
        if not isinstance(signals, dict):
            raise BenchError(f"--tolerance {path}: {frame} must be a table ([{frame}] with "
                             f"SIGNAL = tolerance lines)")
        for signal, value in signals.items():
            key = f"{frame}.{signal}"
            if key not in specs:
                raise BenchError(f"--tolerance {path}: {key} is not an output signal; "
                                 f"known: {', '.join(specs)}")
            if isinstance(value, bool) or not isinstance(value, (int, float)) \
                    or not math.isfinite(value) or value < 0:
                raise BenchError(f"--tolerance {path}: {key} = {value!r} must be a number "
                                 f">= 0 in the signal's units")
            # in whole LSBs; the 1e-9 keeps 3e-6 / 1e-6 from flooring to 2
            tol[key] = int(math.floor(value / specs[key].scale + 1e-9))
    return tol


def compare(replay: dict, reference: dict, codec, tolerances: dict[str, int],
            steps, refused: dict | None = None) -> dict:
    """The diff of two ``{step: [Frame]}`` over ``steps`` (module docstring), as a dict.
    ``refused``: step -> the answer names the reference cannot give there (the replay's answer
    at such a step is counted as ``no_reference``, not as extra)."""
    refused = refused or {}
    specs = output_signals(codec)
    sig_diffs = {n: SignalDiff(n, codec.spec(n.split(".")[0]).message.get_signal_by_name(
        n.split(".")[1]).unit or "", s.scale, tolerances[n]) for n, s in specs}
    counts = {name: FrameCount(name) for name in ANSWERS}
    for k in steps:
        mine, theirs = _by_name(replay.get(k, ())), _by_name(reference.get(k, ()))
        for name in ANSWERS:
            a, b = mine.get(name, []), theirs.get(name, [])
            c = counts[name]
            c.replay += len(a)
            c.reference += len(b)
            if len(b) > len(a):
                c.missing.append(k)
            elif len(a) > len(b) and not b and name in refused.get(k, ()):
                c.refused += len(a)
            elif len(a) > len(b):
                c.extra.append(k)
            for fa, fb in zip(a, b):
                for sig, value in fa.signals.items():
                    key = f"{name}.{sig}"
                    if key in sig_diffs and sig in fb.signals:
                        sig_diffs[key].add(k, value, fb.signals[sig])
    signals = [d.as_dict() for d in sig_diffs.values()]
    frames = [c.as_dict() for c in counts.values()]
    ok = all(s["beyond"] == 0 for s in signals) and \
        all(f["missing"] == 0 and f["extra"] == 0 for f in frames)
    firsts = [(s["first_step"], s["signal"]) for s in signals if s["beyond"]] + \
        [(f["first_step"], f["frame"] + " frames") for f in frames
         if f["missing"] or f["extra"]]
    first = min(firsts) if firsts else None
    return {"ok": ok, "signals": signals, "frames": frames,
            "diverged": [s["signal"] for s in signals if s["beyond"]],
            "first_divergence": None if first is None else {"step": first[0],
                                                            "what": first[1]},
            "identical": ok and all(s["max_abs"] == 0 for s in signals)}


def _by_name(frames) -> dict[str, list]:
    out: dict[str, list] = {}
    for f in frames:
        out.setdefault(f.name, []).append(f)
    return out


def _g(v: float) -> str:
    return "0" if v == 0 else f"{v:.4g}"


def table(diff: dict) -> str:
    """The diff as text: the signal table, then the frame counts."""
    rows = [f"{'signal':<28} {'frames':>6} {'max |d|':>10} {'RMS d':>10} {'tolerance':>11} "
            f"{'beyond':>6}  first step"]
    for s in diff["signals"]:
        tol = "exact" if s["tolerance_lsb"] == 0 else _g(s["tolerance"])
        first = "-" if s["first_step"] is None else str(s["first_step"])
        rows.append(f"{s['signal']:<28} {s['compared']:>6} {_g(s['max_abs']):>10} "
                    f"{_g(s['rms']):>10} {tol:>11} {s['beyond']:>6}  {first}")
    rows.append("")
    rows.append(f"{'frame':<16} {'reference':>9} {'replay':>7} {'missing':>7} {'extra':>6}  "
                f"first step")
    for f in diff["frames"]:
        first = "-" if f["first_step"] is None else str(f["first_step"])
        rows.append(f"{f['frame']:<16} {f['reference']:>9} {f['replay']:>7} "
                    f"{f['missing']:>7} {f['extra']:>6}  {first}")
    return "\n".join(rows)


def verdict_lines(diff: dict) -> list[str]:
    """The first divergence, then one line per diverging signal and per frame with
    missing/extra steps."""
    first = diff.get("first_divergence")
    out = [] if first is None else [f"first divergence at step {first['step']}: "
                                    f"{first['what']}"]
    for s in diff["signals"]:
        if s["beyond"]:
            out.append(f"{s['signal']} diverges first at step {s['first_step']}: "
                       f"{s['beyond']} of {s['compared']} frames beyond "
                       f"{'exact' if s['tolerance_lsb'] == 0 else _g(s['tolerance'])}, "
                       f"max |d| {_g(s['max_abs'])} {s['unit']} at step {s['max_step']}")
    for f in diff["frames"]:
        if f["missing"] or f["extra"]:
            out.append(f"{f['frame']}: {f['missing']} missing, {f['extra']} extra "
                       f"(first at step {f['first_step']})")
    return out
