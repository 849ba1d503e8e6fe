"""Run the campaign: the sessions the selected requirements need, then each measure.

Each session is one :class:`bench.loop.supervisor.Supervisor` run (the plant, the flight
software under test, the passive recorder) with the campaign's :class:`ScriptNode` as an
observer, in a run folder of its own under the campaign folder. Progress goes to stderr: a
line per session as it starts and ends, and the supervisor's own lines every 5 s.
"""
from __future__ import annotations

import json
import sys
import time
from dataclasses import dataclass
from datetime import datetime, timezone
from pathlib import Path

from bench.errors import BenchError
from bench.netns import netns_of
from bench.verify import junit, measures
from bench.verify.outcome import Outcome
from bench.verify.pool import check_jobs, run_parallel
from bench.verify.records import SessionData
from bench.verify.script import ScriptNode
from bench.verify.sessions import Session, plan


#: The fault a requirement's measure needs (left out: the requirement is not measured).
FAULT_OF = {"FLT-03": "bus_down", "FLT-04": "fsw_crash_restart"}


@dataclass
class CampaignResult:
    outcomes: list[Outcome]
    out: Path
    wall_s: float
    fsw: str
    junit: Path | None
    sessions: dict
    jobs: int = 1
    rt_priority: int = 0

    def to_json(self) -> dict:
        return {"fsw": self.fsw, "ok": all(o.status == "passed" for o in self.outcomes),
                "campaign_folder": str(self.out), "wall_s": round(self.wall_s, 3),
                "jobs": self.jobs, "rt_priority": self.rt_priority,
                "junit": str(self.junit) if self.junit else None,
                "sessions": {n: {"run_folder": str(d.out), "wall_s": round(d.wall_s, 3),
                                 "started_unix_s": d.started_unix_s, "netns": d.netns,
                                 "steps": d.steps, "error": d.error}
                             for n, d in self.sessions.items()},
                "requirements": [o.to_json() for o in self.outcomes]}


def campaign_dir(out: str | None) -> Path:
    from bench.loop.supervisor import runs_dir

    if out:
        return Path(out)
    stamp = datetime.now(timezone.utc).strftime("%Y%m%dT%H%M%S.%fZ")[:-4]
    return runs_dir(None).parent / f"verify-{stamp}"


def _log(msg: str, prefix: str = "") -> None:
    print(f"{prefix}edt-bench verify: {msg}", file=sys.stderr, flush=True)


def _left_out(session: Session, args, fsw, shared_netns: bool = False) -> dict[str, str]:
    """The session's faults this host or this flight software cannot take, and why:
    bus_down needs root or a network namespace of the bench's own, and one no other session
    shares (``shared_netns``: --jobs without a namespace per session); a restart needs a
    flight software the bench started (not --fsw external)."""
    out = {}
    for f in session.faults:
        name = f.split("@")[0]
        if name == "bus_down" and shared_netns:
            out[name] = ("with --jobs the sessions share one network namespace here (not root, "
                         "or EDT_NO_NETNS=1): taking the bus down would cut the others' too")
            continue
        if name == "fsw_crash_restart" and fsw.is_external:
            out[name] = "with --fsw external the bench did not start the flight software and " \
                        "cannot restart it"
        if name == "bus_down":
            from protocols.bus import resolve_bus_config

            from bench.faults.link import Link
            try:
                bus_cfg, _ = resolve_bus_config(args)
                Link.for_bus(bus_cfg)
            except Exception as exc:  # noqa: BLE001 - BenchError, or a bus that won't resolve
                out[name] = str(exc)
    return out


def run_session(session: Session, args, fsw, out: Path, index: int, total: int,
                prefix: str = "", shared_netns: bool = False) -> SessionData:
    """One session through the supervisor; its records (or why it could not run). ``prefix``
    starts each of its progress lines (the session's name when sessions run side by side);
    ``shared_netns``: other sessions run beside it in its network namespace."""
    def log(msg: str) -> None:
        _log(msg, prefix)

    from bench.loop import scenario as sc
    from bench.loop.supervisor import Supervisor

    problems = _left_out(session, args, fsw, shared_netns)
    for name, why in problems.items():
        log(f"session {session.name}: {name} left out: {why}")
    session.faults = [f for f in session.faults if f.split("@")[0] not in problems]
    cli = dict(session.config_cli(), **{"run.startup_timeout_s": fsw.wait_s,
                                         "run.rt_priority": rt_priority_of(args)})
    cfg = sc.resolve(None, cli=cli, environ={}, faults=session.faults)
    folder = out / session.name
    speed = cfg["run"]["speed"]
    log(f"session {index} of {total}: {session.name}, {session.duration_s:g} s "
        f"{'lock-step' if speed == 'lockstep' else 'at ' + str(speed) + ' x real time'}, "
        f"for {', '.join(r.id for r in session.requirements)}; run folder {folder}")
    if fsw.is_external:
        # each session's plant starts again at step 0, which a flight software that answered
        # later steps must refuse as a replay (docs/icd.md 6.1): it needs a fresh start
        log(f"--fsw external: start (or restart) your flight software for session "
            f"{session.name} now; the plant waits {cfg['run']['startup_timeout_s']:g} s for "
            f"its first authenticated answer")
    script = ScriptNode(session.events, log=log)
    started = time.time()
    t0 = time.monotonic()
    error = None
    try:
        sup = Supervisor(cfg, args, folder, rerun_mode="off", mavlink="off",
                         observers=(script,) if session.events else (), fsw=fsw,
                         log=lambda m: print(f"{prefix}{m}", file=sys.stderr, flush=True))
        summary = sup.run()
    except BenchError as exc:
        summary, error = {}, str(exc)
        log(f"session {session.name} could not run: {exc}")
    wall = time.monotonic() - t0
    if summary.get("interrupted"):
        raise KeyboardInterrupt
    log(f"session {session.name} done in {wall:.0f} s: {summary.get('steps', 0)} steps"
        + ("" if summary.get("completed") else
           f" (not completed: {(summary.get('crash') or {}).get('stderr_tail', error or '')}"
           f"{summary.get('startup_error') or ''})"))
    return SessionData(session.name, folder, summary, wall, error, cfg, problems, started,
                       netns_of())


def measure(req, runs: dict[str, SessionData]) -> Outcome:
    """One requirement's outcome from the sessions run."""
    used = [n for n in req.sessions if n in runs]
    first = runs.get(req.sessions[0])
    wall = sum(runs[n].wall_s for n in used)
    if first is None or (first.error and not first.steps):
        why = first.error if first is not None else "its session was not run"
        return Outcome(req, "error", None, why, tuple(used), wall)
    fault = FAULT_OF.get(req.id)
    if fault in first.left_out:
        return Outcome(req, "error", None, f"not measured: {first.left_out[fault]}",
                       tuple(used), wall)
    try:
        o = getattr(measures, req.measure)(req, runs)
    except Exception as exc:  # noqa: BLE001 - one broken measure must not lose the others
        o = Outcome(req, "error", None, f"measure failed: {type(exc).__name__}: {exc}",
                    tuple(used))
    o.wall_s = wall
    if not o.sessions:
        o.sessions = tuple(used)
    return o


def rt_priority_of(args) -> int:
    """``--rt-priority`` (bench.loop.realtime), checked: BenchError when out of range or not
    permitted here."""
    from bench.loop import realtime
    from bench.loop.scenario import SCHEMA

    priority = int(getattr(args, "rt_priority", 0) or 0)
    spec = SCHEMA["run"]["rt_priority"]
    if not spec.lo <= priority <= spec.hi:
        raise BenchError(f"--rt-priority must be in {spec.lo}..{spec.hi} (got {priority})")
    realtime.check(priority)
    return priority


def run_campaign(reqs, args) -> CampaignResult:
    """Run the sessions ``reqs`` need, measure them, write the JUnit file."""
    from bench.loop.fsw_command import from_args

    command = from_args(args)
    fsw = command.describe()
    jobs = getattr(args, "jobs", 1)
    check_jobs(jobs, args, command)         # before anything is made: a refusal leaves nothing
    rt_priority = rt_priority_of(args)
    out = campaign_dir(getattr(args, "out", None))
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise BenchError(f"cannot create the campaign folder {out}: {exc}") from None
    sessions = plan(reqs)
    _log(f"{fsw}: {len(reqs)} requirements, {len(sessions)} sessions "
         f"({', '.join(s.name for s in sessions)}); campaign folder {out}")
    t0 = time.monotonic()
    if jobs > 1:
        runs = run_parallel(run_session, sessions, args, command, out, jobs, _log)
    else:
        runs = {s.name: run_session(s, args, command, out, i, len(sessions))
                for i, s in enumerate(sessions, 1)}
    outcomes = [measure(r, runs) for r in reqs]
    wall = time.monotonic() - t0
    path = junit.write(args.junit, outcomes, fsw, wall) if getattr(args, "junit", None) \
        else None
    result = CampaignResult(outcomes, out, wall, fsw, path, runs, jobs, rt_priority)
    (out / "verdict.json").write_text(json.dumps(result.to_json(), indent=2) + "\n")
    return result
