"""The tether-current switch law (paper Sec. V, after its Ref. 39).

Open the circuit when the libration energy is high, ``Vtilde > Vtilde_th`` (Eq. 18'', default
0.1), AND the ED torque is pumping energy into the libration, ``M_ED . omega_rel > P_th``
(default 0 W); otherwise keep it closed (the current flows and deorbits).  Modes: ``passive``
(always closed), ``active`` (the law), ``open`` (always open).  An unhealthy estimator (no data,
diverged, not yet converged, a TAM silent) gives the configured safe state with reason WATCHDOG;
a ground override wins over everything.

Reason codes are those of ``EDT_SWITCH_CMD.REASON`` (docs/architecture.md).
"""
from __future__ import annotations

MODES = ("passive", "active", "open")

REASON_MODE = 0
REASON_LYAPUNOV_LOW = 1
REASON_POWER_NEGATIVE = 2
REASON_POWER_POSITIVE = 3
REASON_WATCHDOG = 4
REASON_GROUND = 5

REASON_NAMES = {
    REASON_MODE: "MODE",
    REASON_LYAPUNOV_LOW: "LYAPUNOV_LOW",
    REASON_POWER_NEGATIVE: "POWER_NEGATIVE",
    REASON_POWER_POSITIVE: "POWER_POSITIVE",
    REASON_WATCHDOG: "WATCHDOG",
    REASON_GROUND: "GROUND",
}


def switch_law(mode: str, v_tilde: float, ed_power_w: float, healthy: bool, *,
               v_tilde_threshold: float = 0.1, power_threshold_w: float = 0.0,
               safe_closed: bool = True, ground_closed: bool | None = None) -> tuple[bool, int]:
    """Decide the switch for one cycle.

    Parameters
    ----------
    mode : {"passive", "active", "open"}
    v_tilde : float
        Estimated nondimensional Lyapunov function (Eq. 18'' corrected).
    ed_power_w : float
        Estimated ED power ``M_ED . omega_rel`` (W) for the current that flows when closed.
    healthy : bool
        The estimator is converged and consistent and both TAMs report.
    v_tilde_threshold, power_threshold_w : float
        Sec. V thresholds (paper: 0.1 and 0).
    safe_closed : bool
        Switch state when the estimator is unhealthy (WATCHDOG); closed = passive deorbit.
    ground_closed : bool or None
        Ground override; ``None`` means none.

    Returns
    -------
    (closed, reason) : (bool, int)
    """
    if ground_closed is not None:
        return bool(ground_closed), REASON_GROUND
    if mode == "passive":
        return True, REASON_MODE
    if mode == "open":
        return False, REASON_MODE
    if mode != "active":
        raise ValueError(f"mode must be one of {MODES} (got {mode!r})")
    if not healthy:
        return bool(safe_closed), REASON_WATCHDOG
    if not v_tilde > v_tilde_threshold:
        return True, REASON_LYAPUNOV_LOW
    if ed_power_w > power_threshold_w:
        return False, REASON_POWER_POSITIVE
    return True, REASON_POWER_NEGATIVE
