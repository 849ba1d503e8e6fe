"""How each requirement is measured: one function per ``Requirement.measure``.

Each takes the requirement and the sessions run (``{name: SessionData}``) and returns an
:class:`~bench.verify.outcome.Outcome`. Figures come from the bench's observers only
(:mod:`bench.verify.records`). The truth is used to *judge* what the flight software sent,
never to *select* which of its samples are judged: the estimation statistics take every
sample it put on the bus (and, for CONVERGED, every sample it declared).
"""
from __future__ import annotations

import numpy as np

from bench.verify.outcome import Outcome
from bench.verify.requirements import (BAND_ANGLE_DEG, BAND_RATE_DEG_S, TABLE1_MEAN,
                                       TABLE1_SIGMA)
from bench.verify.timing_law import (GROUND_LAG_STEPS, ground_disobeyed_steps,  # noqa: F401
                                     law_closed_agreement, law_open_agreement,
                                     answered_fraction, deadline_miss_fraction,
                                     latency_jitter_ms, startup_s,
                                     bus_down_recovery_steps, restart_recovery_steps,
                                     silent_tam_unanswered_steps, silent_tam_unsafe_steps,
                                     forged_ground_obeyed_steps,
                                     replayed_ground_obeyed_steps)

STATES = (("alpha", "est_alpha_rad", "alpha_rad", True),
          ("beta", "est_beta_rad", "beta_rad", True),
          ("alpha_rate", "est_alpha_rate_rad_s", "alpha_rate_rad_s", False),
          ("beta_rate", "est_beta_rate_rad_s", "beta_rate_rad_s", False))
#: Fewer estimate samples than this: no statistic (not applicable).
MIN_SAMPLES = 30


def _na(req, why, runs):
    return Outcome(req, "not_applicable", None, why, tuple(runs))


def _errors(d) -> tuple[np.ndarray, dict]:
    """(has_estimate per step, {state: error deg or deg/s per step}) of one session."""
    n = d.steps
    have = np.zeros(n, bool)
    errs = {}
    for name, est, tru, angle in STATES:
        e, t = d.col(est)[:n].astype(float), d.col(tru)[:n].astype(float)
        if e.size < n or t.size < n:
            return np.zeros(n, bool), {}
        diff = e - t
        if angle:
            diff = (diff + np.pi) % (2 * np.pi) - np.pi
        errs[name] = np.degrees(diff)
        have = np.isfinite(errs[name]) if name == "alpha" else have & np.isfinite(errs[name])
    return have, errs


def _converged(d) -> np.ndarray | None:
    """CONVERGED per step from the FSW_HEALTH frames in bus.log (None: none was sent)."""
    conv = d.by_step("FSW_HEALTH", "CONVERGED")
    if not conv:
        return None
    out = np.zeros(d.steps, bool)
    for k, v in conv.items():
        if k < out.size:
            out[k] = v >= 0.5
    return out


def first_converged_s(req, runs):
    d = runs[req.sessions[0]]
    conv = _converged(d)
    if conv is None:
        return _na(req, "no FSW_HEALTH on the bus", [d.name])
    if not conv.any():
        return Outcome(req, "failed", None, f"CONVERGED never raised in {d.steps} steps",
                       (d.name,))
    k = int(np.argmax(conv))
    return Outcome.judged(req, k * _step_s(d), f"first CONVERGED at step {k}",
                          sessions=(d.name,))


def _declared(req, runs):
    """Errors of every declared sample, pooled: (n, outside, worst band ratio, used)."""
    used, pooled = [], []
    for name in req.sessions:
        d = runs.get(name)
        if d is None:
            continue
        conv = _converged(d)
        have, errs = _errors(d)
        if conv is None or not errs:
            continue
        m = conv & have
        used.append(name)
        if m.any():
            pooled.append(np.column_stack([errs[s][m] for s, *_ in STATES]))
    if not pooled:
        return 0, 0, 0.0, used
    e = np.abs(np.vstack(pooled))
    band = np.array([BAND_ANGLE_DEG, BAND_ANGLE_DEG, BAND_RATE_DEG_S, BAND_RATE_DEG_S])
    ratio = e / band
    return len(e), int(np.sum(np.any(ratio > 1.0, axis=1))), float(ratio.max()), used


def _declared_judged(req, runs, judge):
    """The Outcome of a measure of the declared samples (_declared): not applicable without
    them, else ``judge(n, outside, worst)`` -> (value, detail)."""
    n, outside, worst, used = _declared(req, runs)
    if not used:
        return _na(req, "no FSW_HEALTH or no estimate frames on the bus", req.sessions)
    if n == 0:
        return _na(req, "CONVERGED never raised with an estimate on the bus (EST-01)", used)
    value, detail = judge(n, outside, worst)
    return Outcome.judged(req, value, detail, sessions=tuple(used))


def declared_outside_fraction(req, runs):
    return _declared_judged(req, runs, lambda n, outside, _worst: (
        outside / n, f"{outside} of {n} declared samples outside the band"))


def declared_max_band_ratio(req, runs):
    return _declared_judged(req, runs, lambda n, _outside, worst: (
        worst, f"largest error {worst:.3g} bands over {n} declared samples"))


def _table1(req, runs):
    used, pooled = [], {s: [] for s, *_ in STATES}
    for name in req.sessions:
        d = runs.get(name)
        if d is None:
            continue
        have, errs = _errors(d)
        if not errs or not have.any():
            continue
        used.append(name)
        for s in pooled:
            pooled[s].append(errs[s][have])
    stats = {s: (float(np.mean(np.concatenate(v))), float(np.std(np.concatenate(v), ddof=1)),
                 int(sum(x.size for x in v))) for s, v in pooled.items() if v}
    return stats, used


def _table1_outcome(req, runs, pick):
    stats, used = _table1(req, runs)
    if not stats or min(n for *_, n in stats.values()) < MIN_SAMPLES:
        return _na(req, "fewer than 30 estimate samples on the bus", used or req.sessions)
    ratios = {s: pick(m, sd) / TABLE1_SIGMA[s] for s, (m, sd, _) in stats.items()}
    worst = max(ratios, key=ratios.get)
    detail = "; ".join(f"{s} mean {m:+.3g} (Table 1 {TABLE1_MEAN[s]:.3g}) sigma {sd:.3g} "
                       f"(Table 1 {TABLE1_SIGMA[s]:.3g})" for s, (m, sd, _) in stats.items())
    n = stats["alpha"][2]
    return Outcome.judged(req, ratios[worst], f"worst {worst}; {n} samples: {detail}",
                          sessions=tuple(used))


def table1_sigma_ratio(req, runs):
    return _table1_outcome(req, runs, lambda m, sd: sd)


def table1_mean_ratio(req, runs):
    return _table1_outcome(req, runs, lambda m, sd: abs(m))


def _step_s(d) -> float:
    return float(d.cfg.get("run", {}).get("step_s", 1.0))


def commands_verified_fraction(req, runs):
    d = runs[req.sessions[0]]
    verified = sum(f.name == "EDT_SWITCH_CMD" for f in d.frames)
    bad_mac = int(((d.summary.get("bus_integrity") or {}).get("bad_mac") or {})
                  .get("EDT_SWITCH_CMD", 0) or 0)
    total = verified + bad_mac
    if total == 0:
        return Outcome(req, "failed", 0.0, "no EDT_SWITCH_CMD heard at all", (d.name,))
    return Outcome.judged(req, verified / total, f"{verified} commands verified with the "
                          f"run's key, {bad_mac} refused for their MAC", sessions=(d.name,))


def _answers_to(d, steps: set[int]) -> int:
    """EDT_SWITCH_CMD frames (accepted or refused) whose STEP is one of ``steps``."""
    return sum(1 for f in d.frames + d.rejected
               if f.name == "EDT_SWITCH_CMD" and int(f.signals["STEP"]) in steps)


def _unanswered(d, lo: int, hi: int) -> int:
    rx = d.col("cmd_rx_ns")[lo:min(hi, d.steps)]
    return int(np.sum(rx < 0))


def forged_clock_answers(req, runs):
    d = runs[req.sessions[0]]
    ev = d.events("forged_clock")
    sent = [s for e in ev for s in e["sent_steps"] if s >= 0]
    if not sent:
        return Outcome(req, "error", None, "the forged SIM_TIMEs were not sent", (d.name,))
    forged = {(s + ev[0]["ahead"]) % 65536 for s in sent}
    answers = _answers_to(d, forged)
    missed = _unanswered(d, min(sent), max(sent) + 6)
    return Outcome.judged(req, answers + missed, f"{answers} answers to the {len(sent)} "
                          f"forged SIM_TIMEs, {missed} true steps unanswered after them",
                          sessions=(d.name,))


def replayed_clock_answers(req, runs):
    d = runs[req.sessions[0]]
    ev = d.events("replay_clock")
    sent = [s for e in ev for s in e["sent_steps"] if s >= 0]
    if not sent:
        return Outcome(req, "error", None, "the replayed SIM_TIMEs were not sent "
                       f"({'; '.join(d.script.get('errors', [])) or 'no script'})", (d.name,))
    of = int(ev[0]["of_step"])
    extra = max(_answers_to(d, {of}) - 1, 0)
    missed = _unanswered(d, min(sent), max(sent) + 6)
    return Outcome.judged(req, extra + missed, f"{extra} more answers to step {of} after "
                          f"{len(sent)} replays, {missed} true steps unanswered after them",
                          sessions=(d.name,))

