"""What a run shows about one injected fault: the observed reaction times.

:class:`RunView` reads the per-step record the plant left (``truth.npz``: the switch unit's
watchdog, the commands as applied, the flight software's estimate and health flags as they
came back over the bus) beside the truth; :func:`reaction` turns it into the reaction of one
injection, the ``reaction`` of ``summary.json``'s ``faults[]``:

=====================  ===================================================================
``watchdog_at_s``      first step at or after the fault (to 30 s after its end, or to the
                       next fault's start if that is earlier: the same for the next two) with
                       EDT_HK.WATCHDOG = 1
``fallback_state``     the switch state then (``closed``/``open``)
``detected_at_s``      first step at or after the fault (to 30 s after its end) at which
                       edt-fsw reported a fault (TAM missing, diverged, a filter reset, or a
                       command held in its safe state: reason WATCHDOG or ACQUIRING), after
                       being nominal
``fsw_reset_at_s``     first step at or after the fault (to 30 s after its end) with a filter
                       reset (RESETS rose), or the first answer of a restarted edt-fsw
``reconverged_at_s``   first step, from the fault's end on, of 10 in a row with the estimate
                       within :data:`ALPHA_TOL_DEG` / :data:`BETA_TOL_DEG` of the truth
``recovered_at_s``     first step, from the fault's end on, of 10 in a row that are nominal:
                       a command applied, no watchdog, no FSW fault flag, not held safe
=====================  ===================================================================

Times are simulation times [s] (None: not observed in the run). :func:`recorder_refusals` places
the frames the recorder refused (``bus_rejected.log``) on the steps of the run.
"""
from __future__ import annotations

import math

import numpy as np

from firmware_sim.angles import wrap_pi

#: Estimate within this of the truth counts as converged (the first FSW of the crash-restart
#: measurement of issue 9 was within 0.5 / 1.6 deg) [deg].
ALPHA_TOL_DEG = 0.5
BETA_TOL_DEG = 1.5
#: Steps in a row for "re-converged" / "recovered".
SETTLE_STEPS = 10
#: A detection or filter reset counts for a fault up to this many steps after its end.
REACT_STEPS = 30
#: EDT_SWITCH_CMD.REASON of a command held in the safe state (protocols/edt.dbc VAL_ 64).
REASON_WATCHDOG = 4
REASON_ACQUIRING = 6


class RunView:
    """Per-step arrays of one run (``truth.npz`` columns, missing ones as "not received")."""

    def __init__(self, truth: dict, step_s: float, steps: int):
        self.step_s = step_s
        n = self.n = int(steps)

        def col(name, fill):
            a = truth.get(name)
            if a is None or np.ndim(a) != 1:
                return np.full(n, fill)
            a = np.asarray(a)[:n]
            return np.concatenate([a, np.full(n - a.size, fill)]) if a.size < n else a

        self.t_s = np.arange(n) * step_s
        self.cmd_ok = col("cmd_rx_ns", -1) >= 0
        self.cmd_late = col("cmd_late_rx_ns", -1) >= 0    # answered, after the next step
        self.watchdog = col("watchdog", 0).astype(int) == 1
        self.closed = col("switch_closed", 1).astype(int) == 1
        self.reason = col("cmd_reason", -1).astype(int)
        self.resets = np.nan_to_num(col("est_resets", np.nan).astype(float), nan=-1.0)
        flags = [col(c, 0).astype(float) for c in ("fsw_tam_sc_missing", "fsw_tam_tet_missing",
                                                   "est_diverged")]
        self.sc_missing, self.tet_missing, self.diverged = (np.nan_to_num(f) > 0 for f in flags)
        self.held_safe = np.isin(self.reason, (REASON_WATCHDOG, REASON_ACQUIRING))
        ea = col("est_alpha_rad", np.nan).astype(float) - col("alpha_rad", np.nan).astype(float)
        ea = np.degrees(wrap_pi(ea))
        eb = np.degrees(col("est_beta_rad", np.nan).astype(float)
                        - col("beta_rad", np.nan).astype(float))
        with np.errstate(invalid="ignore"):
            self.est_ok = (np.abs(ea) <= ALPHA_TOL_DEG) & (np.abs(eb) <= BETA_TOL_DEG)
        self.current_a = col("current_a", np.nan).astype(float)
        self.fault_flag = self.sc_missing | self.tet_missing | self.diverged
        self.nominal = self.cmd_ok & ~self.watchdog & ~self.fault_flag & ~self.held_safe

    def step(self, t_s: float | None) -> int:
        """The step of simulation time ``t_s`` (clamped to the run)."""
        if t_s is None:
            return self.n
        return min(max(int(math.ceil(t_s / self.step_s - 1e-9)), 0), self.n)

    def time(self, k: int | None) -> float | None:
        return None if k is None else round(k * self.step_s, 6)

    def first(self, cond: np.ndarray, k0: int, k1: int | None = None) -> int | None:
        """First step in ``[k0, k1)`` where ``cond`` holds."""
        hit = np.flatnonzero(cond[k0:self.n if k1 is None else min(k1, self.n)])
        return int(k0 + hit[0]) if hit.size else None

    def settled(self, cond: np.ndarray, k0: int, n: int = SETTLE_STEPS,
                whole: bool = False) -> int | None:
        """First step ``k >= k0`` with ``cond`` true for ``n`` steps in a row (or to the end
        of the run, if fewer steps are left; with ``whole``, all ``n`` must be in the run:
        steps the run did not reach are not counted as good)."""
        run = 0
        for k in range(k0, self.n):
            run = run + 1 if cond[k] else 0
            if run and run >= (n if whole else min(n, self.n - (k - run + 1))):
                return k - run + 1
        return None


def reaction(view: RunView, at_s: float, end_s: float, restart_s: float | None = None,
             next_at_s: float | None = None) -> dict:
    """The observed reaction to a fault acting in ``[at_s, end_s]`` (see the module doc).

    ``restart_s``: when a new edt-fsw was started (its first answer is the FSW reset).
    ``next_at_s``: when the run's next fault began; what happens from then on is not this
    one's watchdog, detection or filter reset.
    """
    if view.n == 0:                        # no per-step record (truth.npz not written)
        return {key: None for key in ("watchdog_at_s", "fallback_state", "detected_at_s",
                                      "fsw_reset_at_s", "reconverged_at_s", "recovered_at_s")
                } | {"nominal_before": None}
    k0, k_end = view.step(at_s), view.step(end_s)
    before = min(max(k0 - 1, 0), view.n - 1)
    was_nominal = bool(view.nominal[before]) if view.n else False
    # What the loop did about it: looked for up to REACT_STEPS after the fault's end (a later
    # fault's reaction is not this one's).
    k_react = k_end + REACT_STEPS
    if next_at_s is not None and next_at_s > at_s:
        k_react = min(k_react, view.step(next_at_s))
    wd = view.first(view.watchdog, k0, k_react)
    if restart_s is not None:
        reset = view.first(view.cmd_ok, view.step(restart_s))
    else:
        reset = view.first(view.resets > view.resets[before], k0, k_react) \
            if view.resets[before] >= 0 else None
    detect = None
    if was_nominal:
        detect = view.first(view.fault_flag | view.held_safe | (view.resets > view.resets[before]),
                            k0, k_react)
    return {
        "nominal_before": was_nominal,
        "watchdog_at_s": view.time(wd),
        "fallback_state": None if wd is None else ("closed" if view.closed[wd] else "open"),
        "detected_at_s": view.time(detect),
        "fsw_reset_at_s": view.time(reset),
        "reconverged_at_s": view.time(view.settled(view.est_ok, k_end)),
        "recovered_at_s": view.time(view.settled(view.nominal, k_end)),
    }


def recorder_refusals(run_folder) -> dict[int, dict[str, int]]:
    """Frames the recorder refused, per step: ``bus_rejected.log`` placed on the timeline of
    the accepted ``SIM_TIME`` frames of ``bus.log`` (a refused frame belongs to the step whose
    SIM_TIME came next). The recorder's own, independent view of where each refusal was."""
    import bisect
    from pathlib import Path

    import can

    from protocols.codec import Codec

    out: dict[int, dict[str, int]] = {}
    folder = Path(run_folder or "")
    if not (folder / "bus_rejected.log").is_file() or not (folder / "bus.log").is_file():
        return out
    codec = Codec()
    sim_id = codec.frame_id("SIM_TIME")
    times, steps, step_hi, last = [], [], 0, -1
    for m in can.LogReader(str(folder / "bus.log")):
        if m.arbitration_id == sim_id:
            lo = int(codec.decode(m).signals["STEP"])
            if lo < last - 32768:
                step_hi += 65536
            last = lo
            times.append(m.timestamp)
            steps.append(step_hi + lo)
    for m in can.LogReader(str(folder / "bus_rejected.log")):
        i = bisect.bisect_left(times, m.timestamp)
        step = steps[i] if i < len(steps) else (steps[-1] + 1 if steps else -1)
        spec = None if m.is_extended_id else codec.spec_by_id(m.arbitration_id)
        name = spec.name if spec is not None else "unknown"
        per = out.setdefault(step, {})
        per[name] = per.get(name, 0) + 1
    return out
