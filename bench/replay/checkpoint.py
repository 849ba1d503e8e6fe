"""The checkpoint a restarted edt-fsw resumes from, made the same in the replay.

edt-fsw writes its checkpoint (``--nvm``, :mod:`firmware_sim.nvm`) after each cycle's frames,
in a writer thread (at most one write per 10 ms of wall time): a flight software killed right
after its answers of step L may have left the checkpoint of step L-1 (the write of L not yet
done), or in lock-step of a few steps before. Which one the new edt-fsw resumed
from is wall-clock timing, not in the bus log; the run folder's ``fsw_stats.json`` (the last
edt-fsw's report) says it: ``restart.checkpoint_t_s``. The replay stops its flight software
cleanly after step L (SIGTERM: it finishes the cycle and its checkpoint), so without that fact
its new one would resume from L, and the estimates after the restart differ slightly.

With the fact, the replayer keeps a copy of its edt-fsw's checkpoint once it holds that step
(:meth:`Keeper.keep`, after the step's answers, before the next step is fed) and puts it back
before the new edt-fsw starts (:meth:`Keeper.restore`). A golden log written by
``--update-golden`` carries the fact in ``replay.json`` beside it, so that a replay of the
golden log does the same. Only edt-fsw's checkpoint is known to the bench; another flight
software's restarts resume from whatever it kept.
"""
from __future__ import annotations

import json
import shutil
import time
from pathlib import Path

SIDECAR = "replay.json"
NVM_FILE = "fsw_nvm.bin"
#: How long to wait for edt-fsw's writer thread to write a step's checkpoint [s wall].
WRITE_WAIT_S = 5.0


def original_checkpoints(log_path: Path, restarts: list[int], period_ms: float) -> dict:
    """{restart step: checkpoint step} of the original run, where known: ``replay.json``
    beside the log, else (a run folder) the last restart's from ``fsw_stats.json``."""
    side = log_path.with_name(SIDECAR)
    if side.is_file():
        try:
            table = json.loads(side.read_text()).get("checkpoints", {})
            return {int(k): int(v) for k, v in table.items()}
        except (OSError, ValueError, AttributeError, TypeError):
            return {}
    stats = log_path.with_name("fsw_stats.json")
    if not restarts or not stats.is_file():
        return {}
    try:
        t_s = json.loads(stats.read_text()).get("restart", {}).get("checkpoint_t_s")
    except (OSError, ValueError, AttributeError):
        return {}
    if t_s is None:
        return {}
    return {restarts[-1]: int(round(float(t_s) * 1000.0 / period_ms))}


def write_sidecar(golden: Path, checkpoints: dict) -> None:
    """``replay.json`` beside a golden log (removed when there is nothing to say)."""
    side = Path(golden).with_name(SIDECAR)
    if not checkpoints:
        side.unlink(missing_ok=True)
        return
    side.write_text(json.dumps({"checkpoints": {str(k): v for k, v in
                                                sorted(checkpoints.items())}}, indent=1) + "\n")


def checkpoint_step(path: Path) -> int | None:
    """The STEP in a checkpoint file's header (firmware_sim.nvm's format), None if none."""
    from firmware_sim.nvm import _LENGTHS, MAGIC

    try:
        with open(path, "rb") as fh:
            head = fh.read(len(MAGIC) + _LENGTHS.size)
            if len(head) < len(MAGIC) + _LENGTHS.size or not head.startswith(MAGIC):
                return None
            n_header, _n_state = _LENGTHS.unpack(head[len(MAGIC):])
            return int(json.loads(fh.read(n_header))["step"])
    except (OSError, ValueError, KeyError, TypeError):
        return None


class Keeper:
    """Keeps edt-fsw's checkpoint of one step for the next start (module docstring)."""

    def __init__(self, run_dir: Path, clock=time.monotonic, sleep=time.sleep):
        self.path = Path(run_dir) / NVM_FILE
        self.copy = Path(run_dir) / ".replay-kept-checkpoint.bin"
        self.clock, self.sleep = clock, sleep
        self.kept: dict[int, bool] = {}      # step -> its checkpoint was seen and kept

    def keep(self, k: int) -> bool:
        deadline = self.clock() + WRITE_WAIT_S
        while True:
            if checkpoint_step(self.path) == k:
                shutil.copyfile(self.path, self.copy)
                self.kept[k] = True
                return True
            if self.clock() >= deadline:
                self.kept[k] = False
                return False
            self.sleep(0.005)

    def restore(self) -> None:
        if self.copy.is_file():
            self.copy.replace(self.path)
