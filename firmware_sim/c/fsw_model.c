/*
 * fsw_model.c -- the flight dynamics model of the tether libration (paper Sec. V, Eqs. 16-18'',
 * 28-32): a port of firmware_sim/model.py, operation for operation (same order of floating
 * point operations, so that the C and Python estimates agree to rounding).
 *
 * State x = (alpha, beta, alpha_dot, beta_dot) (rad, rad/s) in the orbital frame of a circular
 * orbit of rate w0; parameters p = (w0, J, d_ED, L, I_m) (FSW_P_*); field in orbital axes (T).
 * The derivation of the equations is in model.py's module docstring.
 */
#include <math.h>

#include "fsw_internal.h"

/* Angle wrapped to [-pi, pi): Python's (a + pi) % (2 pi) - pi (the sign of the divisor). */
double fsw_wrap_pi(double a)
{
    const double two_pi = 2.0 * FSW_PI;
    double m = fmod(a + FSW_PI, two_pi);
    if (m != 0.0) {
        if (m < 0.0)
            m += two_pi;
    } else {
        m = 0.0;
    }
    return m - FSW_PI;
}

/* x_dot = f(x): Eq. 31 with the corrected cos^2(alpha) out-of-plane term, ED terms derived
 * in model.py (Q_alpha / (J cb^2) = -k_ed (b.k)/cb, Q_beta / J = -k_ed (b.j)). */
void fsw_model_f(const double x[4], const double p[5], const double b_orb_t[3], double xdot[4])
{
    double w0 = p[FSW_P_OMEGA0];
    double k_ed = p[FSW_P_DED] * p[FSW_P_L] * p[FSW_P_IM] / p[FSW_P_J];
    double sa = sin(x[0]), ca = cos(x[0]);
    double sb = sin(x[1]), cb = cos(x[1]);
    double tb = sb / cb;
    double br = b_orb_t[0], bt = b_orb_t[1], bh = b_orb_t[2];
    double ad = x[2], bd = x[3];
    double w = ad + w0;
    xdot[0] = ad;
    xdot[1] = bd;
    xdot[2] = 2.0 * w * bd * tb - 3.0 * w0 * w0 * sa * ca - k_ed * ((br * ca + bt * sa) * tb + bh);
    xdot[3] = -(w * w + 3.0 * w0 * w0 * ca * ca) * sb * cb + k_ed * (br * sa - bt * ca);
}

/* Analytic Jacobian F = df/dx of fsw_model_f. */
void fsw_model_jacobian(const double x[4], const double p[5], const double b_orb_t[3],
                        double F[4][4])
{
    double w0 = p[FSW_P_OMEGA0];
    double k_ed = p[FSW_P_DED] * p[FSW_P_L] * p[FSW_P_IM] / p[FSW_P_J];
    double sa = sin(x[0]), ca = cos(x[0]);
    double sb = sin(x[1]), cb = cos(x[1]);
    double tb = sb / cb;
    double sec2 = 1.0 / (cb * cb);
    double br = b_orb_t[0], bt = b_orb_t[1], bh = b_orb_t[2];
    double bd = x[3];
    double w = x[2] + w0;
    int i, j;
    (void)bh;
    for (i = 0; i < 4; i++)
        for (j = 0; j < 4; j++)
            F[i][j] = 0.0;
    F[0][2] = 1.0;
    F[1][3] = 1.0;
    F[2][0] = -3.0 * w0 * w0 * (ca * ca - sa * sa) - k_ed * (bt * ca - br * sa) * tb;
    F[2][1] = 2.0 * w * bd * sec2 - k_ed * (br * ca + bt * sa) * sec2;
    F[2][2] = 2.0 * bd * tb;
    F[2][3] = 2.0 * w * tb;
    F[3][0] = 6.0 * w0 * w0 * sa * ca * sb * cb + k_ed * (br * ca + bt * sa);
    F[3][1] = -(w * w + 3.0 * w0 * w0 * ca * ca) * (cb * cb - sb * sb);
    F[3][2] = -2.0 * w * sb * cb;
}

/* Eq. 18'' CORRECTED (alpha_dot^2 cos^2 beta): 0 at the local vertical. */
double fsw_v_tilde(const double x[4], double omega0_rad_s)
{
    double sa = sin(x[0]), ca = cos(x[0]);
    double sb = sin(x[1]), cb = cos(x[1]);
    double w2 = omega0_rad_s * omega0_rad_s;
    return ((x[3] * x[3] + x[2] * x[2] * cb * cb) / w2
            + 3.0 * sa * sa + 3.0 * ca * ca * sb * sb + sb * sb);
}

/* 1-sigma of Vtilde: sqrt(g^T P g) + the mean bias (P_33 cb^2 + P_44) / w0^2 of the squared
 * rates (model.v_tilde_sigma); inf when P is not a covariance. */
double fsw_v_tilde_sigma(const double x[4], const double P[4][4], double omega0_rad_s)
{
    double sa = sin(x[0]), ca = cos(x[0]);
    double sb = sin(x[1]), cb = cos(x[1]);
    double w2 = omega0_rad_s * omega0_rad_s;
    double g[4], v = 0.0;
    int i, j;
    g[0] = 6.0 * sa * ca * cb * cb;
    g[1] = 2.0 * sb * cb * (3.0 * ca * ca + 1.0 - x[2] * x[2] / w2);
    g[2] = 2.0 * x[2] * cb * cb / w2;
    g[3] = 2.0 * x[3] / w2;
    for (i = 0; i < 4; i++)
        for (j = 0; j < 4; j++)
            v += g[i] * P[i][j] * g[j];
    if (!(v >= 0.0))
        return INFINITY;
    return sqrt(v) + (P[2][2] * cb * cb + P[3][3]) / w2;
}

/* Mechanical power of the ED torque M_ED . omega_rel (W) with I_m = p[FSW_P_IM] (Eq. 30);
 * positive: the current pumps energy into the libration (Sec. V). */
double fsw_ed_power_w(const double x[4], const double p[5], const double b_orb_t[3])
{
    double sa = sin(x[0]), ca = cos(x[0]);
    double sb = sin(x[1]), cb = cos(x[1]);
    double br = b_orb_t[0], bt = b_orb_t[1], bh = b_orb_t[2];
    double b_dot_k = br * ca * sb + bt * sa * sb + bh * cb;
    double b_dot_j = -br * sa + bt * ca;
    double c = p[FSW_P_DED] * p[FSW_P_IM] * p[FSW_P_L];
    return -c * (cb * b_dot_k * x[2] + b_dot_j * x[3]);
}

/* The angular accelerations of f from the sines and cosines (model._f4). */
static void f4(double sa, double ca, double sb, double cb, double ad, double bd,
               const double *k, double *add, double *bdd)
{
    double w0 = k[0], k_ed = k[1], br = k[2], bt = k[3], bh = k[4];
    double tb = sb / cb;
    double w = ad + w0;
    *add = 2.0 * w * bd * tb - 3.0 * w0 * w0 * sa * ca - k_ed * ((br * ca + bt * sa) * tb + bh);
    *bdd = -(w * w + 3.0 * w0 * w0 * ca * ca) * sb * cb + k_ed * (br * sa - bt * ca);
}

/* sin, cos of (x + d) from s, c by angle addition; the Taylor series of sin d, cos d to 5th
 * / 6th order for |d| < 1e-2 (exact to rounding there), the library otherwise (model._shift). */
static void shift(double s, double c, double d, double *s_out, double *c_out)
{
    double sd, cd;
    if (fabs(d) < 1e-2) {
        double d2 = d * d;
        sd = d * (1.0 - d2 / 6.0 * (1.0 - d2 / 20.0 * (1.0 - d2 / 42.0)));
        cd = 1.0 - d2 / 2.0 * (1.0 - d2 / 12.0 * (1.0 - d2 / 30.0));
    } else {
        sd = sin(d);
        cd = cos(d);
    }
    *s_out = s * cd + c * sd;
    *c_out = c * cd - s * sd;
}

/* One RK4 stage from the step's start (sines and cosines s[], rates ad, bd): the slopes kin
 * (alpha', beta', alpha'', beta'') of the previous stage taken over h give this stage's
 * slopes kout (model.rk4_propagate). */
static void rk4_stage(const double s[4], double ad, double bd, const double *k, double h,
                      const double kin[4], double kout[4])
{
    double sa, ca, sb, cb;
    shift(s[0], s[1], h * kin[0], &sa, &ca);
    shift(s[2], s[3], h * kin[1], &sb, &cb);
    kout[0] = ad + h * kin[2];
    kout[1] = bd + h * kin[3];
    f4(sa, ca, sb, cb, kout[0], kout[1], k, &kout[2], &kout[3]);
}

/* n_steps classical RK4 steps of dt_s (paper: 0.005 s) with field and current held
 * (Eq. 32); sin/cos once per step, the stages by angle addition (model.rk4_propagate). */
void fsw_rk4_propagate(const double x[4], const double p[5], const double b_orb_t[3],
                       double dt_s, long n_steps, double out[4])
{
    double k[5];
    double a = x[0], b = x[1], ad = x[2], bd = x[3];
    double h = dt_s, hh = 0.5 * dt_s;
    long n;
    k[0] = p[FSW_P_OMEGA0];
    k[1] = p[FSW_P_DED] * p[FSW_P_L] * p[FSW_P_IM] / p[FSW_P_J];
    k[2] = b_orb_t[0];
    k[3] = b_orb_t[1];
    k[4] = b_orb_t[2];
    for (n = 0; n < n_steps; n++) {
        double s[4] = {sin(a), cos(a), sin(b), cos(b)};
        double k1[4] = {ad, bd, 0.0, 0.0}, k2[4], k3[4], k4[4];
        f4(s[0], s[1], s[2], s[3], ad, bd, k, &k1[2], &k1[3]);
        rk4_stage(s, ad, bd, k, hh, k1, k2);
        rk4_stage(s, ad, bd, k, hh, k2, k3);
        rk4_stage(s, ad, bd, k, h, k3, k4);
        a += h / 6.0 * (k1[0] + 2.0 * k2[0] + 2.0 * k3[0] + k4[0]);
        b += h / 6.0 * (k1[1] + 2.0 * k2[1] + 2.0 * k3[1] + k4[1]);
        ad += h / 6.0 * (k1[2] + 2.0 * k2[2] + 2.0 * k3[2] + k4[2]);
        bd += h / 6.0 * (k1[3] + 2.0 * k2[3] + 2.0 * k3[3] + k4[3]);
    }
    out[0] = a;
    out[1] = b;
    out[2] = ad;
    out[3] = bd;
}
