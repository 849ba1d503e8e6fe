"""What a run settles before any child starts: :func:`prepare` returns a :class:`PreparedRun`.

The supervisor (:mod:`bench.loop.supervisor`) calls it once; everything its children and its
observers need to share is in the object it returns, made in this order: the run folder; the
bus, resolved once for every child; the faults (checked against the flight software: process
faults are refused for ``--fsw external``), the supervisor's own set up before anything is
written (``disk_full`` mounts the run folder); the children's environment; the run's key (a
fresh 0600 file in a 0700 temporary folder, or ``--key-file``'s); the flight software's
placeholders; the Rerun recording id; then ``config.json`` and ``fsw.toml`` in the run folder.
"""
from __future__ import annotations

import json
import os
import tempfile
import uuid
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

from bench.errors import BenchError
from bench.loop.run_folder import fsw_table


@dataclass(frozen=True)
class PreparedRun:
    """A run's shared settings, settled by :func:`prepare` (read-only from then on)."""
    bus_cfg: dict                 # protocols.bus.resolve_bus_config's
    bus_why: str                  # ... and why that bus (a log line)
    injections: list              # bench.faults.spec.Injection, every fault of the run
    process_faults: Any           # bench.faults.process.ProcessFaults, the supervisor's
    child_env: dict               # the children's environment (the bus they share)
    key_file: Path                # the run's key file, handed to the nodes
    key: bytes                    # ... its key
    key_dir: Path | None          # the temporary folder holding it (None: the user's file)
    fsw_values: dict              # the flight software's placeholders (bench.loop.fsw_command)
    recording_id: str             # the shared Rerun recording


def _child_env(bus_cfg: dict) -> dict:
    from protocols.bus import config_to_json

    env = dict(os.environ)
    env["CAN_INTERFACE"] = str(bus_cfg["interface"])
    if bus_cfg.get("channel") is not None:
        env["CAN_CHANNEL"] = str(bus_cfg["channel"])
    env["CAN_CONFIG"] = config_to_json(
        {k: v for k, v in bus_cfg.items() if k not in ("interface", "channel")})
    env["PYTHONUNBUFFERED"] = "1"
    return env


def _key(fsw) -> tuple[Path, bytes, Path | None]:
    """The run's key: ``--key-file``'s, or a fresh 0600 file in a 0700 temporary folder (the
    caller removes the folder at the end)."""
    from protocols.secoc import load_key_file, write_key_file

    if fsw.key_file is not None:
        return Path(fsw.key_file), load_key_file(fsw.key_file), None
    key_dir = Path(tempfile.mkdtemp(prefix="edt-key-"))
    key_file = key_dir / "run.key"
    return key_file, write_key_file(key_file), key_dir


def _batch(bus_cfg: dict, fsw, speed) -> None:
    """Lock-step runs of edt-fsw on udp_host batch each step's frames (docs/icd.md 2.2;
    another flight software only with ``--bus-kwargs batch=1``, one that reads batches).
    BenchError for ``batch=1`` in a paced run: there a batch lost to a full receive queue would
    be one drop for several frames, and the frame accounting of a flood rests on one each."""
    from bench.loop.plant_node.pacing import parse_speed
    from protocols.udp_host import yes_no

    if bus_cfg.get("interface") != "udp_host":
        return
    lockstep = parse_speed(speed) is None
    if "batch" not in bus_cfg:
        if fsw.is_default and lockstep:
            bus_cfg["batch"] = 1
        return
    try:
        asked = yes_no("batch", bus_cfg["batch"])
    except Exception as exc:  # noqa: BLE001 - CanInitializationError
        raise BenchError(str(exc)) from None
    if asked and not lockstep:
        raise BenchError("--bus-kwargs batch=1 is for lock-step runs (--speed lockstep): in a "
                         "paced run a batch lost to a full receive queue is one drop for "
                         "several frames")


def prepare(cfg: dict, bus_args, out: Path, fsw, rerun_mode: str, children_of:
            Callable[[dict, dict], Any]) -> PreparedRun:
    """Settle the run (module docstring). ``children_of(child_env, bus_cfg)`` gives the
    :class:`bench.faults.children.Children` the supervisor's faults act through. BenchError
    (exit 2) for a run folder that cannot be made, a bus that cannot be resolved, or faults
    the flight software cannot take."""
    from protocols.bus import resolve_bus_config

    from bench.faults.process import ProcessFaults
    from bench.faults.spec import from_json

    from bench.loop import realtime

    realtime.check(cfg["run"].get("rt_priority", 0))     # before anything is made
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise BenchError(f"cannot create the run folder {out}: {exc}") from None
    try:
        # a flight software the bench starts is told the bus: the run gets one of its own
        bus_cfg, why = resolve_bus_config(bus_args, own=None if fsw.is_external else "run")
    except Exception as exc:  # noqa: BLE001 - BusOpenError and friends
        raise BenchError(str(exc)) from None
    _batch(bus_cfg, fsw, cfg["run"]["speed"])
    injections = from_json(cfg["faults"])
    fsw.refuse_process_faults(i.name for i in injections)
    child_env = _child_env(bus_cfg)
    process_faults = ProcessFaults(injections, children_of(child_env, bus_cfg),
                                   cfg["run"]["step_s"])
    process_faults.prepare()          # before anything is written (disk_full mounts)
    key_file, key, key_dir = _key(fsw)
    prepared = PreparedRun(bus_cfg, why, injections, process_faults, child_env, key_file, key,
                           key_dir, fsw.values(bus_cfg, key_file, out.resolve(),
                                               cfg["run"]["step_s"]), str(uuid.uuid4()))
    resolved = dict(cfg)
    resolved["_bus"] = {"config": bus_cfg, "why": why}
    resolved["_rerun"] = {"mode": rerun_mode, "recording_id": prepared.recording_id}
    (out / "config.json").write_text(json.dumps(resolved, indent=2, default=str) + "\n")
    # the scenario's [fsw] settings, offered to any flight software as {run_dir}/fsw.toml
    (out / "fsw.toml").write_text(fsw_table(cfg))
    return prepared
