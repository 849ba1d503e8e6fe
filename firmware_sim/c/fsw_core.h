/*
 * fsw_core.h -- the flight algorithms of the C flight software (issue 18, item 4).
 *
 * A port of firmware_sim/ (Python, numba) to C99: the libration model (model.py: Eq. 31
 * corrected, Vtilde Eq. 18'' corrected, RK4 propagation, ED power), the paper's
 * information-form EKF (ekf.py, Eqs. 19-33), the cold-start hypothesis bank
 * (acquisition.py), the one step (step.py fsw_step, records.py) and the Sec. V switch law
 * (control.py), with the defaults of config.py (FSWConfig).  firmware_sim/c/README.md says
 * what is ported, file by file.
 *
 * No I/O, no clock, no heap: every function works on caller-owned, fixed-size structs; the
 * cycle allocates nothing.  libm only.  Not thread-safe per state (one state, one caller).
 *
 * ---------------------------------------------------------------------------------------
 * HOW THE I/O SIDE (main loop, helper `cio`) USES IT
 *
 *   fsw_config_t cfg;  fsw_state_t st;  fsw_inputs_t in;  fsw_outputs_t out;
 *   fsw_config_default(&cfg);
 *   for each "key = value" of the [fsw] TOML table (edt-bench writes runs/<ts>/fsw.toml):
 *       if (fsw_config_set(&cfg, key, value) != FSW_CFG_OK) -> error: ..., exit 2
 *       (value is the TOML value's text: 0.1, 650000.0, true, "active" -- surrounding
 *       double or single quotes are accepted and stripped)
 *   command-line flags the same way (e.g. --mode open -> fsw_config_set(&cfg, "mode", "open"))
 *   if (fsw_config_check(&cfg, &bad_key) != FSW_CFG_OK) -> error naming bad_key, exit 2
 *   fsw_init(&st, &cfg);
 *   per authenticated SIM_TIME frame (a NEW step; see "repeated SIM_TIME" below):
 *       fill `in` from the frames received since the previous SIM_TIME
 *           (a frame that did not arrive or failed its MAC/E2E: present = 0)
 *       fsw_cycle(&st, &cfg, &in, &out);
 *       send EDT_SWITCH_CMD(SWITCH_CMD = out.closed, REASON = out.reason, STEP = k)
 *       if (out.converged): FSW_STATE_ANG(ALPHA = fsw_wrap_pi(x_hat[0]),
 *                                         BETA = fsw_wrap_pi(x_hat[1])),
 *                           FSW_STATE_RATE(ALPHA_RATE = x_hat[2], BETA_RATE = x_hat[3])
 *       FSW_PARAMS(VT_TH = cfg.v_tilde_threshold, P_TH = cfg.power_threshold_w,
 *                  MODE = cfg.mode, GND_OVR = the override the caller holds, -1 none)
 *       FSW_HEALTH(V_TILDE = converged ? v_tilde : 0, NIS = finite(nis) ? nis : 0,
 *                  DIVERGED, RESETS = min(resets, 7), TAM_SC_MISSING, TAM_TET_MISSING,
 *                  CONVERGED, STEP = k)
 *   This is what firmware_sim/process.py (FswNode._run_cycle) does.
 *
 * Ground commands (GND_CMD, firmware_sim/ground.py): they take effect at the next cycle.
 *   GND_OVR -1/0/1 -> the caller keeps it and passes it as in.ground_code every cycle;
 *   MODE 0/1/2     -> cfg.mode = FSW_MODE_PASSIVE / ACTIVE / OPEN;
 *   VT_TH, P_TH    -> cfg.v_tilde_threshold, cfg.power_threshold_w.
 *   fsw_cycle reads these three config fields every cycle (as edt-fsw's compiled step reads
 *   its config record); changing them between cycles is allowed, nothing else of the config
 *   may change after fsw_init.
 *
 * Repeated SIM_TIME (the plant's start-up handshake re-sends step 0 until it hears an
 * answer): edt-fsw answers it again with the LAST cycle's outputs and does NOT call the step
 * a second time (firmware_sim/process.py, duplicate_sim_time).  That is the caller's
 * business here too: keep the last fsw_outputs_t with its (t_s, STEP) and resend it.  Were
 * fsw_cycle called with the same t_s, it would count a time fault (no prediction) and update
 * the filter with the same sample a second time -- exactly what Python's fsw_step does, but
 * not what edt-fsw does.
 *
 * Units: as the bus carries them (protocols/edt.dbc): TAMs in nT, current in mA, time in s;
 * outputs in rad, rad/s, W.  The config is SI (the FSWConfig field names say the unit).
 * ---------------------------------------------------------------------------------------
 */
#ifndef FSW_CORE_H
#define FSW_CORE_H

#ifdef __cplusplus
extern "C" {
#endif

#define FSW_NH 4                 /* hypothesis slots: 2 seeds + 2 from a branch check */

/* EDT_SWITCH_CMD.REASON (protocols/edt.dbc VAL_ 64 REASON; firmware_sim/control.py) */
enum fsw_reason {
    FSW_REASON_MODE = 0,
    FSW_REASON_LYAPUNOV_LOW = 1,
    FSW_REASON_POWER_NEGATIVE = 2,
    FSW_REASON_POWER_POSITIVE = 3,
    FSW_REASON_WATCHDOG = 4,
    FSW_REASON_GROUND = 5,
    FSW_REASON_ACQUIRING = 6
};

/* FSW_PARAMS.MODE / GND_CMD MODE (VAL_ 515 MODE) */
enum fsw_mode { FSW_MODE_PASSIVE = 0, FSW_MODE_ACTIVE = 1, FSW_MODE_OPEN = 2 };

/* ground override codes (VAL_ 515 GND_OVR) */
enum fsw_ground { FSW_GROUND_NONE = -1, FSW_GROUND_OPEN = 0, FSW_GROUND_CLOSED = 1 };

/* TAM_SC / TAM_TETHER STATUS (VAL_ 257/258 STATUS); anything but VALID counts as missing */
enum fsw_tam_status { FSW_TAM_VALID = 0, FSW_TAM_SATURATED = 1, FSW_TAM_SELFTEST_FAIL = 2 };

/* estimator health for fsw_law (control.HEALTH_*) */
enum fsw_health { FSW_HEALTH_OK = 0, FSW_HEALTH_ACQUIRING = 1, FSW_HEALTH_FAULT = 2 };

enum fsw_estimator { FSW_ESTIMATOR_PAPER = 0, FSW_ESTIMATOR_ROBUST = 1 };
enum fsw_phi { FSW_PHI_PAPER = 0, FSW_PHI_SUBSTEP = 1 };
enum fsw_phase { FSW_PHASE_EMPTY = 0, FSW_PHASE_ACQUIRING = 1, FSW_PHASE_LOCKED = 2 };

/* fsw_config_set / fsw_config_check results */
enum fsw_cfg_result {
    FSW_CFG_OK = 0,
    FSW_CFG_UNKNOWN_KEY = 1,     /* not a field of FSWConfig */
    FSW_CFG_BAD_VALUE = 2,       /* not a number / bool / one of the names, or out of range */
    FSW_CFG_UNSUPPORTED = 3      /* a field of FSWConfig this port does not implement:
                                    nvm_file other than "" (no warm restart: cold start only) */
};

/*
 * The configuration: the fields of firmware_sim.config.FSWConfig, same names, same units,
 * same defaults (fsw_config_default).  The string fields are codes here: phi, estimator,
 * mode.  The warm-restart fields are accepted and kept but unused (this port always starts
 * cold; nvm_file must be empty).
 */
typedef struct {
    /* model (Eq. 31) */
    double orbit_alt_m;              /* 650e3 */
    double omega0_rad_s;             /* 0 = sqrt(mu / (R_E + orbit_alt_m)^3) */
    double inertia_kg_m2;            /* dumbbell_defaults(): ~1.94e7 */
    double d_ed_m;                   /* dumbbell_defaults(): ~ +9 m */
    double conductive_length_m;      /* 1000 */
    double im_over_icathode;         /* 0.6 */
    double current_ref_a;            /* 0.1: I(0) assumed for the power sign before any flows */
    /* EKF (Sec. V) */
    double sigma_tam_sc_nt;          /* 50 */
    double sigma_tam_tet_nt;         /* 50 */
    double q;                        /* 1e-12: Q = q I */
    double p0_inv;                   /* 1e-8: (P0-)^-1 = p0_inv I (estimator "paper") */
    double step_s;                   /* 0.005: RK4 step */
    int phi;                         /* FSW_PHI_PAPER ("paper") or FSW_PHI_SUBSTEP */
    int update_iterations;           /* 1 = the paper's EKF; > 1 iterated EKF */
    /* cold start */
    int estimator;                   /* FSW_ESTIMATOR_ROBUST (default) or _PAPER */
    double angle_prior_rad;          /* 0.3 */
    double rate_prior_over_omega0;   /* sqrt(3) */
    double prune_gate;               /* 25 */
    double merge_rad;                /* 1e-3 */
    /* health */
    double nis_bound;                /* 16.27 */
    int diverge_cycles;              /* 5 */
    int reset_cycles;                /* 10 */
    int silent_cycles;               /* 3 */
    int warmup_cycles;               /* 10 */
    double angle_sigma_max_rad;      /* 2.618e-3 */
    double rate_sigma_max_rad_s;     /* 8.727e-5 */
    double v_tilde_sigma_max;        /* 0.03 */
    double converged_exit_factor;    /* 1.5 */
    double rate_valid_max_rad_s;     /* 0.08 */
    double v_tilde_valid_max;        /* 13 */
    double max_gap_s;                /* 600 */
    /* warm restart (accepted, unused: cold start only; nvm_file = "" is accepted, any
     * other value is FSW_CFG_UNSUPPORTED) */
    double warm_max_age_s;           /* 600 */
    double warm_accel_sigma_rad_s2;  /* 1e-8 */
    int warm_nis_updates;            /* 5 */
    double warm_nis_sum_bound;       /* 0 */
    /* control (Sec. V); the caller may change these three between cycles (GND_CMD) */
    int mode;                        /* FSW_MODE_ACTIVE */
    double v_tilde_threshold;        /* 0.1 */
    double power_threshold_w;        /* 0 */
    int safe_closed;                 /* 1: WATCHDOG / ACQUIRING state closed */
} fsw_config_t;

/* One cycle's bus inputs (the frames received since the previous SIM_TIME). */
typedef struct {
    double t_s;                      /* SIM_TIME_MS / 1000.0 (divide: exact for whole s) */
    double tam_sc_nt[3];             /* TAM_SC BX, BY, BZ: orbital axes, nT */
    int tam_sc_status;               /* its STATUS */
    int tam_sc_present;              /* 0: no (valid) frame this step */
    double tam_tet_nt[3];            /* TAM_TETHER BX, BY, BZ: tether axes, nT */
    int tam_tet_status;
    int tam_tet_present;
    double current_ma;               /* EDT_HK CURRENT (cathode current I(0)), mA */
    int current_present;             /* 0: keep the last one */
    int ground_code;                 /* FSW_GROUND_NONE (-1), _OPEN (0), _CLOSED (1) */
} fsw_inputs_t;

/* What one cycle decided and knows (firmware_sim.cycle.CycleResult). */
typedef struct {
    int closed;                      /* EDT_SWITCH_CMD.SWITCH_CMD: 1 closed, 0 open */
    int reason;                      /* enum fsw_reason */
    double x_hat[4];                 /* alpha, beta (rad, NOT wrapped), rates (rad/s) */
    double v_tilde;                  /* Eq. 18'' of x_hat */
    double ed_power_w;               /* M_ED . omega_rel for the current that flows closed */
    double nis;                      /* NaN when there was no update this cycle */
    int diverged;
    long resets;
    int tam_sc_missing;              /* silent >= silent_cycles cycles */
    int tam_tet_missing;
    int updated;                     /* a measurement update ran this cycle */
    int healthy;                     /* converged and no fault */
    int converged;                   /* x_hat, v_tilde, ed_power are a valid estimate */
    double innovation_nt[3];         /* z - h(x-) of the selected hypothesis, nT (if updated) */
    double angle_sigma_rad;          /* the selected hypothesis' largest 1-sigma (inf: none) */
    double rate_sigma_rad_s;
    double v_tilde_sigma;
} fsw_outputs_t;

/* The state: the hypothesis bank and the bookkeeping of firmware_sim/records.py
 * STATE_DTYPE (without the warm-start fields).  Plain data: copyable with memcpy. */
typedef struct {
    double hx[FSW_NH][4];            /* state of each hypothesis */
    double hY[FSW_NH][4][4];         /* information matrix Y = P^-1 of each */
    double hscore[FSW_NH];           /* -2 log L since the last seeding */
    int halive[FSW_NH];
    int hfresh[FSW_NH];              /* seeded, not yet updated (not scored) */
    long hupdates[FSW_NH];
    int best;
    int phase;                       /* enum fsw_phase */
    double t_prev;
    int has_prev;
    int high_nis;                    /* consecutive updates with NIS > nis_bound */
    int diverged;
    long resets;
    long branch_checks;
    long cycles;
    long time_faults;                /* clock not moving forward (backwards, repeated, NaN) */
    long sc_silent;
    long tet_silent;
    double b_hold_t[3];              /* spacecraft field held for the next prediction, T */
    double i_mean_a;                 /* I_m for the prediction, A */
    double i_mean_power_a;           /* I_m for the ED power sign, A (last one that flowed) */
    fsw_outputs_t out;               /* the last cycle's outputs (converged: hysteresis) */
} fsw_state_t;

/* ---- configuration ---------------------------------------------------------------- */
void fsw_config_default(fsw_config_t *cfg);
/* Set one field from its TOML / command-line text; FSW_CFG_OK or why not (nothing set). */
int fsw_config_set(fsw_config_t *cfg, const char *key, const char *value);
/* FSWConfig.validate(): FSW_CFG_OK, or FSW_CFG_BAD_VALUE / _UNSUPPORTED with *bad_key the
 * field's name (a static string). */
int fsw_config_check(const fsw_config_t *cfg, const char **bad_key);
/* Derived values (FSWConfig properties). */
double fsw_omega0_rad_s(const fsw_config_t *cfg);
double fsw_rate_prior_rad_s(const fsw_config_t *cfg);

/* ---- the cycle --------------------------------------------------------------------- */
/* Power-on state (records.init_state): no hypothesis, closed, reason MODE. */
void fsw_init(fsw_state_t *st, const fsw_config_t *cfg);
/* One cycle (step.fsw_step), in place on st; *out is a copy of st->out. */
void fsw_cycle(fsw_state_t *st, const fsw_config_t *cfg, const fsw_inputs_t *in,
               fsw_outputs_t *out);

/* ---- building blocks (exported for the cross-check tests) -------------------------- */
/* sizeof of the four structs (0 config, 1 state, 2 inputs, 3 outputs; else 0): a binding
 * (firmware_sim/c_core.py, ctypes) checks its layout against them */
unsigned long fsw_struct_size(int which);
/* model parameter vector p: omega0, J, d_ED, L, I_m (firmware_sim/model.py make_params) */
enum { FSW_P_OMEGA0 = 0, FSW_P_J = 1, FSW_P_DED = 2, FSW_P_L = 3, FSW_P_IM = 4,
       FSW_N_PARAMS = 5 };
double fsw_wrap_pi(double a);
void fsw_model_f(const double x[4], const double p[5], const double b_orb_t[3],
                 double xdot[4]);
void fsw_model_jacobian(const double x[4], const double p[5], const double b_orb_t[3],
                        double F[4][4]);
void fsw_rk4_propagate(const double x[4], const double p[5], const double b_orb_t[3],
                       double dt_s, long n_steps, double out[4]);
double fsw_v_tilde(const double x[4], double omega0_rad_s);
double fsw_v_tilde_sigma(const double x[4], const double P[4][4], double omega0_rad_s);
double fsw_ed_power_w(const double x[4], const double p[5], const double b_orb_t[3]);
/* Inverse of a 4x4 SPD matrix by Cholesky; returns 0, or -1 (out all NaN) if not SPD. */
int fsw_inv_spd4(const double A[4][4], double out[4][4]);
/* ekf.predict: in place on x, Y */
void fsw_ekf_predict(double x[4], double Y[4][4], const double p[5], const double b_orb_t[3],
                     double interval_s, double step_s, const double q_diag[4], int phi);
/* ekf.update: in place on x, Y; returns NIS; innov_t receives z - h(x-) (T) */
double fsw_ekf_update(double x[4], double Y[4][4], const double z_t[3],
                      const double b_sat_t[3], const double r_sc_t2[3],
                      const double r_tet_t2[3], int n_iter, double innov_t[3]);
/* acquisition.branches: out[i] = (alpha, beta) of branch i, NaN without horizontal field */
void fsw_acq_branches(const double b_sat[3], const double b_tet[3], double half_min_rad,
                      double out[2][2]);
/* control.law; health enum fsw_health; returns closed (1) / open (0), *reason */
int fsw_law(int mode, double v_tilde, double ed_power_w, int health,
            double v_tilde_threshold, double power_threshold_w, int safe_closed,
            int ground_code, int *reason);

#ifdef __cplusplus
}
#endif
#endif /* FSW_CORE_H */
