"""A run's summary from its run folder and what the supervisor saw: :func:`summarise`.

It reads what the children left (``plant_stats.json``, ``truth.npz``; ``fsw_stats.json`` only
when ``edt-fsw`` is the one flown: another flight software's file of that name is not read as
edt-fsw's schema), adds what the supervisor saw (:class:`RunOutcome`), builds the summary
(:func:`bench.loop.results.summary.build`) and gives it ``completed``, ``ok`` and ``verdict``
(:mod:`bench.loop.results.verdict`).
"""
from __future__ import annotations

import json
import zipfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from bench.loop.results import summary as summary_mod


@dataclass(frozen=True)
class RunOutcome:
    """What the supervisor saw of a run."""
    rec_stats: dict               # the recorder's stats
    wall_s: float                 # from the children's start to their stop
    rcs: dict                     # exit codes of the children
    crash: dict | None            # what ended the run abnormally
    rrd: dict | None              # the Rerun recording (bench.loop.view.rerun_session)
    interrupted: bool             # Ctrl-C / SIGTERM
    events: list                  # the run's event lines
    log_errors: dict              # "<child>.stderr" -> why its log is incomplete (or None)
    gnd_stats: dict | None        # the GND node's counts
    fsw_scheduler: str | None = None   # the policy the flight software was started under


def _load_json(path: Path):
    try:
        return json.loads(path.read_text())
    except (OSError, json.JSONDecodeError):
        return None


def _truth(out: Path) -> dict:
    try:
        with np.load(out / "truth.npz") as z:
            return {k: z[k] for k in z.files}
    except (OSError, ValueError, EOFError, zipfile.BadZipFile):
        return {}  # not written (a crash, a full disk): not_recorded says so


def not_recorded(out: Path, fsw, seen: RunOutcome) -> dict:
    """What the run folder lacks (bench.faults.storage.not_recorded)."""
    from bench.faults.storage import not_recorded as lacking

    rcs = seen.rcs
    if not fsw.is_default:     # fsw_stats.json is edt-fsw's, owed by no other
        rcs = {k: v for k, v in rcs.items() if k != "fsw"}
    return lacking(out, seen.rec_stats, seen.log_errors, rcs)


def summarise(out: Path, cfg: dict, prepared, fsw, seen: RunOutcome) -> dict:
    """The run's summary (module docstring); ``prepared`` is the run's
    :class:`bench.loop.run_setup.PreparedRun`, ``fsw`` its
    :class:`bench.loop.fsw_command.FswCommand`."""
    plant_stats = _load_json(out / "plant_stats.json") or {}
    fsw_stats = _load_json(out / "fsw_stats.json") if fsw.is_default else None
    rec = seen.rec_stats
    meta = {
        "wall_s": round(seen.wall_s, 3),
        "loop_wall_s": plant_stats.get("loop_wall_s"),
        "deadline_ms": cfg["run"]["deadline_ms"],
        "bus": {"interface": prepared.bus_cfg.get("interface"),
                "channel": prepared.bus_cfg.get("channel"), "why": prepared.bus_why},
        "run_folder": str(out),
        "bus_log": str(out / "bus.log"),
        "scenario": cfg.get("_meta", {}).get("scenario"),
        "control_mode": cfg["control"]["mode"],
        "exit_codes": seen.rcs,
        "crash": seen.crash,
        "interrupted": seen.interrupted,
        "events": seen.events,
        "rerun": seen.rrd,
        "startup_error": plant_stats.get("startup_error"),
        "flight_software": {"fsw": fsw.text, "what": fsw.describe()},
        "recorder": {"frames_logged": rec.get("frames_logged"),
                     "frames_seen": rec.get("frames_seen"),
                     "error": rec.get("error"),
                     "recv_errors": rec.get("recv_errors"),
                     # its holding pen: secured frames whose FSW_AUTH / PLANT_AUTH never
                     # came (after_loss: the queue overflowed meanwhile; timed_out)
                     "crypto_pdus": rec.get("crypto_pdus")},
        "not_recorded": not_recorded(out, fsw, seen),
        # for the faults' verdict (bench.faults.verdict), not copied into the summary
        "injections": cfg["faults"], "config": cfg,
        "process_faults": prepared.process_faults.reports(),
        "gnd_node": seen.gnd_stats,
        # run.rt_priority (bench.loop.realtime): what the plant's loop thread and the flight
        # software ran under
        "scheduler": {"rt_priority": cfg["run"].get("rt_priority", 0),
                      "plant_loop": plant_stats.get("loop_scheduler"),
                      "fsw": seen.fsw_scheduler},
    }
    summary = summary_mod.build(_truth(out), plant_stats, fsw_stats, rec, meta)
    return _judged(summary, cfg, plant_stats, seen)


def _judged(summary: dict, cfg: dict, plant_stats: dict, seen: RunOutcome) -> dict:
    """``completed``, ``ok`` and ``verdict`` of a built summary."""
    from bench.loop.results.verdict import verdict

    planned = int(round(cfg["run"]["duration_s"] / cfg["run"]["step_s"]))
    # Without plant_stats.json (a full disk) the recorder says whether the last step ran.
    ran = summary["steps"] == planned if plant_stats else \
        seen.rcs.get("plant") == 0 and \
        seen.rec_stats.get("last_step", -1) % 65536 == (planned - 1) % 65536
    summary["completed"] = bool(seen.crash is None and not seen.interrupted and ran)
    summary["ok"] = bool(summary["completed"] and summary["bus_integrity"]["clean"]
                         and not summary["bus_integrity"].get("recording_incomplete")
                         and all(f["passed"] for f in summary["faults"])
                         and not summary["not_recorded"])
    summary["verdict"] = verdict(summary)
    return summary
