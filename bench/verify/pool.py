"""The campaign's sessions side by side (``edt-bench verify --jobs N``).

The sessions are independent closed-loop runs, and most of a campaign's wall time is spent
waiting on the paced ones (the ``active`` session, 700 s at 5x, is ~140 s of a ~250 s
campaign on a 2-core host; the lock-step ones take seconds). With ``--jobs N`` up to N of them
run at once, each in a worker process of its own (``spawn``: nothing of this process's
threads or sockets is inherited), longest first, so the campaign takes about as long as its
longest session.

What keeps them apart:

* **the bus**: each session's run takes a ``udp_host`` group and port of its own, as every
  ``edt-bench run`` does when nothing names one; and as root each worker moves into a
  loopback-only network namespace of its own (:func:`bench.netns.enter_own_netns`) before its
  first session, so that the ``active`` session's ``bus_down`` (``lo`` down for 3 s) reaches
  only that session, and FLT-03 is measured even when ``edt-bench verify`` runs in the
  machine's namespace. On SocketCAN every session would share the one channel and hear the
  others' frames, so ``--jobs`` above 1 is refused there, as it is with ``--fsw external`` (the
  operator starts one flight software at a time) and with a named group or port where no
  namespaces can be made (not root).
* **the verdict**: each session is measured from its own run folder only, exactly as in a
  serial campaign; only the order in which they run and the machine's load beside them
  change. The timing requirements are judged against their bounds as always, so a machine
  too slow for N sessions at once fails them rather than passing them.
"""
from __future__ import annotations

import argparse
import multiprocessing
import os
import sys
from concurrent.futures import ProcessPoolExecutor, as_completed
from concurrent.futures.process import BrokenProcessPool

from bench.errors import BenchError
from bench.verify.records import SessionData
from bench.verify.sessions import Session

#: Why this worker's sessions share the caller's network namespace (None: it has its own).
_WORKER_NETNS: str | None = None
#: Lock-step sessions' rough speed, for the longest-first order only [sim s per wall s].
_LOCKSTEP_RATE = 300.0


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
                         f"session would hear the others' frames as forged; use --jobs 1")
    if named_bus(args) and not can_isolate():
        raise BenchError(f"--jobs above 1 with a udp_host group or port named ({why}) needs a "
                         f"network namespace per session, which needs root: name none (each "
                         f"session then takes one of its own) or use --jobs 1")


def named_bus(args) -> bool:
    """Whether the options name a udp_host group or port (then every session takes that one)."""
    from protocols.bus import resolve_bus_config
    from protocols.udp_host import DEFAULT_GROUP

    cfg, _why = resolve_bus_config(args)
    return "port" in cfg or cfg.get("channel") != DEFAULT_GROUP


def can_isolate() -> bool:
    """Whether each worker can have a network namespace of its own (root, EDT_NO_NETNS unset)."""
    return os.geteuid() == 0 and os.environ.get("EDT_NO_NETNS") != "1"


def _worker_init() -> None:
    global _WORKER_NETNS
    from bench.netns import enter_own_netns

    try:
        _WORKER_NETNS = enter_own_netns()
    except RuntimeError as exc:
        _WORKER_NETNS = str(exc)


def _run_one(run_session, session: Session, args, fsw, out, index: int, total: int,
             named: bool):
    """In a worker: one session (``run_session``: the campaign's), its lines prefixed with its
    name. ``named``: the options name the bus, which a session may then use only in a
    namespace of its own."""
    if _WORKER_NETNS is not None:
        print(f"[{session.name}] edt-bench verify: this session shares the bench's network "
              f"namespace ({_WORKER_NETNS})", file=sys.stderr, flush=True)
        if named:
            return SessionData(session.name, out / session.name, {}, 0.0,
                               f"not run: the bus is named, and its worker could not have a "
                               f"network namespace of its own ({_WORKER_NETNS}); use --jobs 1")
    try:
        return run_session(session, args, fsw, out, index, total, prefix=f"[{session.name}] ")
    except KeyboardInterrupt:
        return None


def _interrupt(pool: ProcessPoolExecutor) -> None:
    """Ctrl-C reached this process alone (``kill -INT``): pass it on to the sessions that run
    (each supervisor stops its run as on Ctrl-C), start no other."""
    import signal

    workers = list((getattr(pool, "_processes", None) or {}).values())  # shutdown forgets them
    pool.shutdown(wait=False, cancel_futures=True)
    for proc in workers:
        try:
            os.kill(proc.pid, signal.SIGINT)
        except OSError:
            pass


def run_parallel(run_session, sessions: list[Session], args, fsw, out, jobs: int,
                 log) -> dict[str, SessionData]:
    """Run ``sessions`` ``jobs`` at a time through ``run_session`` (a module-level function:
    the workers import it by name); their records in the plan's order.

    A session whose worker died is recorded with the error (its requirements are then
    ``error``); Ctrl-C stops every session and raises KeyboardInterrupt.
    """
    total = len(sessions)
    index = {s.name: i for i, s in enumerate(sessions, 1)}
    order = sorted(sessions, key=expected_wall_s, reverse=True)
    log(f"{min(jobs, total)} sessions at a time (--jobs {jobs}), longest first: "
        f"{', '.join(s.name for s in order)}")
    done: dict[str, SessionData] = {}
    interrupted = False
    # the parsed options without the CLI's own entries (``_module``: the command's module)
    args = argparse.Namespace(**{k: v for k, v in vars(args).items() if not k.startswith("_")})
    ctx = multiprocessing.get_context("spawn")
    with ProcessPoolExecutor(max_workers=min(jobs, total), mp_context=ctx,
                             initializer=_worker_init) as pool:
        named = named_bus(args)
        futures = {pool.submit(_run_one, run_session, s, args, fsw, out, index[s.name],
                               total, named): s
                   for s in order}
        try:
            for fut in as_completed(futures):
                s = futures[fut]
                try:
                    data = fut.result()
                except BrokenProcessPool as exc:
                    data = SessionData(s.name, out / s.name, {}, 0.0,
                                       f"its worker process died: {exc}")
                    log(f"session {s.name} could not run: {data.error}")
                if data is None:
                    interrupted = True
                    continue
                done[s.name] = data
        except KeyboardInterrupt:
            interrupted = True
            _interrupt(pool)
    if interrupted:
        raise KeyboardInterrupt
    return {s.name: done[s.name] for s in sessions}
