"""One replay session: the source, the replay's bus and key, the flight software, the feeding.

:class:`Session` gets a working folder (the flight software's ``{run_dir}``: its
``fsw.toml``, stats, checkpoint and stderr; the replay's own log ``replay.log``), makes a
fresh key and opens the bus, starts the flight software as ``edt-bench run`` does
(:mod:`bench.loop.fsw_command`) -- before the log is read, when its first lines tell the step
(:func:`bench.replay.log.peek_period_ms`), so that the flight software's start-up (seconds)
overlaps the reading -- and feeds it (:class:`bench.replay.feed.Feeder`).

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
        self.period_s = period_s
        self._early = False        # started by start_early(), not yet taken by start()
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

    def start_early(self) -> None:
        """Start it now, before the feeding; the feeder's first :meth:`start` takes it."""
        self.start()
        self._early = self.proc is not None

    def start(self) -> None:
        if self._early:
            self._early = False
            return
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

        self._early = False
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


class Session:
    """The replay's key, bus and flight software, opened before the log is read: the flight
    software's start-up (imports, its kernels from the cache: seconds) then overlaps the
    reading. :meth:`feed` feeds it; :meth:`close` stops it and removes the key, whatever
    happened (a log that cannot be replayed stops it before its first frame).

    ``period_s``: the step the flight software is started for
    (:func:`bench.replay.log.peek_period_ms`; None: started only by :meth:`feed`, for the
    log's own step).
    """

    def __init__(self, source: Source, fsw_cmd, bus_args, work: Path, period_s: float | None):
        from protocols.bus import enlarge_rcvbuf, open_bus
        from protocols.secoc import load_key_file, write_key_file

        self.source, self.fsw_cmd, self.work = source, fsw_cmd, work
        self.bus = self.child = None
        self.key_dir = Path(tempfile.mkdtemp(prefix="edt-replay-key-"))
        try:
            prepare_run_dir(work, source)
            if fsw_cmd.key_file is not None:
                self.key_file, self.key = fsw_cmd.key_file, load_key_file(fsw_cmd.key_file)
            else:
                self.key_file = self.key_dir / "replay.key"
                self.key = write_key_file(self.key_file)
            self.bus_cfg, self.why = replay_bus(bus_args, own_group=not fsw_cmd.is_external)
            try:
                self.bus, _ = open_bus(self.bus_cfg)
            except Exception as exc:  # noqa: BLE001
                raise BenchError(f"cannot open the replay's bus: {exc}") from None
            enlarge_rcvbuf(self.bus)
            if period_s is not None and not fsw_cmd.is_external:
                self.child = FswChild(fsw_cmd, self.bus_cfg, self.key_file, work, period_s)
                self.child.start_early()
        except BaseException:
            self.close()
            raise

    def feed(self, log, step_timeout_s: float, startup_timeout_s: float):
        """Feed ``log`` to the flight software; returns (Replayed, facts dict)."""
        import can

        from bench.replay.feed import Feeder, FswStartError
        from protocols.codec import Codec

        fsw_cmd = self.fsw_cmd
        if log.restarts() and fsw_cmd.is_external:
            fsw_cmd.refuse_process_faults(["fsw_crash_restart"])
        period_s = log.period_ms / 1000.0
        if self.child is not None and self.child.period_s != period_s:
            self.child.stop()               # started for another step than the log's
            self.child = None
        if self.child is None:
            self.child = FswChild(fsw_cmd, self.bus_cfg, self.key_file, self.work, period_s)
        if fsw_cmd.is_external:
            print(f"edt-bench replay: --fsw external: starting no flight software; waiting "
                  f"{startup_timeout_s:g} s for its first authenticated answer ({self.why}; "
                  f"key {self.key_file})", file=sys.stderr, flush=True)
        child = self.child
        writer = can.CanutilsLogWriter(self.work / "replay.log", channel="replay")
        feeder = Feeder(self.bus, Codec(key=self.key), child, writer, step_timeout_s,
                        startup_timeout_s)
        try:
            out = feeder.run(log)
        except FswStartError as exc:
            raise BenchError(str(exc)) from None
        finally:
            child.stop()
            writer.stop()
        kept = child.keeper.kept if child.keeper is not None else {}
        return out, {"bus": self.why, "fsw": fsw_cmd.describe(),
                     "fsw_exit_codes": child.exit_codes, "checkpoints_kept": kept}

    def close(self) -> None:
        """Stop the flight software, close the bus, remove the key (idempotent)."""
        if self.child is not None:
            self.child.stop()
        if self.bus is not None:
            self.bus.shutdown()
            self.bus = None
        shutil.rmtree(self.key_dir, ignore_errors=True)
