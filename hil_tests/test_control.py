"""The switch law (firmware_sim.control, paper Sec. V) and its use inside the cycle."""
import math

import numpy as np
import pytest

from firmware_sim import control as c
from firmware_sim import model
from firmware_sim.config import FSWConfig
from firmware_sim.cycle import FlightSoftware

# (mode, v_tilde, power_w, healthy, ground) -> (closed, reason); thresholds 0.1 and 0 W
TRUTH_TABLE = [
    ("active", 0.05, +1e-3, True, None, (True, c.REASON_LYAPUNOV_LOW)),
    ("active", 0.05, -1e-3, True, None, (True, c.REASON_LYAPUNOV_LOW)),
    ("active", 0.10, +1e-3, True, None, (True, c.REASON_LYAPUNOV_LOW)),   # not strictly above
    ("active", 0.50, +1e-3, True, None, (False, c.REASON_POWER_POSITIVE)),
    ("active", 0.50, -1e-3, True, None, (True, c.REASON_POWER_NEGATIVE)),
    ("active", 0.50, 0.0, True, None, (True, c.REASON_POWER_NEGATIVE)),     # not strictly above
    ("active", 0.50, +1e-3, False, None, (True, c.REASON_WATCHDOG)),
    ("passive", 5.0, +1.0, True, None, (True, c.REASON_MODE)),
    ("passive", 5.0, +1.0, False, None, (True, c.REASON_MODE)),
    ("open", 0.0, -1.0, True, None, (False, c.REASON_MODE)),
    ("active", 0.5, +1e-3, True, True, (True, c.REASON_GROUND)),
    ("passive", 0.0, 0.0, True, False, (False, c.REASON_GROUND)),
]


@pytest.mark.parametrize("mode,vt,pw,healthy,ground,expected", TRUTH_TABLE)
def test_truth_table(mode, vt, pw, healthy, ground, expected):
    assert c.switch_law(mode, vt, pw, healthy, ground_closed=ground) == expected


def test_thresholds_and_safe_state_are_configurable():
    assert c.switch_law("active", 0.5, 1e-3, True, v_tilde_threshold=1.0) == (
        True, c.REASON_LYAPUNOV_LOW)
    assert c.switch_law("active", 0.5, 1e-3, True, power_threshold_w=1e-2) == (
        True, c.REASON_POWER_NEGATIVE)
    assert c.switch_law("active", 0.5, 1e-3, False, safe_closed=False) == (
        False, c.REASON_WATCHDOG)


def test_acquiring_holds_the_safe_state_and_a_fault_wins():
    """Not converged yet -> the safe state with reason ACQUIRING; a fault (healthy False)
    is WATCHDOG even while acquiring; passive/open/ground modes are not affected."""
    assert c.switch_law("active", 0.5, 1e-3, True, acquiring=True) == (True, c.REASON_ACQUIRING)
    assert c.switch_law("active", 0.5, 1e-3, True, acquiring=True, safe_closed=False) == (
        False, c.REASON_ACQUIRING)
    assert c.switch_law("active", 0.5, 1e-3, False, acquiring=True) == (True, c.REASON_WATCHDOG)
    assert c.switch_law("open", 0.5, 1e-3, True, acquiring=True) == (False, c.REASON_MODE)
    assert c.switch_law("active", 0.5, 1e-3, True, acquiring=True, ground_closed=False) == (
        False, c.REASON_GROUND)


def test_unknown_mode_is_an_error():
    with pytest.raises(ValueError, match="mode must be one of"):
        c.switch_law("auto", 0.0, 0.0, True)


def test_power_sign_on_hand_built_states():
    """Hand-built: the out-of-plane ED torque term of beta_ddot is +k (b_r sin a - b_t cos a);
    at alpha = 0 with b along -theta it pushes beta positive, so a beta swinging positive gains
    energy (power > 0, open) and one swinging back loses it (power < 0, closed)."""
    cfg = FSWConfig()
    p = model.make_params(cfg.omega0_resolved_rad_s, cfg.inertia_kg_m2, 9.0, 1000.0, 0.05)
    b = np.array([0.0, -3e-5, 0.0])
    x_out = np.array([0.0, 0.1, 0.0, +1e-3])
    x_back = np.array([0.0, 0.1, 0.0, -1e-3])
    assert model.f(np.array([0.0, 0.0, 0.0, 0.0]), p, b)[3] > 0
    assert model.ed_power_w(x_out, p, b) > 0 > model.ed_power_w(x_back, p, b)


def test_cycle_uses_a_reference_current_for_the_power_sign_when_open():
    """When the switch is open no current flows, but the law needs the sign of the power the
    current WOULD have: the cycle uses the last non-zero I_m (or current_ref_a)."""
    fsw = FlightSoftware(FSWConfig(warmup_cycles=1, estimator="paper"))
    b = np.array([0.0, -30000.0, 0.0])
    r1 = fsw.cycle(0.0, b, b, 0.0)
    assert r1.ed_power == 0.0 or math.isfinite(r1.ed_power)
    fsw.x[:] = [0.0, 0.1, 0.0, 1e-3]
    fsw.Y[:] = np.eye(4) * 1e12
    p = fsw.p.copy()
    p[model.P_IM] = fsw.config.current_ref_a * fsw.config.im_over_icathode
    r = fsw.cycle(1e-9, None, None, 0.0)   # dt ~ 0: no prediction to speak of
    assert r.ed_power == pytest.approx(model.ed_power_w(r.x_hat, p, b * 1e-9), rel=1e-6)
