"""What a run showed that its scenario did not plan (issue 23): the surprises on the screen.

An operator who watches ``make demo`` expects to see exactly what the scenario injected: the
story's silence of a killed ``edt-fsw`` and the switch-watchdog trip inside it are planned,
a silence or a trip anywhere else is not. :func:`unplanned` sorts a run's story
(:func:`bench.loop.results.story.build`) and its per-step record (``truth.npz``) into the two:

- a **silence** (the story's spans of at least :data:`bench.loop.results.story.SILENCE_MIN_S` without a
  command) is *planned* when an injected fault was acting when it began: the fault's
  ``at_s`` at most :data:`SLACK_S` after the silence's first step, and its end (``end_s``;
  none: to the end of the run) at most :data:`SLACK_S` before it -- a kill shows on the bus
  within a step or two of the injector's act. A fault that began later inside the silence,
  less than a silence after its first step, explains it too (a loaded host's missed
  deadlines ran into the kill); that lead-in's steps and trips are still outside the planned
  silence. Every other silence is unplanned;
- a **watchdog trip** (``truth.npz`` ``watchdog`` 0 -> 1) is planned inside a planned
  silence, unplanned anywhere else (a short one too: the narrator says it on the screen);
- the **deadline misses outside planned silences**: steps after the first command whose
  command did not come in time (``cmd_apply_ns`` < 0, or the latency above the run's
  ``deadline_ms``), not counting the steps of a planned silence (from its first step to the
  first command again) nor the plant's own stalls (``plant_stall``).

Pure: arrays and dicts in, a dict out; the test (hil_tests/test_no_silence.py) and the
benchmark (bench/perf/demo_repeat.py) read it.
"""
from __future__ import annotations

import math

import numpy as np

from bench.loop.results.story import SILENCE_MIN_S

#: How far an injected fault's start may follow a silence's first step, and its end precede
#: it, for the silence to be the fault's [s of simulation time].
SLACK_S = 3.0


def _planned(silence: dict, faults: list, end_of_run_s: float) -> float | None:
    """When the injected fault that explains ``silence`` began acting (its ``at_s``, at most
    :data:`SLACK_S` after the silence's first step, or later inside it when the part before
    it is shorter than a silence: a loaded host's missed deadlines running into the kill),
    or None when none does."""
    start = silence["from_s"]
    stop = end_of_run_s if silence.get("to_s") is None else silence["to_s"]
    for f in faults:
        at = f.get("at_s")
        if at is None:
            continue
        end = f.get("end_s")
        end = end_of_run_s if end is None else end
        if end < start - SLACK_S:
            continue
        if at <= start + SLACK_S or (at < stop and at - start < SILENCE_MIN_S):
            return at
    return None


def unplanned(story: dict, truth: dict, deadline_ms: float) -> dict:
    """The run's events sorted into planned and unplanned (module doc).

    Parameters
    ----------
    story : dict
        The summary's ``story`` (its ``silences`` and ``faults``).
    truth : dict of arrays
        ``truth.npz``: ``t_s``, ``watchdog``, ``cmd_apply_ns``, ``latency_ns``,
        ``plant_stall`` (the last three optional).
    deadline_ms : float
        The run's deadline (``summary["deadline_ms"]``).

    Returns
    -------
    dict
        ``silences`` (the unplanned ones, as the story has them), ``planned_silences``,
        ``watchdog_trips`` (sim times of the unplanned trips), ``planned_trips``,
        ``deadline_misses`` (outside planned silences), ``events`` (the unplanned ones as
        ``(t_s, text)``, in time order) and ``clean`` (no unplanned event).
    """
    t = np.asarray(truth.get("t_s", []), float)
    n = t.size
    end_of_run = float(t[-1]) + 1.0 if n else 0.0
    faults = list(story.get("faults") or [])
    planned, surprises, acting = [], [], []
    for sil in story.get("silences") or []:
        at = _planned(sil, faults, end_of_run)
        if at is None:
            surprises.append(sil)
        else:
            planned.append(sil)
            acting.append(sil["from_s"] if at <= sil["from_s"] + SLACK_S else at)
    inside = np.zeros(n, bool)
    for sil, at in zip(planned, acting):
        hi = math.inf if sil.get("to_s") is None else sil["to_s"]
        inside |= (t >= at - SLACK_S) & (t < hi)    # a lead-in before the fault: outside

    def col(name, fill):
        v = truth.get(name)
        return np.full(n, fill) if v is None else np.asarray(v)[:n]
    wd = col("watchdog", 0).astype(int)
    trips = np.flatnonzero(np.diff(np.concatenate([[0], wd])) == 1)
    trip_t = [float(t[k]) for k in trips if not inside[k]]
    planned_trips = [float(t[k]) for k in trips if inside[k]]
    apply_ns = col("cmd_apply_ns", -1).astype(np.int64)
    lat_ns = col("latency_ns", -1).astype(np.int64)
    answered = np.flatnonzero(apply_ns >= 0)
    miss = (apply_ns < 0) | (lat_ns > deadline_ms * 1e6)
    miss[: (answered[0] + 1) if answered.size else n] = False  # before the first command
    miss &= ~inside & (col("plant_stall", 0).astype(int) != 1)
    events = [(s["from_s"], f"unplanned silence: no EDT_SWITCH_CMD from t = {s['from_s']:.0f} s"
               + ("" if s.get("to_s") is None else f" to {s['to_s']:.0f} s")) for s in surprises]
    events += [(x, "unplanned switch watchdog trip") for x in trip_t]
    return {"silences": surprises, "planned_silences": planned, "watchdog_trips": trip_t,
            "planned_trips": planned_trips, "deadline_misses": int(miss.sum()),
            "events": sorted(events), "clean": not surprises and not trip_t}


def of_run(run_dir) -> dict:
    """:func:`unplanned` of a run folder (its ``summary.json`` and ``truth.npz``)."""
    import json
    from pathlib import Path

    run_dir = Path(run_dir)
    summary = json.loads((run_dir / "summary.json").read_text())
    with np.load(run_dir / "truth.npz") as z:
        truth = {k: z[k] for k in z.files}
    return unplanned(summary.get("story") or {}, truth, float(summary.get("deadline_ms") or 0))


__all__ = ["unplanned", "of_run", "SLACK_S"]
