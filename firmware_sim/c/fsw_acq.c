/*
 * fsw_acq.c -- the cold-start acquisition (docs/estimator.md, "Cold start"): a port of
 * firmware_sim/acquisition.py.
 *
 * One sample of the two TAMs (Eq. 19, b_tet = R^TS(alpha, beta) b_sat) fixes the two angles
 * up to two branches: with Eq. 20's middle row j = (-sa, ca, 0), b_tet[1] = rho cos(alpha +
 * phi), rho = |(b_r, b_theta)|, phi = atan2(b_r, b_theta), so alpha = -phi +- acos(b_tet[1] /
 * rho), and beta follows from the other two rows.  The in-range branches below the tumbling
 * energy each start a hypothesis (fsw_step.c), scored by -2 log L = NIS + log det S.
 */
#include <math.h>

#include "fsw_internal.h"

#define HALF_PI (0.5 * FSW_PI)

/* The two (alpha, beta) solutions of Eqs. 19-20 for one vector pair (acquisition.branches);
 * half_min_rad spreads a pair near the meeting point to the noise-limited separation. */
void fsw_acq_branches(const double b_sat[3], const double b_tet[3], double half_min_rad,
                      double out[2][2])
{
    double br = b_sat[0], bt = b_sat[1], bh = b_sat[2];
    double rho = hypot(br, bt), phi, c, half;
    int i;
    out[0][0] = out[0][1] = out[1][0] = out[1][1] = NAN;
    if (!(rho > 0.0))
        return;
    phi = atan2(br, bt);
    c = b_tet[1] / rho;
    c = (c > -1.0) ? c : -1.0;                   /* Python max(-1.0, c) */
    c = (c < 1.0) ? c : 1.0;                     /* Python min(1.0, c) */
    half = acos(c);
    if (half < half_min_rad)                     /* near the meeting point at alpha = -phi */
        half = half_min_rad;
    else if (FSW_PI - half < half_min_rad)       /* ... or at alpha = -phi + pi */
        half = FSW_PI - half_min_rad;
    for (i = 0; i < 2; i++) {
        double a = fsw_wrap_pi(-phi + (i == 0 ? half : -half));
        double u = cos(a) * br + sin(a) * bt;
        /* (b_tet[0], b_tet[2]) = (cb u - sb bh, sb u + cb bh): the rows tau and k of Eq. 20 */
        out[i][0] = a;
        out[i][1] = atan2(b_tet[2] * u - b_tet[0] * bh, b_tet[0] * u + b_tet[2] * bh);
    }
}

/* |alpha|, |beta| < 90 deg: the upward tether as the two-axis joint can hold it. */
int fsw_acq_in_joint_range(double alpha, double beta)
{
    return fabs(alpha) < HALF_PI && fabs(beta) < HALF_PI;
}

/* In the joint's range and the potential part of Vtilde (Eq. 18'', zero rates) below 3. */
int fsw_acq_plausible_seed(double alpha, double beta)
{
    double sa, ca, sb;
    if (!fsw_acq_in_joint_range(alpha, beta))
        return 0;
    sa = sin(alpha);
    ca = cos(alpha);
    sb = sin(beta);
    return 3.0 * sa * sa + 3.0 * ca * ca * sb * sb + sb * sb < 3.0;
}

/* sqrt(2 sigma_c): how far the TAM noise can move a branch from the meeting point. */
double fsw_acq_half_separation_min(const double b_sat[3], const double r_sc_t2[3],
                                   const double r_tet_t2[3])
{
    double rho = hypot(b_sat[0], b_sat[1]), sigma_c;
    if (!(rho > 0.0))
        return 0.0;
    sigma_c = sqrt(r_tet_t2[1] + 0.5 * (r_sc_t2[0] + r_sc_t2[1])) / rho;
    return sqrt(2.0 * sigma_c);
}

/* One hypothesis at (alpha, beta, 0, 0) with the diagonal prior information. */
void fsw_acq_seed_prior(double x[4], double Y[4][4], double alpha, double beta,
                        double angle_prior_rad, double rate_prior_rad_s)
{
    int i, j;
    for (i = 0; i < 4; i++) {
        x[i] = 0.0;
        for (j = 0; j < 4; j++)
            Y[i][j] = 0.0;
    }
    x[0] = alpha;
    x[1] = beta;
    Y[0][0] = 1.0 / (angle_prior_rad * angle_prior_rad);
    Y[1][1] = 1.0 / (angle_prior_rad * angle_prior_rad);
    Y[2][2] = 1.0 / (rate_prior_rad_s * rate_prior_rad_s);
    Y[3][3] = 1.0 / (rate_prior_rad_s * rate_prior_rad_s);
}

/* log det S, S = H P- H^T + R_k at the prediction (the likelihood's normalising term);
 * NaN if S is not positive definite (acquisition.log_det_s). */
double fsw_acq_log_det_s(const double x[4], const double Y[4][4], const double b_sat_t[3],
                         const double r_sc_t2[3], const double r_tet_t2[3])
{
    double H[4][4], P[4][4], S[4][4], Ssym[4][4] = {{0.0}}, L[4][4];
    int i, j, k, m;
    fsw_jacobian_h(x, b_sat_t, H);
    fsw_inv_spd(4, Y, P);
    fsw_effective_noise_cov(x, r_sc_t2, r_tet_t2, S);
    for (i = 0; i < 3; i++)
        for (j = 0; j < 3; j++) {
            double s = 0.0;
            for (k = 0; k < 2; k++)              /* the rate columns of H are zero */
                for (m = 0; m < 2; m++)
                    s += H[i][k] * P[k][m] * H[j][m];
            S[i][j] += s;
        }
    for (i = 0; i < 3; i++)
        for (j = 0; j < 3; j++)
            Ssym[i][j] = 0.5 * (S[i][j] + S[j][i]);
    fsw_cholesky(3, Ssym, L);
    return 2.0 * (log(L[0][0]) + log(L[1][1]) + log(L[2][2]));
}
