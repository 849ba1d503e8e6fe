/*
 * fsw_step.c -- the one flight-software cycle: a port of firmware_sim/step.py fsw_step (and
 * records.py init_state / make_config), without the warm restart (this port starts cold).
 *
 * Per cycle, at sample time t_s:
 * 1. time update of every live hypothesis from the previous cycle's time with the field and
 *    current held from it (fsw_ekf_predict, Eqs. 32-33); a clock not moving forward skips
 *    it (time_faults), a gap above max_gap_s reinitialises;
 * 2. with both TAMs: seeding when there is no hypothesis (robust: the branches of
 *    fsw_acq.c; paper: x0 = 0, (P0-)^-1 = p0_inv I), the measurement update of every
 *    hypothesis (Eqs. 19-27), likelihood scores, pruning and selection, NIS health of the
 *    selected one (diverged after diverge_cycles high-NIS updates in a row, which in the
 *    robust estimator re-seeds the branches of that sample beside it; reset after
 *    reset_cycles);
 * 3. the field and current are held for the next prediction;
 * 4. converged / healthy, Vtilde (Eq. 18''), ED power and the Sec. V law (fsw_law.c).
 */
#include <math.h>
#include <string.h>

#include "fsw_internal.h"

/* What records.make_config derives from the configuration (SI, T^2). */
typedef struct {
    double p[FSW_N_PARAMS];
    double r_sc_t2[3], r_tet_t2[3], q[4];
    double rate_prior_rad_s;
} derived_t;

static void derive(const fsw_config_t *c, derived_t *d)
{
    int i;
    d->p[FSW_P_OMEGA0] = fsw_omega0_rad_s(c);
    d->p[FSW_P_J] = c->inertia_kg_m2;
    d->p[FSW_P_DED] = c->d_ed_m;
    d->p[FSW_P_L] = c->conductive_length_m;
    d->p[FSW_P_IM] = 0.0;
    for (i = 0; i < 3; i++) {
        d->r_sc_t2[i] = pow(c->sigma_tam_sc_nt * FSW_NT, 2.0);   /* Python's ** 2 is pow */
        d->r_tet_t2[i] = pow(c->sigma_tam_tet_nt * FSW_NT, 2.0);
    }
    for (i = 0; i < 4; i++)
        d->q[i] = c->q;
    d->rate_prior_rad_s = fsw_rate_prior_rad_s(c);
}

void fsw_init(fsw_state_t *st, const fsw_config_t *cfg)
{
    memset(st, 0, sizeof(*st));
    st->best = 0;
    st->phase = FSW_PHASE_EMPTY;
    st->i_mean_power_a = cfg->current_ref_a * cfg->im_over_icathode;
    st->out.closed = 1;
    st->out.reason = FSW_REASON_MODE;
    st->out.nis = NAN;
    st->out.angle_sigma_rad = INFINITY;
    st->out.rate_sigma_rad_s = INFINITY;
    st->out.v_tilde_sigma = INFINITY;
}

/* Drop every hypothesis (counted as a reset); the next sample pair seeds again. */
static void reinitialise(fsw_state_t *s)
{
    int i;
    for (i = 0; i < FSW_NH; i++)
        s->halive[i] = 0;
    s->phase = FSW_PHASE_EMPTY;
    s->high_nis = 0;
    s->diverged = 0;
    s->resets += 1;
}

/* A branch already carried by a live hypothesis (within 10 merge_rad)? */
static int carried(const fsw_state_t *s, const fsw_config_t *c, double a, double b)
{
    int i, found = 0;
    for (i = 0; i < FSW_NH; i++)
        if (s->halive[i] && fabs(fsw_wrap_pi(s->hx[i][0] - a)) < 10 * c->merge_rad
            && fabs(fsw_wrap_pi(s->hx[i][1] - b)) < 10 * c->merge_rad)
            found = 1;
    return found;
}

/* Start hypotheses from one sample pair in the free slots; scores restart at 0 (step._seed). */
static void seed(fsw_state_t *s, const fsw_config_t *c, const derived_t *d,
                 const double b_sc[3], const double b_tet[3])
{
    double br[2][2];
    int i, j, n_alive = 0;
    if (c->estimator == FSW_ESTIMATOR_PAPER) {
        memset(s->hx[0], 0, sizeof(s->hx[0]));
        memset(s->hY[0], 0, sizeof(s->hY[0]));
        for (i = 0; i < 4; i++)
            s->hY[0][i][i] = c->p0_inv;
        s->halive[0] = 1;
        s->hfresh[0] = 1;
        s->hupdates[0] = 0;
        s->hscore[0] = 0.0;
        s->best = 0;
        s->phase = FSW_PHASE_LOCKED;
        return;
    }
    fsw_acq_branches(b_sc, b_tet, fsw_acq_half_separation_min(b_sc, d->r_sc_t2, d->r_tet_t2),
                     br);
    for (i = 0; i < FSW_NH; i++)
        s->hscore[i] = 0.0;
    for (j = 0; j < 2; j++) {
        if (!fsw_acq_plausible_seed(br[j][0], br[j][1]) || carried(s, c, br[j][0], br[j][1]))
            continue;
        for (i = 0; i < FSW_NH; i++)
            if (!s->halive[i]) {
                fsw_acq_seed_prior(s->hx[i], s->hY[i], br[j][0], br[j][1], c->angle_prior_rad,
                                   d->rate_prior_rad_s);
                s->halive[i] = 1;
                s->hfresh[i] = 1;
                s->hupdates[i] = 0;
                break;
            }
    }
    for (i = 0; i < FSW_NH; i++)
        if (s->halive[i]) {
            n_alive++;
            s->best = i;
        }
    s->phase = n_alive == 0 ? FSW_PHASE_EMPTY
        : n_alive == 1 ? FSW_PHASE_LOCKED : FSW_PHASE_ACQUIRING;
}

static void predict_all(fsw_state_t *s, const fsw_config_t *c, const derived_t *d,
                        double interval_s)
{
    double p[FSW_N_PARAMS];
    int i;
    memcpy(p, d->p, sizeof(p));
    p[FSW_P_IM] = s->i_mean_a;
    for (i = 0; i < FSW_NH; i++)
        if (s->halive[i])
            fsw_ekf_predict(s->hx[i], s->hY[i], p, s->b_hold_t, interval_s, c->step_s, d->q,
                            c->phi);
}

static int all_finite(const double *v, int n)
{
    int i;
    for (i = 0; i < n; i++)
        if (!isfinite(v[i]))
            return 0;
    return 1;
}

/* Update one hypothesis; returns its NIS, NaN when the update was not finite (then the
 * hypothesis is dropped). */
static double update_one(fsw_state_t *s, const fsw_config_t *c, const derived_t *d, int i,
                         int competing, const double b_sc[3], const double b_tet[3],
                         double innov[3])
{
    double x[4], Y[4][4], nis, ld = 0.0;
    int scored = competing && !s->hfresh[i];
    memcpy(x, s->hx[i], sizeof(x));
    memcpy(Y, s->hY[i], sizeof(Y));
    if (scored)
        ld = fsw_acq_log_det_s(x, Y, b_sc, d->r_sc_t2, d->r_tet_t2);
    nis = fsw_ekf_update(x, Y, b_tet, b_sc, d->r_sc_t2, d->r_tet_t2, c->update_iterations,
                         innov);
    if (!(all_finite(x, 4) && all_finite(&Y[0][0], 16) && isfinite(ld))) {
        s->halive[i] = 0;                        /* a non-finite update: this one is gone */
        return NAN;
    }
    memcpy(s->hx[i], x, sizeof(x));
    memcpy(s->hY[i], Y, sizeof(Y));
    s->hupdates[i] += 1;
    if (scored)
        s->hscore[i] += nis + ld;
    s->hfresh[i] = 0;
    return nis;
}

/* Drop the hypotheses the best one beats by prune_gate or that merged with it. */
static void prune(fsw_state_t *s, const fsw_config_t *c, int best)
{
    int i;
    for (i = 0; i < FSW_NH; i++)
        if (s->halive[i] && i != best) {
            double da = fabs(fsw_wrap_pi(s->hx[i][0] - s->hx[best][0]));
            double db = fabs(fsw_wrap_pi(s->hx[i][1] - s->hx[best][1]));
            double dist = db > da ? db : da;
            if (s->hscore[i] - s->hscore[best] > c->prune_gate || dist < c->merge_rad)
                s->halive[i] = 0;
        }
}

/* Update every live hypothesis, score, prune, select; NIS health (step._update_all). */
static void update_all(fsw_state_t *s, const fsw_config_t *c, const derived_t *d,
                       const double b_sc[3], const double b_tet[3])
{
    double nis_h[FSW_NH], innov_h[FSW_NH][3];
    int competing = c->estimator == FSW_ESTIMATOR_ROBUST && s->phase == FSW_PHASE_ACQUIRING;
    int i, best = -1, n_alive = 0;
    for (i = 0; i < FSW_NH; i++) {
        nis_h[i] = NAN;
        innov_h[i][0] = innov_h[i][1] = innov_h[i][2] = 0.0;
        if (s->halive[i])
            nis_h[i] = update_one(s, c, d, i, competing, b_sc, b_tet, innov_h[i]);
    }
    for (i = 0; i < FSW_NH; i++)
        if (s->halive[i] && (best < 0 || s->hscore[i] < s->hscore[best]))
            best = i;
    if (best < 0) {
        reinitialise(s);
        return;
    }
    prune(s, c, best);
    for (i = 0; i < FSW_NH; i++)
        n_alive += s->halive[i] != 0;
    s->phase = n_alive == 1 ? FSW_PHASE_LOCKED : FSW_PHASE_ACQUIRING;
    s->best = best;
    s->out.nis = nis_h[best];
    for (i = 0; i < 3; i++)
        s->out.innovation_nt[i] = innov_h[best][i] / FSW_NT;
    s->out.updated = 1;
    s->high_nis = s->out.nis > c->nis_bound ? s->high_nis + 1 : 0;
    s->diverged = s->high_nis >= c->diverge_cycles;
    if (s->high_nis >= c->reset_cycles) {
        reinitialise(s);
    } else if (c->estimator == FSW_ESTIMATOR_ROBUST && s->high_nis == c->diverge_cycles
               && s->phase == FSW_PHASE_LOCKED) {
        s->branch_checks += 1;                   /* NIS-gated branch check */
        seed(s, c, d, b_sc, b_tet);
    }
}

/* The estimate and its 1-sigma (step._decide, first part). */
static void estimate(fsw_state_t *s, const derived_t *d)
{
    fsw_outputs_t *o = &s->out;
    double P[4][4], va, vr;
    if (s->phase == FSW_PHASE_EMPTY) {
        memset(o->x_hat, 0, sizeof(o->x_hat));   /* the paper's x0; never reported valid */
        o->angle_sigma_rad = INFINITY;
        o->rate_sigma_rad_s = INFINITY;
        o->v_tilde_sigma = INFINITY;
        return;
    }
    memcpy(o->x_hat, s->hx[s->best], sizeof(o->x_hat));
    fsw_inv_spd(4, s->hY[s->best], P);
    va = P[1][1] > P[0][0] ? P[1][1] : P[0][0];  /* Python max(P00, P11) */
    vr = P[3][3] > P[2][2] ? P[3][3] : P[2][2];
    o->angle_sigma_rad = va >= 0 ? sqrt(va) : INFINITY;   /* NaN (not SPD) -> inf */
    o->rate_sigma_rad_s = vr >= 0 ? sqrt(vr) : INFINITY;
    o->v_tilde_sigma = fsw_v_tilde_sigma(o->x_hat, (const double (*)[4])P,
                                         d->p[FSW_P_OMEGA0]);
}

/* Step 4: converged / healthy, Vtilde, ED power and the law (step._decide). */
static void decide(fsw_state_t *s, const fsw_config_t *c, const derived_t *d, int ground)
{
    fsw_outputs_t *o = &s->out;
    double p[FSW_N_PARAMS], f;
    int in_range, fault, health;
    estimate(s, d);
    memcpy(p, d->p, sizeof(p));
    p[FSW_P_IM] = s->i_mean_power_a;
    o->v_tilde = fsw_v_tilde(o->x_hat, p[FSW_P_OMEGA0]);
    o->ed_power_w = fsw_ed_power_w(o->x_hat, p, s->b_hold_t);
    in_range = fsw_acq_in_joint_range(fsw_wrap_pi(o->x_hat[0]), fsw_wrap_pi(o->x_hat[1]))
        && fabs(o->x_hat[2]) <= c->rate_valid_max_rad_s
        && fabs(o->x_hat[3]) <= c->rate_valid_max_rad_s && o->v_tilde <= c->v_tilde_valid_max;
    /* hysteresis: a converged estimate stays so within converged_exit_factor x the bounds */
    f = o->converged ? c->converged_exit_factor : 1.0;
    o->converged = s->phase == FSW_PHASE_LOCKED && s->hupdates[s->best] >= c->warmup_cycles
        && !s->diverged && in_range && o->angle_sigma_rad <= f * c->angle_sigma_max_rad
        && o->rate_sigma_rad_s <= f * c->rate_sigma_max_rad_s
        && o->v_tilde_sigma <= f * c->v_tilde_sigma_max;
    o->tam_sc_missing = s->sc_silent >= c->silent_cycles;
    o->tam_tet_missing = s->tet_silent >= c->silent_cycles;
    fault = s->diverged || o->tam_sc_missing || o->tam_tet_missing;
    o->healthy = o->converged && !fault;
    health = fault ? FSW_HEALTH_FAULT : o->converged ? FSW_HEALTH_OK : FSW_HEALTH_ACQUIRING;
    o->closed = fsw_law(c->mode, o->v_tilde, o->ed_power_w, health, c->v_tilde_threshold,
                        c->power_threshold_w, c->safe_closed, ground, &o->reason);
    o->diverged = s->diverged;
    o->resets = s->resets;
}

/* Step 1: the clock and the time update. */
static void advance(fsw_state_t *s, const fsw_config_t *c, const derived_t *d, double t_s)
{
    if (s->has_prev) {
        double dt = t_s - s->t_prev;
        if (!(dt > 0.0))                         /* backwards, repeated or NaN */
            s->time_faults += 1;
        else if (dt > c->max_gap_s)
            reinitialise(s);
        else
            predict_all(s, c, d, dt);
    }
    if (isfinite(t_s) && (!s->has_prev || t_s > s->t_prev)) {
        s->t_prev = t_s;
        s->has_prev = 1;
    }
}

static int tam_ok(int present, int status, const double v[3])
{
    return present && status == FSW_TAM_VALID && all_finite(v, 3);
}

void fsw_cycle(fsw_state_t *s, const fsw_config_t *c, const fsw_inputs_t *in,
               fsw_outputs_t *out)
{
    derived_t d;
    double b_sc[3], b_tet[3];
    int sc_ok = tam_ok(in->tam_sc_present, in->tam_sc_status, in->tam_sc_nt);
    int tet_ok = tam_ok(in->tam_tet_present, in->tam_tet_status, in->tam_tet_nt);
    int i;
    derive(c, &d);
    s->cycles += 1;
    advance(s, c, &d, in->t_s);
    s->sc_silent = sc_ok ? 0 : s->sc_silent + 1;
    s->tet_silent = tet_ok ? 0 : s->tet_silent + 1;
    s->out.updated = 0;
    s->out.nis = NAN;
    for (i = 0; i < 3; i++) {
        b_sc[i] = in->tam_sc_nt[i] * FSW_NT;
        b_tet[i] = in->tam_tet_nt[i] * FSW_NT;
    }
    if (sc_ok && tet_ok) {
        if (s->phase == FSW_PHASE_EMPTY)
            seed(s, c, &d, b_sc, b_tet);
        if (s->phase != FSW_PHASE_EMPTY)
            update_all(s, c, &d, b_sc, b_tet);
    }
    if (sc_ok)
        memcpy(s->b_hold_t, b_sc, sizeof(b_sc));
    if (in->current_present && isfinite(in->current_ma)) {
        double i_ma = in->current_ma * 1e-3;
        s->i_mean_a = (0.0 > i_ma ? 0.0 : i_ma) * c->im_over_icathode;   /* max(i, 0.0) */
        if (s->i_mean_a > 1e-6)
            s->i_mean_power_a = s->i_mean_a;
    }
    decide(s, c, &d, in->ground_code);
    *out = s->out;
}
