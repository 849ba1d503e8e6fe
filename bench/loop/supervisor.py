"""``edt-bench run``: start the plant and the flight software as processes on one bus and
supervise them.

The flight software is ``edt-fsw`` by default, any command line with ``--fsw CMD``, or none at
all with ``--fsw external`` (the user runs it; the plant waits for its first authenticated
answer): :mod:`bench.loop.fsw_command`. Nothing here depends on ``edt-fsw``'s side channels
(its stats file, NVM file, output): its ``fsw_stats.json`` is read only when it is the one
flown, as an extra of the summary.

The run folder and what it holds: :mod:`bench.loop.run_folder`.

Trust: each run gets a fresh key for the authenticated ``EDT_SWITCH_CMD`` (32 random bytes in
a 0600 file in a private temporary folder, handed to both children as ``--key-file`` and to the
recorder, removed at the end; never written to the run folder or a log), unless ``--key-file``
names one (required with ``--fsw external``; the user's file is left where it is). The summary's
``bus_integrity`` (:mod:`bench.loop.recorder.integrity`) says whether the bus carried anything the
bench's own nodes did not send; if it did, ``ok`` is false (``edt-bench run`` exits 3).

Supervision: both processes are polled every 50 ms. A crash of either is reported with its
exit code and the last lines of its stderr, the other is stopped, and the summary is still
written; Ctrl-C or SIGTERM stops both (SIGINT, then SIGKILL after 10 s) and still writes the
summary. A
hard wall-time limit (from the duration, the speed and the timeouts) ends a run that hangs.
"""
from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

from bench.errors import BenchError
from bench.loop.run_folder import PROJECT_ROOT, fsw_table, runs_dir, wall_limit_s  # noqa: F401 (re-exported)
from bench.loop.run_setup import PreparedRun
from telemetry.child import stop_child

POLL_S = 0.05
PROGRESS_S = 5.0
STOP_GRACE_S = 10.0
#: How long the children may take to compile or load their kernels (a cold numba cache on a
#: loaded 2-core host: ~5 min measured) before the run is called hung; the run's own wall-time
#: limit counts from when both are ready.
COMPILE_BUDGET_S = 1800.0


def _raise_interrupt(signum, frame):
    raise KeyboardInterrupt(f"signal {signum}")


class Supervisor:
    """Runs one closed-loop session (see the module docstring).

    Parameters
    ----------
    cfg : dict
        Resolved configuration (bench.loop.scenario.resolve).
    bus_args : argparse.Namespace or dict
        The bus flags (protocols.bus), resolved once here and handed to both children.
    out_dir : Path
        The run folder.
    rerun_mode : str
        ``off``, ``save[:FILE.rrd]``, ``spawn`` or ``serve[:ADDR]`` (bench.loop.view.rerun_session).
    log : callable
        Progress sink (stderr).
    observers : sequence
        Watchers of the run (e.g. :class:`bench.loop.results.narrator.Narrator`): ``start(self,
        recorder)`` once the recorder listens, ``stop()`` when it has stopped.
    fsw : bench.loop.fsw_command.FswCommand
        The flight software to fly (default ``edt-fsw``).
    """

    def __init__(self, cfg: dict, bus_args, out_dir: Path, rerun_mode: str = "off",
                 mavlink: str = "off", log=None, python: str = sys.executable,
                 observers: tuple = (), fsw=None):
        from bench.loop.fsw_command import FswCommand

        self.cfg = cfg
        self.fsw = fsw if fsw is not None else FswCommand()
        self.bus_args = bus_args
        self.out = Path(out_dir)
        self.rerun_mode = rerun_mode
        self.mavlink_url = mavlink
        self.log = log or (lambda m: print(m, file=sys.stderr, flush=True))
        self.python = python
        self.observers = tuple(observers)
        self.procs: dict[str, subprocess.Popen] = {}
        self.events: list[str] = []
        self.interrupted = False
        self.pumps: dict = {}                   # child name -> its LogPump (the latest)
        self.child_cmds: dict[str, list[str]] = {}
        self.child_fds: dict[str, tuple[int, ...]] = {}   # file descriptors a child inherits
        self.rcs: dict[str, int | None] = {}   # exit codes of the children
        self.crash: dict | None = None          # what ended the run abnormally
        self.t_start = time.monotonic()
        self.prepared: PreparedRun | None = None   # by run(): _prepare()'s
        self.view = None                            # by _run(): the Rerun side
        self.gnd_stats: dict | None = None          # the GND node's counts, after the run
        self.fsw_scheduler: str | None = None       # what the flight software was started under

    # ---- set-up -----------------------------------------------------------------------------
    def _prepare(self) -> "PreparedRun":
        """The run's shared settings (:func:`bench.loop.run_setup.prepare`)."""
        from bench.loop.run_children import RunChildren
        from bench.loop.run_setup import prepare

        def children_of(child_env, bus_cfg):
            # the supervisor's faults (kill, stop, link, disk) see the children, not it
            return RunChildren(self.procs, self.spawn, self.out, child_env, bus_cfg,
                               self.events, self.log)

        return prepare(self.cfg, self.bus_args, self.out, self.fsw, self.rerun_mode,
                       children_of)

    # The prepared run's settings, read-only, for the supervisor and its observers.
    bus_cfg = property(lambda self: self.prepared.bus_cfg)
    bus_why = property(lambda self: self.prepared.bus_why)
    injections = property(lambda self: self.prepared.injections)
    process_faults = property(lambda self: self.prepared.process_faults)
    child_env = property(lambda self: self.prepared.child_env)
    key_file = property(lambda self: self.prepared.key_file)
    key = property(lambda self: self.prepared.key)
    fsw_values = property(lambda self: self.prepared.fsw_values)
    recording_id = property(lambda self: self.prepared.recording_id)

    def _fsw_argv(self, rerun_child: dict) -> list[str] | None:
        """The flight software's command line (None: ``--fsw external``, nothing to start)."""
        from bench.loop.fsw_command import edt_fsw_argv

        if self.fsw.is_external:
            return None
        if self.fsw.is_default:
            return edt_fsw_argv(self.python, self.out, self.key_file, self.cfg["run"]["step_s"],
                                rerun_child.get("fsw", "off"), self.recording_id)
        return self.fsw.argv(self.fsw_values)

    def _start_children(self, rerun_child: dict):
        import shlex

        fsw_cmd = self._fsw_argv(rerun_child)
        plant_cmd = [self.python, "-m", "bench.commands.plant", "--config",
                     str(self.out / "config.json"), "--out", str(self.out),
                     "--key-file", str(self.key_file),
                     "--rerun", rerun_child.get("plant", "off"),
                     "--rerun-recording-id", self.recording_id]
        if self.child_fds.get("plant"):
            plant_cmd += ["--recorder-fd", str(self.child_fds["plant"][0])]
        self.child_cmds = {"plant": plant_cmd}
        if fsw_cmd is not None:
            self.child_cmds["fsw"] = fsw_cmd
        else:
            self.log(f"edt-bench run: --fsw external: starting no flight software; the plant "
                     f"waits {self.cfg['run']['startup_timeout_s']:g} s for its first "
                     f"authenticated answer on {self.fsw_values['interface']} "
                     f"{self.fsw_values['channel']} (key {self.key_file})")
        (self.out / "commands.txt").write_text(
            "\n".join(shlex.join(c) for c in self.child_cmds.values()) + "\n")
        for ready in self._ready_files().values():
            ready.unlink(missing_ok=True)       # a reused run folder's
        for name in self.child_cmds:
            self.spawn(name)

    def spawn(self, name: str) -> None:
        """Start child ``name`` (again, for a restart), its output through a LogPump that
        appends to ``<name>.stderr``."""
        from bench.loop.child_output import LogPump

        import shlex

        cmd = self.child_cmds[name]
        env = self.child_env
        if name == "fsw":
            env = dict(env, **self.fsw.environment(self.fsw_values))
        env = dict(env, **self._ready_env(name))
        pump = LogPump(self.out / f"{name}.stderr")
        try:
            self.procs[name] = subprocess.Popen(
                cmd, stdout=pump.fd, stderr=subprocess.STDOUT, env=env,
                cwd=str(PROJECT_ROOT), start_new_session=True,
                pass_fds=self.child_fds.get(name, ()))
        except OSError as exc:
            who = self.fsw.describe() if name == "fsw" else name
            raise BenchError(f"cannot start {who} ({shlex.join(cmd)}): "
                             f"{exc.strerror or exc}") from None
        finally:
            pump.started()
        self.pumps[name] = pump
        if name == "fsw":
            from bench.loop import realtime
            self.fsw_scheduler = realtime.child_under(
                self.procs[name].pid, self.cfg["run"].get("rt_priority", 0), self.events)

    def _ready_files(self) -> dict:
        """The children that announce their kernels loaded (jitcache.watch.announce_ready):
        the plant, and the flight software when it is edt-fsw. Name -> file."""
        names = ("plant", "fsw") if self.fsw.is_default else ("plant",)
        return {n: self.out / f"{n}.ready" for n in names}

    def _ready_env(self, name: str) -> dict:
        files = self._ready_files()
        env = {"EDT_READY_FILE": str(files[name])} if name in files else {}
        if name == "plant" and "fsw" in files:   # the handshake's timeout waits for edt-fsw
            env["EDT_PEER_READY_FILE"] = str(files["fsw"])
        return env

    def _not_ready(self) -> list[str]:
        return [n for n, f in self._ready_files().items() if not f.exists()]

    # ---- supervision ------------------------------------------------------------------------
    def _stop(self, name: str, sig=signal.SIGINT) -> int | None:
        rc, killed = stop_child(self.procs.get(name), sig, STOP_GRACE_S, group=name == "fsw")
        if killed:
            self.events.append(f"{name} did not stop within {STOP_GRACE_S:g} s: killed")
        return rc

    def run(self) -> dict:
        """Run the session; return the summary (also written to ``summary.json``)."""
        self.prepared = self._prepare()
        try:
            return self._run()
        finally:
            if self.prepared.key_dir is not None:
                shutil.rmtree(self.prepared.key_dir, ignore_errors=True)

    def _run(self) -> dict:
        from bench.loop.view.rerun_session import SupervisorView

        self.log(f"edt-bench run: {self.bus_why}")
        self.log(f"edt-bench run: run folder {self.out}")
        # The Rerun server/viewer child (spawn, serve) must be up before the children connect.
        self.view = view = SupervisorView(self.rerun_mode, self.recording_id, self.out,
                                          log=self.log)
        rerun_child = view.start()
        mav = self._open_mavlink()
        recorder = self._start_recorder(mav)
        view.watch(recorder)  # bus-health series for the dashboard
        for obs in self.observers:
            obs.start(self, recorder)
        self.t_start = time.monotonic()
        # SIGTERM (a CI timeout, kill PID) stops the run like Ctrl-C: the children live in
        # their own sessions and would otherwise be orphaned.
        prev_term = signal.signal(signal.SIGTERM, _raise_interrupt)
        try:
            self._start_children(rerun_child)
            self.process_faults.start(recorder)
            self._supervise(recorder)
        except KeyboardInterrupt:
            self.interrupted = True
            self.log("edt-bench run: interrupted; stopping both processes")
        finally:
            signal.signal(signal.SIGTERM, prev_term)
            self.process_faults.finish(recorder)   # SIGCONT, link up: before the stop
            self._stop_children()
            wall_s = time.monotonic() - self.t_start
            rec_stats = recorder.stop()
            for fd in self.child_fds.pop("plant", ()):
                os.close(fd)
            for obs in self.observers:
                obs.stop()
            for pump in self.pumps.values():
                pump.close()
            if mav is not None:
                mav.close()
        rrd = view.finish(interrupted=self.interrupted)
        self.process_faults.release_storage()
        mav_stats = mav.stats() if mav is not None else {"enabled": False}
        self.gnd_stats = mav_stats.get("gnd_node")      # the GND node observes GND_CMD's ID
        summary = self._summarise(rec_stats, wall_s, self.rcs, self.crash, rrd)
        summary["mavlink"] = mav_stats
        try:
            (self.out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
        except OSError as exc:
            self.log(f"edt-bench run: warning: cannot write summary.json in {self.out}: "
                     f"{exc.strerror or exc} (the summary is only on stdout)")
        return summary

    def _open_mavlink(self):
        """The ground link (bench.loop.ground.node): ``mavlink`` is off/None or a
        bench.loop.ground.mavlink_link.resolve() tuple (host, port, key)."""
        if not self.mavlink_url or self.mavlink_url == "off":
            return None
        from bench.loop.ground.node import open_ground_link
        return open_ground_link(self.mavlink_url, self.bus_cfg, self.key, self.cfg, self.log)

    def _start_recorder(self, mav):
        """The passive recorder on a bus connection of its own, started before the children."""
        from bench.loop.recorder.node import Recorder
        from protocols.bus import open_bus

        try:
            rec_bus, _ = open_bus(dict(self.bus_cfg))
        except Exception as exc:  # noqa: BLE001
            raise BenchError(f"recorder: {exc}") from None
        chan = str(self.bus_cfg.get("channel")) if self.bus_cfg["interface"] == "socketcan" \
            else "udp0"
        reporter = None
        from bench.loop.plant_node.pacing import parse_speed
        if parse_speed(self.cfg["run"]["speed"]) is None:
            # lock-step loses nothing: the plant waits for the recorder (bench.loop.backpressure)
            from bench.loop.backpressure import StepReporter
            read_fd, write_fd = os.pipe()
            self.child_fds["plant"] = (read_fd,)
            reporter = StepReporter(write_fd)
        return Recorder(rec_bus, self.out / "bus.log", channel=chan, mavlink=mav, key=self.key,
                        step_s=self.cfg["run"]["step_s"], reporter=reporter,
                        rcvbuf_bytes=self.cfg["run"]["recorder_rcvbuf_bytes"]).start()

    def _supervise(self, recorder) -> None:
        """Poll until the plant ends, the flight software crashes or the wall-time limit passes; sets
        ``self.rcs`` and ``self.crash``."""
        limit = wall_limit_s(self.cfg) + self.process_faults.extra_wall_s()
        last_progress = self.t_start
        t_ready = None               # when both children had their kernels in
        while True:
            time.sleep(POLL_S)
            if self._children_ended():
                return
            now = time.monotonic()
            if t_ready is None and not self._not_ready():
                t_ready = now        # the run's limit counts from here
            if t_ready is None and now - self.t_start > COMPILE_BUDGET_S:
                what = (f"{' and '.join(self._not_ready())} not ready (numba kernels compiled "
                        f"or loaded) within {COMPILE_BUDGET_S:g} s")
            elif t_ready is not None and now - t_ready > limit:
                what = f"wall-time limit {limit:.0f} s exceeded (hung?)"
            else:
                what = None
            if what is not None:
                self.crash = {"process": "supervisor", "exit_code": None, "stderr_tail": what}
                self.events.append(what)
                return
            if now - last_progress >= PROGRESS_S:
                last_progress = now
                self._progress(recorder, now - self.t_start)

    def _children_ended(self) -> bool:
        """True when the plant has exited, or the flight software did (not by a fault): the
        run is over."""
        prc = self.procs["plant"].poll()
        fsw = self.procs.get("fsw")
        frc = fsw.poll() if fsw is not None else None
        if prc is not None:
            self.rcs["plant"] = prc
            if prc != 0:
                self.crash = {"process": "plant", "exit_code": prc,
                              "stderr_tail": self._tail("plant")}
            return True
        if frc is not None and not self.process_faults.killed(fsw.pid):
            self.rcs["fsw"] = frc
            self.crash = {"process": "fsw", "command": self.fsw.describe(), "exit_code": frc,
                          "stderr_tail": self._tail("fsw")}
            self.log(f"edt-bench run: {self.fsw.describe()} exited with code {frc}; stopping "
                     f"the plant")
            self.rcs["plant"] = self._stop("plant")
            return True
        return False

    def _tail(self, name: str) -> str:
        """The last lines a child wrote (its LogPump's memory: the file may be incomplete)."""
        pump = self.pumps.get(name)
        if pump is None:
            return ""
        pump.close(timeout_s=2.0)
        return pump.last_lines()

    def _progress(self, recorder, wall_s: float) -> None:
        if recorder.sim_time_s < 0:
            waiting = self._not_ready()
            self.log(f"edt-bench run: starting the plant and {self.fsw.describe()} (wall "
                     f"{wall_s:.0f} s; " + (f"waiting for {' and '.join(waiting)} to load or "
                                            f"compile its numba kernels)" if waiting else
                                            "kernels loaded)"))
        else:
            self.log(f"edt-bench run: sim t = {recorder.sim_time_s:.0f} s of "
                     f"{self.cfg['run']['duration_s']:g} s, wall {wall_s:.0f} s")

    def _stop_children(self) -> None:
        """Stop whatever still runs (the plant first, SIGINT; the flight software with
        SIGTERM, SIGKILL after :data:`STOP_GRACE_S`)."""
        if self.rcs.get("plant") is None:
            self.rcs["plant"] = self._stop("plant")
        if "fsw" not in self.rcs and "fsw" in self.procs:
            self.rcs["fsw"] = self._stop("fsw", signal.SIGTERM)

    # ---- results ----------------------------------------------------------------------------
    def _summarise(self, rec_stats, wall_s, rcs, crash, rrd) -> dict:
        from bench.loop.run_summary import RunOutcome, summarise

        logs = {f"{name}.stderr": pump.error for name, pump in self.pumps.items()}
        return summarise(self.out, self.cfg, self.prepared, self.fsw, RunOutcome(
            rec_stats=rec_stats, wall_s=wall_s, rcs=rcs, crash=crash, rrd=rrd,
            interrupted=self.interrupted, events=self.events, log_errors=logs,
            gnd_stats=self.gnd_stats, fsw_scheduler=self.fsw_scheduler))
