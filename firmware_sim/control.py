"""The tether-current switch law (paper Sec. V, after its Ref. 39).

Open the circuit when the libration energy is high, ``Vtilde > Vtilde_th`` (Eq. 18'', default
0.1), AND the ED torque is pumping energy into the libration, ``M_ED . omega_rel > P_th``
(default 0 W); otherwise keep it closed (the current flows and deorbits).  Modes: ``passive``
(always closed), ``active`` (the law), ``open`` (always open).  An estimate that has not
converged yet (cold start, restart, re-acquisition: :mod:`firmware_sim.step`) gives the
configured safe state with reason ACQUIRING; an unhealthy estimator (diverged, a TAM silent)
gives it with reason WATCHDOG; a ground override wins over everything.

Reason codes are those of ``EDT_SWITCH_CMD.REASON`` (docs/architecture.md).

The law itself is :func:`law`, compiled (numba) on integer codes and called by the one
flight-software step (:func:`firmware_sim.step.fsw_step`) that ``edt-fsw``, the Monte Carlo and
the offline active deorbit all run; :func:`switch_law` is its keyword/string face.
"""
from __future__ import annotations

from numba import njit

MODES = ("passive", "active", "open")
MODE_PASSIVE = 0
MODE_ACTIVE = 1
MODE_OPEN = 2
MODE_CODES = {"passive": MODE_PASSIVE, "active": MODE_ACTIVE, "open": MODE_OPEN}
GROUND_NONE = -1          # ground override codes for :func:`law`: none, open (0), closed (1)

REASON_MODE = 0
REASON_LYAPUNOV_LOW = 1
REASON_POWER_NEGATIVE = 2
REASON_POWER_POSITIVE = 3
REASON_WATCHDOG = 4
REASON_GROUND = 5
REASON_ACQUIRING = 6

# estimator health codes for :func:`law`
HEALTH_OK = 0             # converged estimate, both TAMs reporting
HEALTH_ACQUIRING = 1      # no converged estimate yet
HEALTH_FAULT = 2          # diverged filter or a silent TAM

REASON_NAMES = {
    REASON_MODE: "MODE",
    REASON_LYAPUNOV_LOW: "LYAPUNOV_LOW",
    REASON_POWER_NEGATIVE: "POWER_NEGATIVE",
    REASON_POWER_POSITIVE: "POWER_POSITIVE",
    REASON_WATCHDOG: "WATCHDOG",
    REASON_GROUND: "GROUND",
    REASON_ACQUIRING: "ACQUIRING",
}


@njit(cache=True)
def law(mode_code, v_tilde, ed_power_w, health, v_tilde_threshold, power_threshold_w,
        safe_closed, ground_code):
    """The Sec. V law on codes: ``(closed, reason)``; see :func:`switch_law` for the meaning.

    ``mode_code`` is one of MODE_PASSIVE/ACTIVE/OPEN (an unknown code acts as ``active``: the
    callers validate the mode), ``health`` HEALTH_OK/ACQUIRING/FAULT, ``ground_code``
    GROUND_NONE, 0 (open) or 1 (closed).
    """
    if ground_code >= 0:
        return ground_code == 1, REASON_GROUND
    if mode_code == MODE_PASSIVE:
        return True, REASON_MODE
    if mode_code == MODE_OPEN:
        return False, REASON_MODE
    if health == HEALTH_FAULT:
        return safe_closed, REASON_WATCHDOG
    if health != HEALTH_OK:
        return safe_closed, REASON_ACQUIRING
    if not v_tilde > v_tilde_threshold:       # also closed for a NaN estimate
        return True, REASON_LYAPUNOV_LOW
    if ed_power_w > power_threshold_w:
        return False, REASON_POWER_POSITIVE
    return True, REASON_POWER_NEGATIVE


def switch_law(mode: str, v_tilde: float, ed_power_w: float, healthy: bool, *,
               v_tilde_threshold: float = 0.1, power_threshold_w: float = 0.0,
               safe_closed: bool = True, ground_closed: bool | None = None,
               acquiring: bool = False) -> tuple[bool, int]:
    """Decide the switch for one cycle.

    Parameters
    ----------
    mode : {"passive", "active", "open"}
    v_tilde : float
        Estimated nondimensional Lyapunov function (Eq. 18'' corrected).
    ed_power_w : float
        Estimated ED power ``M_ED . omega_rel`` (W) for the current that flows when closed.
    healthy : bool
        The estimator is consistent and both TAMs report (False: WATCHDOG).
    v_tilde_threshold, power_threshold_w : float
        Sec. V thresholds (paper: 0.1 and 0).
    safe_closed : bool
        Switch state when the estimator is unhealthy (WATCHDOG); closed = passive deorbit.
    ground_closed : bool or None
        Ground override; ``None`` means none.
    acquiring : bool
        The estimate has not converged yet (ACQUIRING; a fault, ``healthy=False``, wins).

    Returns
    -------
    (closed, reason) : (bool, int)
    """
    code = MODE_CODES.get(mode)
    if code is None and ground_closed is None:
        raise ValueError(f"mode must be one of {MODES} (got {mode!r})")
    ground = GROUND_NONE if ground_closed is None else int(bool(ground_closed))
    health = (HEALTH_FAULT if not healthy else HEALTH_ACQUIRING if acquiring else HEALTH_OK)
    closed, reason = law(MODE_ACTIVE if code is None else code, float(v_tilde),
                         float(ed_power_w), health, float(v_tilde_threshold),
                         float(power_threshold_w), bool(safe_closed), ground)
    return bool(closed), int(reason)
