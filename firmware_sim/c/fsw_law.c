/*
 * fsw_law.c -- the tether-current switch law (paper Sec. V, after its Ref. 39): a port of
 * firmware_sim/control.py law().
 *
 * Open the circuit when the libration energy is high, Vtilde > Vtilde_th (Eq. 18''), AND the
 * ED torque pumps energy into the libration, M_ED . omega_rel > P_th; otherwise closed.
 * Modes passive (always closed), active (the law), open (always open).  An estimate not yet
 * converged gives the safe state with ACQUIRING, an unhealthy estimator (diverged, a TAM
 * silent) with WATCHDOG; a ground override wins over everything.
 */
#include "fsw_core.h"

int fsw_law(int mode, double v_tilde, double ed_power_w, int health,
            double v_tilde_threshold, double power_threshold_w, int safe_closed,
            int ground_code, int *reason)
{
    if (ground_code >= 0) {
        *reason = FSW_REASON_GROUND;
        return ground_code == 1;
    }
    *reason = FSW_REASON_MODE;
    if (mode == FSW_MODE_PASSIVE)
        return 1;
    if (mode == FSW_MODE_OPEN)
        return 0;
    if (health == FSW_HEALTH_FAULT) {
        *reason = FSW_REASON_WATCHDOG;
        return safe_closed != 0;
    }
    if (health != FSW_HEALTH_OK) {
        *reason = FSW_REASON_ACQUIRING;
        return safe_closed != 0;
    }
    if (!(v_tilde > v_tilde_threshold)) {        /* also closed for a NaN estimate */
        *reason = FSW_REASON_LYAPUNOV_LOW;
        return 1;
    }
    if (ed_power_w > power_threshold_w) {
        *reason = FSW_REASON_POWER_POSITIVE;
        return 0;
    }
    *reason = FSW_REASON_POWER_NEGATIVE;
    return 1;
}
