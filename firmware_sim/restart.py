"""Warm restart from a checkpoint: the decision and the state it starts from.

A real flight computer that reboots does not forget a converged attitude estimate: it reads
the last one from non-volatile memory, carries it over the outage and checks it against the
first new measurements before it trusts it.  This module is that logic, pure (no file, no
clock, no bus): :mod:`firmware_sim.nvm` reads and writes the checkpoint, the shell
(``edt-fsw --nvm FILE``) calls :func:`decide` at the first SIM_TIME after a start, and the
step (:func:`firmware_sim.step.fsw_step`) only gets the state to start from.

:func:`decide` takes the checkpoint read back (or why there is none) and the first sample
time, and returns the state (None = the ordinary cold start) and a :class:`Restart` report:

- **cold** when there is no checkpoint, it is corrupt, it was written with another
  configuration, the first sample is not later than it (another run, a clock that went back),
  it is older than ``warm_max_age_s`` of sim time, or it holds no estimate;
- **warm** otherwise: the saved hypotheses are propagated over the gap as predict-only cycles
  of 1 s (:func:`firmware_sim.step.coast`, up to 1 s before the first sample: the step does
  the last interval), their covariance is inflated for the gap (an unknown angular
  acceleration of 1-sigma ``warm_accel_sigma_rad_s2``, constant over the gap Delta:
  [[Delta^4/4, Delta^3/2], [Delta^3/2, Delta^2]] sigma^2 per axis), the health counters of
  the outage are cleared, and the NIS gate is opened: CONVERGED is withheld until the first
  ``warm_nis_updates`` updates pass it, and a failure falls back to the robust cold start
  (:func:`firmware_sim.step._warm_check`).  :meth:`Restart.follow` reads the outcome from the
  state after each cycle.
"""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

from firmware_sim import step
from firmware_sim.records import (PHASE_EMPTY, WARM_REJECTED, WARM_VALIDATED,
                                  WARM_VALIDATING)


@dataclass
class Restart:
    """How this process started (the ``restart`` entry of edt-fsw's report)."""

    kind: str                              # "warm" or "cold"
    reason: str
    age_s: float | None = None             # sim time from the checkpoint to the first sample
    validated_at_s: float | None = None    # sim time the NIS gate passed (warm)
    checkpoint_t_s: float | None = None
    rejected_at_s: float | None = None     # sim time the NIS gate failed (then cold)

    def follow(self, state: np.ndarray) -> None:
        """Take the NIS gate's outcome from the state after a cycle."""
        s = state[0]
        if self.kind != "warm" or self.validated_at_s is not None:
            return
        if s["warm"] == WARM_VALIDATED:
            self.validated_at_s = float(s["warm_t"])
            self.reason = "validated"
        elif s["warm"] == WARM_REJECTED:
            self.kind = "cold"
            self.rejected_at_s = float(s["warm_t"])
            self.reason = (f"nis_gate_failed: NIS sum {float(s['validate_nis_sum']):.1f} above "
                           "the bound; robust cold start")

    def as_dict(self) -> dict:
        return asdict(self)


def inflate(Y: np.ndarray, gap_s: float, accel_sigma_rad_s2: float) -> np.ndarray:
    """The information matrix with its covariance inflated for a gap (module doc)."""
    P = np.linalg.inv(Y)
    q = accel_sigma_rad_s2 ** 2
    g = gap_s
    for a, r in ((0, 2), (1, 3)):                     # (alpha, alpha rate), (beta, beta rate)
        P[a, a] += q * g ** 4 / 4
        P[a, r] += q * g ** 3 / 2
        P[r, a] += q * g ** 3 / 2
        P[r, r] += q * g ** 2
    Y = np.linalg.inv(0.5 * (P + P.T))
    return 0.5 * (Y + Y.T)


def warm_state(saved: np.ndarray, cfg: np.ndarray, config, t_first_s: float) -> np.ndarray:
    """The state to run the first sample ``t_first_s`` with, from the checkpoint ``saved``
    (module doc; the caller has checked that the gap is positive and not too old)."""
    st = saved.copy()
    s = st[0]
    gap = t_first_s - float(s["t_prev"])
    if gap > 1.0:
        step.coast(st, cfg, t_first_s - 1.0)
    for i in range(step.NH):
        if s["halive"][i]:
            s["hY"][i] = inflate(s["hY"][i], gap, config.warm_accel_sigma_rad_s2)
    s["sc_silent"] = s["tet_silent"] = 0          # the FSW was silent, not the TAMs
    s["high_nis"] = 0
    s["diverged"] = False
    s["converged"] = False                        # entry bounds again, after the gate
    s["validate_left"] = config.warm_nis_updates
    s["validate_nis_sum"] = 0.0
    s["warm"] = WARM_VALIDATING
    s["warm_t"] = np.nan
    return st


def decide(saved: np.ndarray | None, why_none: str, cfg: np.ndarray, config,
           t_first_s: float) -> tuple[np.ndarray | None, Restart]:
    """The restart at the first sample ``t_first_s`` (module doc).

    Parameters
    ----------
    saved : STATE_DTYPE record (1,) or None
        The checkpoint's state (already checked: checksum, configuration), or None.
    why_none : str
        Why there is none (``no_checkpoint``, ``corrupt: ...``, ``config_mismatch``).
    cfg, config : the step's configuration record and the ``FSWConfig`` it came from.
    """
    if saved is None:
        return None, Restart("cold", why_none)
    t_saved = float(saved[0]["t_prev"])
    gap = t_first_s - t_saved
    info = Restart("cold", "", age_s=gap, checkpoint_t_s=t_saved)
    if not (math.isfinite(gap) and gap > 0):
        info.reason = (f"clock_behind: first sample at {t_first_s:g} s is not after the "
                       f"checkpoint's {t_saved:g} s (another run?)")
    elif gap > config.warm_max_age_s:
        info.reason = f"stale: {gap:g} s old, bound {config.warm_max_age_s:g} s"
    elif int(saved[0]["phase"]) == PHASE_EMPTY or not bool(saved[0]["has_prev"]):
        info.reason = "empty: the checkpoint holds no estimate"
    else:
        info.kind, info.reason = "warm", "validating"
        return warm_state(saved, cfg, config, t_first_s), info
    return None, info


__all__ = ["Restart", "decide", "warm_state", "inflate"]
