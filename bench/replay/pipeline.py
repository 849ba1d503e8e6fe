"""``edt-bench replay`` end to end: read, feed, diff, write the report and the golden log.

:func:`replay` is the one call of the command (:mod:`bench.commands.replay`); it returns the
report (a JSON-able dict) with its exit code: 0 every output within tolerance, 1 not (or an
answer that did not authenticate). A log that cannot be replayed raises
:class:`bench.replay.log.LogError` (exit 2) before its first frame is fed; the flight
software, started while the logs are read (its start-up takes seconds), is stopped first.

``--out DIR`` gets the replay's folder: ``report.json``, ``answers.log`` (the golden-log form
of this replay: :mod:`bench.replay.golden`), ``replay.log`` (every frame the replay sent and
received, with its PDUs, candump format), and the flight software's ``fsw.toml``,
``fsw_stats.json``, ``fsw_nvm.bin``, ``fsw.stderr`` and (edt-fsw) ``fsw.ready``, its kernels'
report at start (:mod:`jitcache.watch`). It is built in a temporary folder beside
DIR and renamed to DIR at the end, so DIR holds a whole replay or nothing.
"""
from __future__ import annotations

import json
import shutil
import tempfile
from dataclasses import dataclass
from pathlib import Path

from bench.errors import BenchError


@dataclass
class Options:
    """What ``edt-bench replay`` was asked (see its ``--help``)."""

    source: str
    fsw: object                      # bench.loop.fsw_command.FswCommand
    bus_args: object = None
    golden: str | None = None
    tolerance: str | None = None
    out: str | None = None
    update_golden: bool = False
    step_timeout_s: float = 2.0
    startup_timeout_s: float = 120.0
    duration_s: float | None = None    # replay only the steps before this sim time


def cut(log, duration_s: float) -> None:
    """Keep the steps before ``duration_s`` of sim time (``--duration``); BenchError if none."""
    if not duration_s > 0:
        raise BenchError(f"--duration {duration_s:g}: must be > 0 s")
    keep = [s for s in log.steps if s.k * log.period_ms < duration_s * 1000.0]
    if not keep:
        raise BenchError(f"--duration {duration_s:g}: the log starts at step "
                         f"{log.steps[0].k}, after it")
    log.steps = keep
    keep[-1].stop_after = False


def mark_checkpoints(log, source) -> dict:
    """{restart step: checkpoint step} of the original (bench.replay.checkpoint); marks the
    steps whose checkpoint the replay keeps for the restart (one before its last answer)."""
    from bench.replay.checkpoint import original_checkpoints

    found = original_checkpoints(source.log, log.restarts(), log.period_ms)
    last = {b: a for a, b in log.outages()}         # restart step -> last answered before
    by_k = {s.k: s for s in log.steps}
    out = {}
    for restart, k in found.items():
        if restart in last and k <= last[restart]:
            out[restart] = k
            if k < last[restart] and k in by_k:
                by_k[k].keep_checkpoint = True
    return out


def _check_out(out: str | None) -> Path | None:
    if out is None:
        return None
    p = Path(out)
    if p.exists() and (not p.is_dir() or any(p.iterdir())):
        raise BenchError(f"--out {p} exists and is not an empty folder (a replay never "
                         f"writes into an older one; choose a new name)")
    return p


def replay(opts: Options) -> dict:
    """Run one replay (module docstring); the report, with ``exit_code``."""
    from bench.replay import diff as diff_mod
    from bench.replay.log import peek_period_ms
    from bench.replay.session import Session, find_source
    from protocols.codec import Codec

    codec = Codec()
    out = _check_out(opts.out)
    source = find_source(opts.source)
    tolerances = (diff_mod.load_tolerances(opts.tolerance, codec) if opts.tolerance
                  else diff_mod.default_tolerances(codec))
    golden = Path(opts.golden) if opts.golden else None
    if opts.update_golden and golden is None:
        raise BenchError("--update-golden needs --golden LOG: the golden log to rewrite")
    parent = out.parent if out is not None else None
    if parent is not None:
        parent.mkdir(parents=True, exist_ok=True)
    work = Path(tempfile.mkdtemp(prefix=".replay-", dir=parent))
    try:
        # the flight software starts up while the logs are read (bench.replay.session)
        period_ms = peek_period_ms(source.log, codec)
        session = Session(source, opts.fsw, opts.bus_args, work,
                          None if period_ms is None else period_ms / 1000.0)
        try:
            log, reference, checkpoints = _read(opts, source, golden, codec)
            replayed, facts = session.feed(log, opts.step_timeout_s, opts.startup_timeout_s)
        finally:
            session.close()
        report = _report(opts, source, log, reference, replayed, facts, codec, tolerances)
        report["restart_checkpoints"] = {
            "original": {str(k): v for k, v in checkpoints.items()},
            "kept": {str(k): v for k, v in facts["checkpoints_kept"].items()}}
        _write_outputs(work, log, replayed, report, opts, golden, checkpoints)
        if out is not None:
            report["out"] = str(out)
            (work / "report.json").write_text(json.dumps(report, indent=1) + "\n")
            if out.exists():
                out.rmdir()
            work.rename(out)
    finally:
        if work.exists():
            shutil.rmtree(work, ignore_errors=True)
    return report


def _read(opts: Options, source, golden: Path | None, codec):
    """(the log cut to ``--duration``, the golden log or None, the restart checkpoints)."""
    from bench.replay.log import read_log

    log = read_log(source.log, codec, rejected=source.rejected)
    if opts.duration_s is not None:
        cut(log, opts.duration_s)
    checkpoints = mark_checkpoints(log, source)
    reference = None
    if golden is not None and (golden.exists() or not opts.update_golden):
        reference = read_log(golden, codec)
    return log, reference, checkpoints


def _reference_answers(log, reference) -> tuple[dict, str, str]:
    """{step: [Frame]} of the reference, its kind and path."""
    ref_log, kind = (reference, "golden") if reference is not None else (log, "recorded")
    answers = {s.k: [r.frame for r in s.answers] for s in ref_log.steps}
    return answers, kind, str(ref_log.path)


def _report(opts, source, log, reference, replayed, facts, codec, tolerances) -> dict:
    from bench.replay import diff as diff_mod

    steps = [s.k for s in log.steps]
    ref_answers, kind, ref_path = _reference_answers(log, reference)
    if reference is None and opts.update_golden:
        kind = "recorded (no golden log yet: a new one)"
    refused = {} if reference is not None else _no_reference(log)
    d = diff_mod.compare(replayed.answers, ref_answers, codec, tolerances, steps, refused)
    sim_s = len(steps) * log.period_ms / 1000.0
    clean = not replayed.unauthenticated and not replayed.incomplete
    ok = d["ok"] and clean
    return {
        "ok": ok, "exit_code": 0 if ok else 1, "identical": d["identical"] and clean,
        "source": str(source.log), "fsw_toml": str(source.fsw_toml) if source.fsw_toml
        else None, "steps": len(steps), "first_step": steps[0], "last_step": steps[-1],
        "period_s": log.period_ms / 1000.0,
        "reference": {"kind": kind, "path": ref_path},
        "fsw": facts["fsw"], "bus": facts["bus"], "fsw_exit_codes": facts["fsw_exit_codes"],
        "outages": [{"last_answered": a, "restart_at": b} for a, b in log.outages()],
        "starts": replayed.starts,
        "replay": {
            "answered": len(replayed.answers), "unanswered": len(replayed.unanswered),
            "unanswered_steps": replayed.unanswered[:20],
            "incomplete": replayed.incomplete[:20],
            "unauthenticated": replayed.unauthenticated, "stray": replayed.stray,
            "frames_sent": replayed.frames_sent, "handshake_sends": replayed.handshake_sends,
            "wall_s": round(replayed.wall_s, 3), "feed_wall_s": round(replayed.feed_wall_s, 3),
            "sim_s_per_wall_s": round(sim_s / replayed.feed_wall_s, 1)
            if replayed.feed_wall_s > 0 else None},
        "diff": d,
        "recorded_verdicts": _recorded_verdicts(source, log),
        "out": None,
    }


def _no_reference(log) -> dict:
    """step -> the answers the recording cannot give there: refused by the recorder, or cut
    by the kill at the last step before an outage (bench.replay.diff)."""
    from bench.replay.log import ANSWERS

    out = {}
    for s in log.steps:
        names = set(s.refused)
        if s.stop_after:
            names |= set(ANSWERS) - {r.name for r in s.answers}
        if names:
            out[s.k] = names
    return out


def _recorded_verdicts(source, log) -> dict:
    """What the original recorder refused, kept: the refused inputs were fed as recorded, the
    refused answers left their steps without a reference (bench.replay.log)."""
    out = {"bus_rejected_log": str(log.rejected_log) if log.rejected_log else None,
           "refused_inputs_fed": log.refused_inputs,
           "refused_answers": log.refused_answers,
           "answers_without_step": log.orphans,
           "inputs_after_last_sim_time": log.unfed}
    if source.summary:
        out["bus_integrity"] = source.summary.get("bus_integrity")
    return out


def _write_outputs(work: Path, log, replayed, report, opts, golden, checkpoints) -> None:
    """answers.log in the work folder; with --update-golden the golden log too, unless the
    replay itself was not clean (an answer that did not authenticate, a step cut short)."""
    from bench.replay import golden as golden_mod
    from bench.replay.diff import verdict_lines
    from protocols.codec import Codec

    text = golden_mod.lines(log, replayed.answers, Codec())
    golden_mod.write(work / "answers.log", text)
    if not opts.update_golden:
        return
    clean = not replayed.unauthenticated and not replayed.incomplete
    old = _read_bytes(golden)
    new = golden_mod.encoded(golden, text)
    report["golden_updated"] = {
        "path": str(golden), "written": clean, "new": old is None,
        "changed": old != new, "compared_with": report["reference"]["kind"],
        "changes": verdict_lines(report["diff"])}
    if clean:
        from bench.replay.checkpoint import write_sidecar

        golden_mod.write(golden, text)
        write_sidecar(golden, checkpoints)
        report["exit_code"] = 0


def _read_bytes(path: Path) -> bytes | None:
    try:
        return path.read_bytes()
    except OSError:
        return None
