"""The campaign's sessions side by side (``edt-bench verify --jobs N``).

The sessions are independent closed-loop runs, and most of a campaign's wall time is spent
waiting on the paced ones (the ``active`` session, 700 s at 5x, is ~140 s of a ~250 s
campaign on a 2-core host; the lock-step ones take seconds). With ``--jobs N`` up to N of them
run at once, each in a process of its own (``spawn``: nothing of this process's threads or
sockets is inherited), longest first, so the campaign takes about as long as its longest
session.

What keeps them apart:

* **the bus**: each session's run takes a ``udp_host`` group and port of its own, as every
  ``edt-bench run`` does when nothing names one; and as root each session's process moves
  into a loopback-only network namespace of its own (:func:`bench.netns.enter_own_netns`)
  before it starts its run, so that the ``active`` session's ``bus_down`` (``lo`` down for
  3 s) reaches only that session, and FLT-03 is measured even when ``edt-bench verify`` runs in the
  machine's namespace. On SocketCAN every session would share the one channel and hear the
  others' frames, so ``--jobs`` above 1 is refused there, as it is with ``--fsw external`` (the
  operator starts one flight software at a time) and with a named group or port where no
  namespaces can be made (not root).
* **signals**: each session's process is a process group of its own, so a Ctrl-C at the
  terminal reaches only ``edt-bench verify``, which passes one SIGINT to every session that
  runs (each supervisor stops its run as on Ctrl-C and writes its summary) and starts no
  other; SIGTERM to ``verify`` does the same; and a session's process gets SIGTERM when
  ``verify`` dies (``PR_SET_PDEATHSIG``), so that none runs on alone. A session whose process
  died is ``error``; the others go on.
* **the verdict**: each session is measured from its own run folder only, exactly as in a
  serial campaign; only the order in which they run and the machine's load beside them
  change. The timing requirements are judged against their bounds as always, so a machine
  too slow for N sessions at once fails them rather than passing them.
"""
from __future__ import annotations

import argparse
import ctypes
import multiprocessing
import os
import signal
import sys
from multiprocessing.connection import wait

from bench.errors import BenchError
from bench.verify.records import SessionData
from bench.verify.sessions import Session

#: Lock-step sessions' rough speed, for the longest-first order only [sim s per wall s].
_LOCKSTEP_RATE = 300.0
#: How long the sessions get to stop after a Ctrl-C before they are killed [s].
_STOP_GRACE_S = 60.0
_PR_SET_PDEATHSIG = 1


def expected_wall_s(session: Session) -> float:
    """A session's rough wall time [s], to start the longest first (paced: its duration over
    its speed; lock-step: a few seconds)."""
    speed = session.overrides.get("run.speed", "lockstep")
    try:
        return session.duration_s / float(speed)
    except ValueError:
        return session.duration_s / _LOCKSTEP_RATE


def check_jobs(jobs: int, args, fsw) -> None:
    """Refuse a ``--jobs`` the bus or the flight software cannot take (BenchError)."""
    if jobs < 1:
        raise BenchError(f"--jobs must be 1 or more (got {jobs})")
    if jobs == 1:
        return
    if fsw.is_external:
        raise BenchError("--jobs above 1 needs a flight software the bench starts: with --fsw "
                         "external you start one for each session in turn; use --jobs 1")
    from protocols.bus import resolve_bus_config

    cfg, why = resolve_bus_config(args)
    if cfg.get("interface") != "udp_host":
        raise BenchError(f"--jobs above 1 runs sessions side by side, each on a bus of its own, "
                         f"which only udp_host gives ({why}): on one SocketCAN channel every "
                         f"session would hear the others' frames as forged; use -i udp_host, "
                         f"or --jobs 1")
    if named_bus(args) and not can_isolate():
        raise BenchError(f"--jobs above 1 with a udp_host group or port named ({why}) needs a "
                         f"network namespace per session, which needs root: name none (each "
                         f"session then takes one of its own) or use --jobs 1")


def named_bus(args) -> bool:
    """Whether the options name the udp_host group or port every session would then take:
    by edt-bench run's own rule (a run takes a fresh group and port when nothing names one),
    two resolutions for a run give the same bus only when it is named."""
    from protocols.bus import resolve_bus_config

    a, _ = resolve_bus_config(args, own="run")
    b, _ = resolve_bus_config(args, own="run")
    return (a.get("channel"), a.get("port")) == (b.get("channel"), b.get("port"))


def can_isolate() -> bool:
    """Whether each session can have a network namespace of its own."""
    from bench.netns import can_enter_own_netns

    return can_enter_own_netns()


def _not_run(session: Session, out, why: str) -> SessionData:
    return SessionData(session.name, out / session.name, {}, 0.0, f"not run: {why}")


def _session_process(conn, run_session, session: Session, args, fsw, out, index: int,
                     total: int, isolate: bool) -> None:
    """In a session's process: a process group of its own, SIGTERM when verify dies, a
    network namespace of its own when ``isolate``; then the session; its records to ``conn``
    (None when interrupted)."""
    os.setpgrp()
    try:
        ctypes.CDLL(None, use_errno=True).prctl(_PR_SET_PDEATHSIG, signal.SIGTERM)
    except (OSError, AttributeError):
        pass
    if os.getppid() == 1:               # verify died before the line above
        return
    signal.signal(signal.SIGTERM, signal.default_int_handler)   # a clean stop, as Ctrl-C
    prefix = f"[{session.name}] "
    data = None
    try:
        if isolate:
            from bench.netns import enter_own_netns
            try:
                why = enter_own_netns()
            except Exception as exc:  # noqa: BLE001 - ip missing or failing: say so, run nothing
                why = f"{type(exc).__name__}: {exc}"
            if why is not None:
                data = _not_run(session, out, f"no network namespace of its own ({why}); use "
                                f"--jobs 1, or EDT_NO_NETNS=1 to share the bench's")
        if data is None:
            data = run_session(session, args, fsw, out, index, total, prefix=prefix,
                               shared_netns=not isolate)
    except KeyboardInterrupt:
        data = None
    try:
        conn.send(data)
        conn.close()
    except OSError:                     # verify is gone (SIGKILL): nobody to tell
        pass


def run_parallel(run_session, sessions: list[Session], args, fsw, out, jobs: int,
                 log) -> dict[str, SessionData]:
    """Run ``sessions`` ``jobs`` at a time through ``run_session`` (a module-level function:
    the sessions' processes import it by name); their records in the plan's order.

    A session whose process died is recorded with the error (its requirements are then
    ``error``); Ctrl-C or SIGTERM stops every session and raises KeyboardInterrupt.
    """
    total = len(sessions)
    index = {s.name: i for i, s in enumerate(sessions, 1)}
    pending = sorted(sessions, key=expected_wall_s, reverse=True)
    log(f"{min(jobs, total)} sessions at a time (--jobs {jobs}), longest first: "
        f"{', '.join(s.name for s in pending)}")
    # the parsed options without the CLI's own entries (``_module``: the command's module)
    args = argparse.Namespace(**{k: v for k, v in vars(args).items() if not k.startswith("_")})
    isolate = can_isolate()
    ctx = multiprocessing.get_context("spawn")
    running: dict = {}                  # connection -> (process, session)
    done: dict[str, SessionData] = {}
    interrupted = False
    prev_term = signal.signal(signal.SIGTERM, signal.default_int_handler)
    try:
        while pending or running:
            while pending and len(running) < jobs:
                s = pending.pop(0)
                here, there = ctx.Pipe(duplex=False)
                proc = ctx.Process(target=_session_process, name=f"verify-{s.name}",
                                   args=(there, run_session, s, args, fsw, out, index[s.name],
                                         total, isolate))
                proc.start()
                there.close()
                running[here] = (proc, s)
            for conn in wait(list(running), timeout=1.0):
                proc, s = running.pop(conn)
                try:
                    data = conn.recv()
                except (EOFError, OSError):
                    proc.join(timeout=10)
                    data = SessionData(s.name, out / s.name, {}, 0.0,
                                       f"its process died (exit code {proc.exitcode})")
                    log(f"session {s.name} could not run: {data.error}")
                conn.close()
                proc.join(timeout=10)
                if data is None:
                    interrupted = True
                    pending.clear()
                    continue
                done[s.name] = data
    except KeyboardInterrupt:
        interrupted = True
        _stop(list(running.values()))
    finally:
        signal.signal(signal.SIGTERM, prev_term)
    if interrupted:
        raise KeyboardInterrupt
    return {s.name: done[s.name] for s in sessions}


def _stop(running: list) -> None:
    """One SIGINT to each session that runs (its supervisor stops its run and writes its
    summary), then wait; one still running after :data:`_STOP_GRACE_S` is killed."""
    for proc, _s in running:
        try:
            os.kill(proc.pid, signal.SIGINT)
        except OSError:
            pass
    for proc, s in running:
        proc.join(timeout=_STOP_GRACE_S)
        if proc.is_alive():
            print(f"edt-bench verify: session {s.name} did not stop in {_STOP_GRACE_S:g} s; "
                  f"killed", file=sys.stderr, flush=True)
            proc.kill()
            proc.join(timeout=10)
