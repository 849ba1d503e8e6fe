/*
 * fsw_config.c -- the configuration of the C flight software: the fields, defaults and
 * checks of firmware_sim/config.py FSWConfig (Sec. II's optimized configuration, Sec. V's
 * EKF and law), set one "key = value" at a time as the [fsw] TOML table or a flag gives it.
 */
#include <ctype.h>
#include <math.h>
#include <stddef.h>
#include <stdlib.h>
#include <string.h>

#include "fsw_internal.h"

#define MU_EARTH_M3_S2 3.986004418e14
#define R_EARTH_M 6378137.0

/* J about the centre of mass and d_ED = C_ED - C_M of the paper's tether system (config.py
 * dumbbell_defaults: copper on [0, L], Kevlar above it, ballast at the top, C_ED = 5/14 L,
 * Eq. 10); the same operations in the same order, ** as pow. */
static void dumbbell_defaults(double *j_kg_m2, double *d_ed_m)
{
    const double m_s = 25.0, m_b = 3.5, m_cu = 5.0, l_cu = 1000.0, m_kev = 0.56, l_kev = 1400.0;
    double l_top = l_cu + l_kev;
    double m_tot = m_s + m_b + m_cu + m_kev;
    double first = m_cu * l_cu / 2 + m_kev * (l_cu + l_top) / 2 + m_b * l_top;
    double second = (m_cu * pow(l_cu, 2.0) / 3
                     + m_kev * (pow(l_top, 3.0) - pow(l_cu, 3.0)) / (3 * l_kev)
                     + m_b * pow(l_top, 2.0));
    double c_m = first / m_tot;
    *j_kg_m2 = second - m_tot * pow(c_m, 2.0);
    *d_ed_m = 5.0 / 14.0 * l_cu - c_m;
}

double fsw_omega0_rad_s(const fsw_config_t *c)
{
    if (c->omega0_rad_s > 0)
        return c->omega0_rad_s;
    return sqrt(MU_EARTH_M3_S2 / pow(R_EARTH_M + c->orbit_alt_m, 3.0));
}

double fsw_rate_prior_rad_s(const fsw_config_t *c)
{
    return c->rate_prior_over_omega0 * fsw_omega0_rad_s(c);
}

/* ---- the fields: name, kind, offset and default -------------------------------------- */
enum kind { K_POS, K_REAL, K_INT, K_BOOL, K_MODE, K_PHI, K_EST, K_NVM };
struct field { const char *name; enum kind kind; size_t off; double dflt; };

/* FSWConfig's fields in its order, with its defaults (an int field's default is a whole
 * number; inertia_kg_m2 and d_ed_m are dumbbell_defaults()'s, set after the table). */
#define F(name, kind, dflt) { #name, kind, offsetof(fsw_config_t, name), dflt }
static const struct field FIELDS[] = {
    F(orbit_alt_m, K_REAL, 650e3), F(omega0_rad_s, K_REAL, 0.0),
    F(inertia_kg_m2, K_POS, 0.0), F(d_ed_m, K_REAL, 0.0),
    F(conductive_length_m, K_POS, 1000.0), F(im_over_icathode, K_REAL, 0.6),
    F(current_ref_a, K_REAL, 0.1), F(sigma_tam_sc_nt, K_POS, 50.0),
    F(sigma_tam_tet_nt, K_POS, 50.0), F(q, K_POS, 1e-12), F(p0_inv, K_POS, 1e-8),
    F(step_s, K_POS, 0.005), F(phi, K_PHI, FSW_PHI_PAPER), F(update_iterations, K_INT, 1),
    F(estimator, K_EST, FSW_ESTIMATOR_ROBUST), F(angle_prior_rad, K_POS, 0.3),
    F(rate_prior_over_omega0, K_POS, 1.7320508075688772), F(prune_gate, K_POS, 25.0),
    F(merge_rad, K_POS, 1e-3), F(nis_bound, K_POS, 16.27), F(diverge_cycles, K_INT, 5),
    F(reset_cycles, K_INT, 10), F(silent_cycles, K_INT, 3), F(warmup_cycles, K_INT, 10),
    F(angle_sigma_max_rad, K_POS, 2.618e-3), F(rate_sigma_max_rad_s, K_POS, 8.727e-5),
    F(v_tilde_sigma_max, K_POS, 0.03), F(converged_exit_factor, K_POS, 1.5),
    F(rate_valid_max_rad_s, K_POS, 0.08), F(v_tilde_valid_max, K_POS, 13.0),
    F(max_gap_s, K_POS, 600.0), F(warm_max_age_s, K_POS, 600.0),
    F(warm_accel_sigma_rad_s2, K_POS, 1e-8), F(warm_nis_updates, K_INT, 5),
    F(warm_nis_sum_bound, K_REAL, 0.0), F(mode, K_MODE, FSW_MODE_ACTIVE),
    F(v_tilde_threshold, K_REAL, 0.1), F(power_threshold_w, K_REAL, 0.0),
    F(safe_closed, K_BOOL, 1),
    { "nvm_file", K_NVM, 0, 0.0 },
};
#undef F
#define N_FIELDS (sizeof(FIELDS) / sizeof(FIELDS[0]))

static int is_real(enum kind kind)
{
    return kind == K_POS || kind == K_REAL;
}

void fsw_config_default(fsw_config_t *c)
{
    size_t i;
    memset(c, 0, sizeof(*c));
    for (i = 0; i < N_FIELDS; i++) {
        char *p = (char *)c + FIELDS[i].off;
        if (is_real(FIELDS[i].kind))
            *(double *)p = FIELDS[i].dflt;
        else if (FIELDS[i].kind != K_NVM)
            *(int *)p = (int)FIELDS[i].dflt;
    }
    dumbbell_defaults(&c->inertia_kg_m2, &c->d_ed_m);
}

/* The value's text without surrounding blanks and one pair of TOML quotes, in buf. */
static int unquote(const char *value, char *buf, size_t size)
{
    size_t n;
    while (isspace((unsigned char)*value))
        value++;
    n = strlen(value);
    while (n > 0 && isspace((unsigned char)value[n - 1]))
        n--;
    if (n >= 2 && (value[0] == '"' || value[0] == '\'') && value[n - 1] == value[0]) {
        value++;
        n -= 2;
    }
    if (n >= size)
        return -1;
    memcpy(buf, value, n);
    buf[n] = '\0';
    return 0;
}

static int parse_real(const char *s, double *out)
{
    char *end;
    if (*s == '\0')
        return -1;
    *out = strtod(s, &end);
    return *end == '\0' ? 0 : -1;
}

static int lower_in(const char *s, const char *const *words)
{
    char low[16];
    size_t i, n = strlen(s);
    if (n >= sizeof(low))
        return 0;
    for (i = 0; i <= n; i++)
        low[i] = (char)tolower((unsigned char)s[i]);
    for (; *words; words++)
        if (strcmp(low, *words) == 0)
            return 1;
    return 0;
}

/* config._coerce for bool: these words, case-insensitive. */
static int parse_bool(const char *s, int *out)
{
    static const char *const yes[] = {"1", "true", "yes", "on", "closed", NULL};
    static const char *const no[] = {"0", "false", "no", "off", "open", NULL};
    if (lower_in(s, yes))
        *out = 1;
    else if (lower_in(s, no))
        *out = 0;
    else
        return -1;
    return 0;
}

/* One name of a list; its index. */
static int parse_name(const char *s, const char *const *names, int *out)
{
    int i;
    for (i = 0; names[i]; i++)
        if (strcmp(s, names[i]) == 0) {
            *out = i;
            return 0;
        }
    return -1;
}

static int set_field(fsw_config_t *c, const struct field *f, const char *s)
{
    static const char *const modes[] = {"passive", "active", "open", NULL};
    static const char *const phis[] = {"paper", "substep", NULL};
    static const char *const ests[] = {"paper", "robust", NULL};   /* FSW_ESTIMATOR_* */
    char *p = (char *)c + f->off;
    double v;
    int k;
    switch (f->kind) {
    case K_POS:
    case K_REAL:
        if (parse_real(s, &v))
            return FSW_CFG_BAD_VALUE;
        *(double *)p = v;
        return FSW_CFG_OK;
    case K_INT:        /* an integer, or a number with an integral value (TOML 5.0) */
        if (parse_real(s, &v) || !(fabs(v) < 2e9) || v != floor(v))
            return FSW_CFG_BAD_VALUE;
        *(int *)p = (int)v;
        return FSW_CFG_OK;
    case K_BOOL:
        if (parse_bool(s, &k))
            return FSW_CFG_BAD_VALUE;
        *(int *)p = k;
        return FSW_CFG_OK;
    case K_MODE:
    case K_PHI:
    case K_EST:
        if (parse_name(s, f->kind == K_MODE ? modes : f->kind == K_PHI ? phis : ests, &k))
            return FSW_CFG_BAD_VALUE;
        *(int *)p = k;
        return FSW_CFG_OK;
    case K_NVM:
        return s[0] == '\0' ? FSW_CFG_OK : FSW_CFG_UNSUPPORTED;
    }
    return FSW_CFG_BAD_VALUE;
}

int fsw_config_set(fsw_config_t *c, const char *key, const char *value)
{
    char buf[128];
    size_t i;
    if (!key || !value)
        return FSW_CFG_BAD_VALUE;
    for (i = 0; i < N_FIELDS; i++)
        if (strcmp(key, FIELDS[i].name) == 0) {
            if (unquote(value, buf, sizeof(buf)))
                return FSW_CFG_BAD_VALUE;
            return set_field(c, &FIELDS[i], buf);
        }
    return FSW_CFG_UNKNOWN_KEY;
}

/* ---- fsw_config_check: FSWConfig.validate ------------------------------------------ */
static int bad(const char **bad_key, const char *name)
{
    if (bad_key)
        *bad_key = name;
    return FSW_CFG_BAD_VALUE;
}

int fsw_config_check(const fsw_config_t *c, const char **bad_key)
{
    size_t i;
    for (i = 0; i < N_FIELDS; i++) {
        const struct field *f = &FIELDS[i];
        const char *p = (const char *)c + f->off;
        if (f->kind == K_POS && !(isfinite(*(const double *)p) && *(const double *)p > 0))
            return bad(bad_key, f->name);
        if (f->kind == K_INT && *(const int *)p < 1)
            return bad(bad_key, f->name);
        if (f->kind == K_REAL && isnan(*(const double *)p))
            return bad(bad_key, f->name);
    }
    if (c->mode < FSW_MODE_PASSIVE || c->mode > FSW_MODE_OPEN)
        return bad(bad_key, "mode");
    if (c->phi != FSW_PHI_PAPER && c->phi != FSW_PHI_SUBSTEP)
        return bad(bad_key, "phi");
    if (c->estimator != FSW_ESTIMATOR_PAPER && c->estimator != FSW_ESTIMATOR_ROBUST)
        return bad(bad_key, "estimator");
    if (c->converged_exit_factor < 1.0)
        return bad(bad_key, "converged_exit_factor");
    if (!(c->step_s > 0 && c->step_s <= 1.0))
        return bad(bad_key, "step_s");
    if (!(c->orbit_alt_m >= 100e3 && c->orbit_alt_m <= 5000e3) && c->omega0_rad_s <= 0)
        return bad(bad_key, "orbit_alt_m");
    if (!(isfinite(c->warm_nis_sum_bound) && c->warm_nis_sum_bound >= 0))
        return bad(bad_key, "warm_nis_sum_bound");
    if (bad_key)
        *bad_key = NULL;
    return FSW_CFG_OK;
}

unsigned long fsw_struct_size(int which)
{
    switch (which) {
    case 0: return sizeof(fsw_config_t);
    case 1: return sizeof(fsw_state_t);
    case 2: return sizeof(fsw_inputs_t);
    case 3: return sizeof(fsw_outputs_t);
    default: return 0;
    }
}
