"""What happened in a run, in the operator's words, from the plant's own record of the bus.

:func:`build` reads the per-step columns of ``truth.npz`` -- what reached the plant over the
bus and what the switch did -- and finds the events of a run:

- **converged**: the first step with an estimate (edt-fsw sends ``FSW_STATE_*`` only while its
  robust acquisition reports CONVERGED, docs/estimator.md);
- **law actions**: the Sec. V law's commands (reasons LYAPUNOV_LOW, POWER_NEGATIVE,
  POWER_POSITIVE) changing the state it asks for, also while the switch watchdog holds the
  switch closed; toggles closer together than :data:`SETTLE_S` (the ED power's estimate
  crossing its threshold back and forth) are one action, with their count;
- **silences**: spans of at least :data:`SILENCE_MIN_S` without an ``EDT_SWITCH_CMD`` after the
  first one (edt-fsw dead, stopped or cut off), with the switch watchdog's trip inside it;
- after a silence, **re-converged** (first estimate again) and **recovered** (first command of
  the law again, watchdog clear).

The injected faults (the summary's ``faults``: name, ``at_s`` when the injector acted,
``end_s`` when it was undone, e.g. a new edt-fsw started, and whether the catalogue's bound
was met) are copied beside them, so the story shows both what was done and what the bus saw. :func:`describe` turns the result into
the lines ``make demo`` prints.
"""
from __future__ import annotations

import math

import numpy as np

#: Applied-switch toggles closer than this [s of simulation time] count as one law action.
SETTLE_S = 10.0
#: A span without commands shorter than this [s of simulation time] is no silence: a loaded
#: host makes edt-fsw miss a few deadlines in a row (summary: deadline_misses, watchdog_trips).
SILENCE_MIN_S = 20.0
#: EDT_SWITCH_CMD.REASON values of the Sec. V law itself (docs/architecture.md, DBC).
LAW_REASONS = {1: "LYAPUNOV_LOW", 2: "POWER_NEGATIVE", 3: "POWER_POSITIVE"}
ACQUIRING = 6


def _spans(mask: np.ndarray) -> list[tuple[int, int]]:
    """(first, end) index pairs of the runs of True in ``mask`` (end exclusive)."""
    m = np.concatenate([[False], np.asarray(mask, bool), [False]])
    edges = np.flatnonzero(np.diff(m.astype(np.int8)))
    return [(int(a), int(b)) for a, b in zip(edges[::2], edges[1::2])]


def _first(mask: np.ndarray, start: int = 0) -> int | None:
    idx = np.flatnonzero(np.asarray(mask, bool)[start:])
    return int(idx[0]) + start if idx.size else None


def law_actions(t_s, cmd_closed, reason, settle_s: float = SETTLE_S) -> list[dict]:
    """The law's decisions: ``{t_s, action ('opened'|'closed'), reason, toggles}``.

    Read from the command stream: a decision is a command with a law reason whose state differs
    from the law's previous one. Steps without a command (edt-fsw silent, the switch watchdog
    acting meanwhile) keep the law's state; an ACQUIRING or WATCHDOG command (a new edt-fsw,
    an unhealthy estimate) sets it to what that command said (the safe state). ``t_s`` is the
    step the command was applied at (the one after it: commands answer the step's TAMs).
    Decisions within ``settle_s`` of the previous one are merged into it (``toggles``; the
    ``action`` is the state it settled in, and a chain that came back is no action).
    """
    t_s, cmd_closed, reason = (np.asarray(t_s, float), np.asarray(cmd_closed, int),
                               np.asarray(reason, int))
    out: list[dict] = []
    state = None
    for k in np.flatnonzero(reason >= 0):
        cause, closed = int(reason[k]), int(cmd_closed[k])
        if cause not in LAW_REASONS:
            state = closed
            continue
        if state is None or closed == state:
            state = closed
            continue
        state = closed
        t_apply = float(t_s[min(k + 1, t_s.size - 1)])
        action = "closed" if closed else "opened"
        if out and t_apply - out[-1]["last_s"] < settle_s:
            out[-1].update(action=action, reason=LAW_REASONS[cause],
                           toggles=out[-1]["toggles"] + 1, last_s=t_apply)
            continue
        out.append({"t_s": t_apply, "action": action, "reason": LAW_REASONS[cause],
                    "toggles": 1, "last_s": t_apply})
    return [{k: v for k, v in a.items() if k != "last_s"} for a in out
            if a["toggles"] % 2 == 1]   # an even number of toggles went back where it was


def silences(t_s, answered, estimate, reason, watchdog,
             min_s: float = SILENCE_MIN_S) -> list[dict]:
    """Spans of at least ``min_s`` without a command after the first one, and what followed.

    Returns ``{from_s, to_s, watchdog_s, acquiring, reconverged_s, recovered_s}`` per span:
    ``from_s`` the first step without a command, ``to_s`` the first with one again (None if
    none came), ``acquiring`` whether that command said ACQUIRING (a new edt-fsw, or one that
    lost its estimate),
    ``watchdog_s`` the first step of the span with the watchdog tripped, ``reconverged_s`` the
    first estimate after it, ``recovered_s`` the first law command after that, watchdog clear.
    """
    t_s = np.asarray(t_s, float)
    answered = np.asarray(answered, bool)
    first = _first(answered)
    if first is None:
        return []
    at = lambda k: None if k is None else float(t_s[k])  # noqa: E731
    law = np.isin(np.asarray(reason, int), list(LAW_REASONS)) & (np.asarray(watchdog) == 0)
    out = []
    for a, b in _spans(~answered[first:]):
        a, b = a + first, b + first
        end = b if b < t_s.size else None
        if (t_s[end] if end is not None else t_s[-1] + t_s[1] - t_s[0]) - t_s[a] < min_s:
            continue
        wd = _first(np.asarray(watchdog)[a:b] == 1)
        conv = _first(estimate, end) if end is not None else None
        rec = _first(law, conv) if conv is not None else None
        out.append({"from_s": at(a), "to_s": at(end), "watchdog_s": at(None if wd is None
                                                                      else a + wd),
                    "acquiring": end is not None and int(np.asarray(reason)[end]) == ACQUIRING,
                    "reconverged_s": at(conv), "recovered_s": at(rec)})
    return out


def build(truth: dict, faults: list | None = None, restart: dict | None = None) -> dict:
    """The story of a run from its ``truth.npz`` columns (see the module docstring).

    Parameters
    ----------
    truth : dict of arrays
        ``t_s``, ``cmd_closed``, ``cmd_reason``, ``cmd_rx_ns``, ``watchdog``,
        ``est_alpha_rad`` (one entry per step).
    faults : list of dict
        The summary's ``faults`` (bench.faults.verdict): ``name``, ``at_s``, ``end_s`` and
        ``passed`` are kept.
    restart : dict
        How the last edt-fsw of the run started (its ``fsw_stats.json`` ``restart``: ``kind``
        warm/cold, ``reason``, ``validated_at_s``, ``checkpoint_t_s``); kept as ``restart``.
    """
    t = np.asarray(truth.get("t_s", []), float)
    n = t.size
    if n == 0:
        return {"steps": 0, "converged_s": None, "law_actions": [], "silences": [],
                "faults": list(faults or []), "restart": restart}

    def col(name, fill):
        v = np.asarray(truth.get(name, np.full(n, fill)))
        return v[:n]
    estimate = np.isfinite(col("est_alpha_rad", np.nan).astype(float))
    answered = col("cmd_rx_ns", -1) >= 0
    reason, watchdog = col("cmd_reason", -1), col("watchdog", 0)
    conv = _first(estimate)
    return {"steps": int(n),
            "converged_s": None if conv is None else float(t[conv]),
            "law_actions": law_actions(t, col("cmd_closed", -1), reason),
            "silences": silences(t, answered, estimate, reason, watchdog),
            "faults": [{k: f.get(k) for k in ("name", "at_s", "end_s", "passed")}
                       for f in (faults or [])],
            "restart": restart}


#: What an injected fault's start and end mean in words (bench/faults/catalogue.py names).
FAULT_WORDS = {"fsw_crash": ("the flight software killed (SIGKILL)", None),
               "fsw_crash_restart": ("the flight software killed (SIGKILL)",
                                     "the flight software started again"),
               "fsw_hang": ("the flight software stopped (SIGSTOP)",
                            "the flight software continued (SIGCONT)"),
               "plant_stall": ("the plant stopped (SIGSTOP)", "the plant continued")}


def fault_text(name: str, key: str) -> str | None:
    """``fault NAME: what happened`` for its ``at_s`` or ``end_s`` (None: nothing to say)."""
    start, end = FAULT_WORDS.get(name, ("injected", "over"))
    text = start if key == "at_s" else end
    return f"fault {name}: {text}" if text else None


def events(story: dict) -> list[tuple[float, str]]:
    """The story's events as ``(t_s, text)``, in time order."""
    ev: list[tuple[float, str]] = []
    if story.get("converged_s") is not None:
        ev.append((story["converged_s"], "estimate converged (the flight software's first "
                                         "estimate frame)"))
    for f in story.get("faults", []):
        ev += [(f[key], fault_text(f["name"], key)) for key in ("at_s", "end_s")
               if f.get(key) is not None and fault_text(f["name"], key)]
    restarted = [f["end_s"] for f in story.get("faults", []) if f.get("end_s") is not None
                 and f.get("name") == "fsw_crash_restart"]
    warm = (story.get("restart") or {}).get("kind") == "warm"
    for sil in story.get("silences", []):
        acq = sil.get("acquiring")
        new = any(sil["from_s"] <= t <= (sil["to_s"] or math.inf) for t in restarted)
        after = (", warm: resumed from its checkpoint" if warm else ", acquiring from scratch") \
            if new else (", acquiring from scratch" if acq else ", its estimate kept")
        texts = (("from_s", "the flight software silent on the bus (no EDT_SWITCH_CMD)"),
                 ("watchdog_s", "switch watchdog tripped: the switch falls back to closed"),
                 ("to_s", ("the new flight software answering" if new
                           else "the flight software answering again")
                  + after),
                 ("reconverged_s", "estimate re-converged" if acq or new else None),
                 ("recovered_s", "recovered: the law in command again"))
        ev += [(sil[key], text) for key, text in texts if sil.get(key) is not None and text]
    rs = story.get("restart") or {}
    if rs.get("kind") == "warm" and rs.get("validated_at_s") is not None:
        ev.append((rs["validated_at_s"], f"edt-fsw's warm restart validated (checkpoint of "
                                         f"t = {rs.get('checkpoint_t_s', math.nan):.0f} s, "
                                         f"{rs.get('age_s', math.nan):.0f} s old)"))
    elif rs.get("kind") == "cold" and restarted:
        ev.append((restarted[-1], f"the new edt-fsw started cold ({rs.get('reason')})"))
    for a in story.get("law_actions", []):   # last: after a recovery at the same step
        extra = f"; {a['toggles']} toggles while it settled" if a["toggles"] > 1 else ""
        ev.append((a["t_s"], f"the law {a['action']} the circuit ({a['reason']}{extra})"))
    return sorted(ev, key=lambda e: e[0])


def describe(story: dict, summary: dict | None = None) -> list[str]:
    """The story as plain lines: one per event (simulation time), then the verdict."""
    lines = [f"t = {t:6.0f} s  {text}" for t, text in events(story)]
    if story.get("converged_s") is None:
        lines.insert(0, "the estimate never converged (no estimate frame from the flight "
                        "software)")
    if summary is not None:
        bi = summary.get("bus_integrity") or {}
        lines.append(f"bus integrity: {'clean' if bi.get('clean') else 'NOT CLEAN'} (frames "
                     f"lost {(bi.get('lost_frames') or {}).get('total', 0)}, foreign "
                     f"{(bi.get('foreign_frames') or {}).get('total', 0)}, bad MAC "
                     f"{(bi.get('bad_mac') or {}).get('total', 0)}); injected faults "
                     f"within their bounds: {sum(bool(f.get('passed')) for f in story['faults'])}"
                     f" of {len(story['faults'])}; ok: {str(bool(summary.get('ok'))).lower()}")
    return lines
