"""What a session left in its run folder, as the measures read it.

Only the bench's own observers are read: the plant's ``truth.npz`` (per step: the truth, the
command it received for the step and when, the estimate frames it accepted) and
``plant_stats.json``, the passive recorder's ``bus.log`` (frames that passed every check,
MACs with the run's key included) and ``bus_rejected.log`` (the ones that did not), the
supervisor's ``summary.json`` and the script's ``verify_script.json``. Never the flight
software's stats, NVM or stdout (docs/icd.md: those are its own business).
"""
from __future__ import annotations

import json
import re
import zipfile
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path

import can
import numpy as np

from bench.verify.script import SCRIPT_FILE

_LINE = re.compile(r"\((\d+(?:\.\d*)?)\)\s+\S+\s+([0-9A-Fa-f]{3,8})#([0-9A-Fa-f]*)")


def read_log(path: Path) -> list:
    """Decoded frames of a candump ``-L`` log (undecodable lines skipped), in order:
    :class:`protocols.codec.Frame` with ``timestamp`` the wall time of the line."""
    from protocols.codec import Codec, FrameError

    codec = Codec()
    out = []
    try:
        text = Path(path).read_text()
    except OSError:
        return out
    for line in text.splitlines():
        m = _LINE.match(line)
        if not m:
            continue
        ident = int(m.group(2), 16)
        msg = can.Message(timestamp=float(m.group(1)), arbitration_id=ident,
                          is_extended_id=len(m.group(2)) > 3, data=bytes.fromhex(m.group(3)))
        try:
            out.append(codec.decode(msg))
        except FrameError:
            continue
    return out


@dataclass
class SessionData:
    """One session's records (lazily loaded; module docstring)."""

    name: str
    out: Path
    summary: dict
    wall_s: float
    error: str | None = None
    cfg: dict = field(default_factory=dict)
    left_out: dict = field(default_factory=dict)    # fault -> why it was not injected
    started_unix_s: float | None = None             # wall clock at the session's start [s]
    netns: str | None = None                        # its network namespace (net:[inode])

    @cached_property
    def truth(self) -> dict:
        try:
            with np.load(self.out / "truth.npz") as z:
                return {k: z[k] for k in z.files}
        except (OSError, ValueError, EOFError, zipfile.BadZipFile):
            return {}

    @cached_property
    def plant(self) -> dict:
        return _json(self.out / "plant_stats.json")

    @cached_property
    def script(self) -> dict:
        return _json(self.out / SCRIPT_FILE)

    @cached_property
    def frames(self) -> list:
        return read_log(self.out / "bus.log")

    @cached_property
    def rejected(self) -> list:
        return read_log(self.out / "bus_rejected.log")

    def col(self, name: str) -> np.ndarray:
        """A per-step column of truth.npz (empty when absent)."""
        return np.asarray(self.truth.get(name, []))

    @property
    def steps(self) -> int:
        return int(self.plant.get("steps_done", len(self.col("t_s"))))

    def by_step(self, name: str, signal: str, frames: list | None = None) -> dict[int, float]:
        """``{STEP: signal}`` of frame ``name`` in bus.log (last one per step)."""
        return {int(f.signals["STEP"]): float(f.signals[signal])
                for f in (self.frames if frames is None else frames) if f.name == name}

    def sent(self, name: str) -> int:
        """Frames ``name`` the recorder saw, accepted or refused."""
        return sum(f.name == name for f in self.frames) + \
            sum(f.name == name for f in self.rejected)

    def events(self, kind: str) -> list[dict]:
        return [e for e in self.script.get("events", []) if e["kind"] == kind]


def _json(path: Path) -> dict:
    try:
        return json.loads(Path(path).read_text())
    except (OSError, json.JSONDecodeError):
        return {}
