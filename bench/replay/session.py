"""One replay session: the source, the replay's bus and key, the flight software, the feeding.

:func:`replay` reads the log (:mod:`bench.replay.log`), makes a working folder (the flight
software's ``{run_dir}``: its ``fsw.toml``, stats, checkpoint and stderr; the replay's own log
``replay.log``), a fresh key and the bus, starts the flight software as ``edt-bench run``
does (:mod:`bench.loop.fsw_command`) and feeds it (:class:`bench.replay.feed.Feeder`).

**The source.** ``RUN_OR_LOG`` is a run folder (its ``bus.log``; its ``fsw.toml``, the
``[fsw]`` table the original edt-fsw flew, and its ``summary.json``, whose recorder verdicts
the report keeps) or a log file (a ``fsw.toml`` beside it is used the same way; without one
edt-fsw flies its defaults).

**The bus.** Unless ``-i/-c`` (or ``CAN_INTERFACE``/``CAN_CHANNEL``) say otherwise, the replay
runs on a host-only ``udp_host`` group and port of its own (``protocols.bus.own_udp_host``), so
that it can neither disturb nor hear a live run or another replay.
"""
from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
from dataclasses import dataclass
from pathlib import Path

from bench.errors import BenchError
from bench.loop.run_folder import PROJECT_ROOT
from bench.replay.checkpoint import Keeper
from bench.replay.log import REJECTED_LOG

STOP_GRACE_S = 10.0
#: edt-fsw's ready file in the replay's folder (the name a run folder gives it).
READY_FILE = "fsw.ready"
NO_FSW_TOML = "# the replayed log came without fsw.toml: edt-fsw's defaults\n[fsw]\n"


@dataclass
class Source:
    """Where the log came from: the log, the [fsw] table, the run's summary (or None)."""

    log: Path
    fsw_toml: Path | None
    summary: dict | None
    rejected: Path | None = None     # the recorder's bus_rejected.log beside the log


def find_source(path: str | Path) -> Source:
    """The log, ``fsw.toml`` and ``summary.json`` of RUN_OR_LOG (module docstring)."""
    p = Path(path)
    if p.is_dir():
        log = p / "bus.log"
        if not log.is_file():
            raise BenchError(f"{p}: no bus.log in this folder (a run folder of edt-bench run "
                             f"has one); give the log file itself")
    elif p.is_file():
        log = p
    else:
        raise BenchError(f"{p}: no such run folder or log file")
    toml = log.with_name("fsw.toml")
    summary = None
    if (log.parent / "summary.json").is_file():
        try:
            summary = json.loads((log.parent / "summary.json").read_text())
        except (OSError, ValueError):
            summary = None
    rejected = log.with_name(REJECTED_LOG)
    return Source(log, toml if toml.is_file() else None, summary,
                  rejected if rejected.is_file() and rejected != log else None)


def replay_bus(bus_args, own_group: bool = True) -> tuple[dict, str]:
    """The replay's bus config: as given, else a udp_host group of its own (module docstring;
    not for ``--fsw external``, whose flight software is on the bus as resolved)."""
    from protocols.bus import resolve_bus_config

    try:
        return resolve_bus_config(bus_args, own="replay" if own_group else None)
    except Exception as exc:  # noqa: BLE001 - BusOpenError and friends
        raise BenchError(str(exc)) from None


class FswChild:
    """The flight software as a child process, started and stopped by the feeder."""

    def __init__(self, fsw_cmd, bus_cfg: dict, key_file: Path, run_dir: Path,
                 period_s: float, python: str = sys.executable):
        from bench.loop.fsw_command import edt_fsw_argv
        from jitcache.watch import READY_ENV
        from protocols.bus import config_to_json

        self.cmd = fsw_cmd
        values = fsw_cmd.values(bus_cfg, key_file, run_dir, period_s)
        if fsw_cmd.is_default:
            self.argv = edt_fsw_argv(python, run_dir, key_file, period_s)
        elif fsw_cmd.is_external:
            self.argv = None
        else:
            self.argv = fsw_cmd.argv(values)
        env = dict(os.environ, PYTHONUNBUFFERED="1", CAN_INTERFACE=str(bus_cfg["interface"]))
        if bus_cfg.get("channel") is not None:
            env["CAN_CHANNEL"] = str(bus_cfg["channel"])
        env["CAN_CONFIG"] = config_to_json(
            {k: v for k, v in bus_cfg.items() if k not in ("interface", "channel")})
        env.update(fsw_cmd.environment(values))
        # edt-fsw says when its kernels are in and it listens (jitcache.watch.announce_ready)
        self.ready_file = Path(run_dir) / READY_FILE if fsw_cmd.is_default else None
        if self.ready_file is not None:
            env[READY_ENV] = str(self.ready_file)
        self.env = env
        self.stderr_path = Path(run_dir) / "fsw.stderr"
        self.proc: subprocess.Popen | None = None
        self.exit_codes: list[int | None] = []
        self.keeper = Keeper(run_dir) if fsw_cmd.is_default else None

    def keep_checkpoint(self, k: int) -> None:
        """Keep edt-fsw's checkpoint of step k for the next start (bench.replay.checkpoint)."""
        if self.keeper is not None:
            self.keeper.keep(k)

    def restore_checkpoint(self) -> None:
        if self.keeper is not None:
            self.keeper.restore()

    def describe(self) -> str:
        rc = self.proc.poll() if self.proc is not None else None
        tail = ""
        if self.stderr_path.is_file():
            lines = self.stderr_path.read_text(errors="replace").strip().splitlines()[-3:]
            tail = "; its last lines: " + " | ".join(lines) if lines else ""
        state = "running" if rc is None else f"exited with {rc}"
        return f"{self.cmd.describe()} {state}{tail}"

    def ready(self) -> bool | None:
        """True once the flight software started last announced that it listens; None: this
        one does not announce it (the handshake's re-sends find it)."""
        return None if self.ready_file is None else self.ready_file.exists()

    def start(self) -> None:
        if self.argv is None:
            return
        if self.ready_file is not None:
            self.ready_file.unlink(missing_ok=True)      # the previous start's
        with open(self.stderr_path, "ab") as err:
            try:
                self.proc = subprocess.Popen(self.argv, stdout=err, stderr=subprocess.STDOUT,
                                             env=self.env, cwd=str(PROJECT_ROOT),
                                             start_new_session=True)
            except OSError as exc:
                raise BenchError(f"cannot start {self.cmd.describe()}: {exc}") from None

    def alive(self) -> bool:
        return self.argv is None or (self.proc is not None and self.proc.poll() is None)

    def stop(self) -> None:
        """SIGTERM (edt-fsw finishes its cycle and checkpoint), SIGKILL after the grace."""
        from telemetry.child import stop_child

        p, self.proc = self.proc, None
        if p is not None:
            # its whole process group (a launcher script and its program, docs/icd.md 3)
            self.exit_codes.append(stop_child(p, signal.SIGTERM, STOP_GRACE_S,
                                              group=True).returncode)


def prepare_run_dir(run_dir: Path, source: Source) -> None:
    """The flight software's folder: the original run's ``fsw.toml`` (or the defaults')."""
    run_dir.mkdir(parents=True, exist_ok=True)
    if source.fsw_toml is not None:
        shutil.copyfile(source.fsw_toml, run_dir / "fsw.toml")
    else:
        (run_dir / "fsw.toml").write_text(NO_FSW_TOML)


def feed(log, source: Source, fsw_cmd, bus_args, work: Path, step_timeout_s: float,
         startup_timeout_s: float):
    """Feed ``log`` to a flight software in ``work``; returns (Replayed, facts dict)."""
    import can

    from bench.replay.feed import Feeder, FswStartError
    from protocols.bus import enlarge_rcvbuf, open_bus
    from protocols.codec import Codec
    from protocols.secoc import load_key_file, write_key_file

    if log.restarts() and fsw_cmd.is_external:
        fsw_cmd.refuse_process_faults(["fsw_crash_restart"])
    prepare_run_dir(work, source)
    key_dir = Path(tempfile.mkdtemp(prefix="edt-replay-key-"))
    try:
        if fsw_cmd.key_file is not None:
            key_file, key = fsw_cmd.key_file, load_key_file(fsw_cmd.key_file)
        else:
            key_file = key_dir / "replay.key"
            key = write_key_file(key_file)
        bus_cfg, why = replay_bus(bus_args, own_group=not fsw_cmd.is_external)
        if fsw_cmd.is_external:
            print(f"edt-bench replay: --fsw external: starting no flight software; waiting "
                  f"{startup_timeout_s:g} s for its first authenticated answer ({why}; key "
                  f"{key_file})", file=sys.stderr, flush=True)
        try:
            bus, _ = open_bus(bus_cfg)
        except Exception as exc:  # noqa: BLE001
            raise BenchError(f"cannot open the replay's bus: {exc}") from None
        enlarge_rcvbuf(bus)
        child = FswChild(fsw_cmd, bus_cfg, key_file, work, log.period_ms / 1000.0)
        writer = can.CanutilsLogWriter(work / "replay.log", channel="replay")
        feeder = Feeder(bus, Codec(key=key), child, writer, step_timeout_s,
                        startup_timeout_s)
        try:
            out = feeder.run(log)
        except FswStartError as exc:
            raise BenchError(str(exc)) from None
        finally:
            child.stop()
            writer.stop()
            bus.shutdown()
    finally:
        shutil.rmtree(key_dir, ignore_errors=True)
    kept = child.keeper.kept if child.keeper is not None else {}
    return out, {"bus": why, "fsw": fsw_cmd.describe(), "fsw_exit_codes": child.exit_codes,
                 "checkpoints_kept": kept}
