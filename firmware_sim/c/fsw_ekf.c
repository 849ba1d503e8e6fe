/*
 * fsw_ekf.c -- the paper's information-form EKF of the tether libration (Sec. V, Eqs. 19-27,
 * 32-33): a port of firmware_sim/ekf.py, operation for operation.
 *
 * Measurement (Eqs. 19-26): z = b_tet (tether TAM, tether axes), h = R^TS(alpha, beta) b_sat
 * (Eq. 25, the spacecraft TAM in orbital axes); effective noise covariance
 * R_k = R_TAM,tet + R^TS R_TAM,sat R^TS^T (Eq. 27).  Information form: Y = P^-1,
 * Y+ = Y- + H^T R^-1 H, x+ = x- + (Y+)^-1 H^T R^-1 nu; time update
 * Y-_{k+1} = (Phi (Y+)^-1 Phi^T + Q)^-1 with Phi = I + F dt (Eq. 33) or the product over the
 * RK4 substeps.
 *
 * The small dense linear algebra is written out on double[4][4] (n <= 4 used); nothing is
 * allocated.
 */
#include <math.h>
#include <string.h>

#include "fsw_internal.h"

/* C = A B (A n x m, B m x q); a zero element of A is skipped, as ekf._mm does (it matters
 * only for inf / NaN).  C may alias A or B. */
void fsw_mm(int n, int m, int q, const double A[4][4], const double B[4][4], double C[4][4])
{
    double T[4][4] = {{0.0}};
    int i, j, k;
    for (i = 0; i < n; i++)
        for (k = 0; k < m; k++) {
            double a = A[i][k];
            if (a != 0.0)
                for (j = 0; j < q; j++)
                    T[i][j] += a * B[k][j];
        }
    memcpy(C, T, sizeof(T));
}

/* y = A v (A n x m), ekf._mv */
static void mv(int n, int m, const double A[4][4], const double v[4], double out[4])
{
    double t[4];
    int i, k;
    for (i = 0; i < n; i++) {
        double s = 0.0;
        for (k = 0; k < m; k++)
            s += A[i][k] * v[k];
        t[i] = s;
    }
    for (i = 0; i < n; i++)
        out[i] = t[i];
}

static void transpose(int n, int m, const double A[4][4], double At[4][4])
{
    int i, j;
    for (i = 0; i < n; i++)
        for (j = 0; j < m; j++)
            At[j][i] = A[i][j];
}

/* 0.5 (A + A^T) in place */
static void symmetrise(int n, double A[4][4])
{
    double T[4][4];
    int i, j;
    for (i = 0; i < n; i++)
        for (j = 0; j < n; j++)
            T[i][j] = 0.5 * (A[i][j] + A[j][i]);
    memcpy(A, T, sizeof(T));
}

/* Lower-triangular L with L L^T = A (A SPD; its lower triangle is read); all NaN if not. */
void fsw_cholesky(int n, const double A[4][4], double L[4][4])
{
    int i, j, k;
    memset(L, 0, 16 * sizeof(double));
    for (j = 0; j < n; j++) {
        double s = A[j][j];
        for (k = 0; k < j; k++)
            s -= L[j][k] * L[j][k];
        if (!(s > 0.0)) {
            for (i = 0; i < n; i++)
                for (k = 0; k < n; k++)
                    L[i][k] = NAN;
            return;
        }
        L[j][j] = sqrt(s);
        for (i = j + 1; i < n; i++) {
            double t = A[i][j];
            for (k = 0; k < j; k++)
                t -= L[i][k] * L[j][k];
            L[i][j] = t / L[j][j];
        }
    }
}

/* Solve L L^T x = b (ekf._chol_solve). */
void fsw_chol_solve(int n, const double L[4][4], const double b[4], double x[4])
{
    double y[4];
    int i, k;
    for (i = 0; i < n; i++) {
        double s = b[i];
        for (k = 0; k < i; k++)
            s -= L[i][k] * y[k];
        y[i] = s / L[i][i];
    }
    for (i = n - 1; i >= 0; i--) {
        double s = y[i];
        for (k = i + 1; k < n; k++)
            s -= L[k][i] * x[k];
        x[i] = s / L[i][i];
    }
}

/* Inverse of an SPD matrix by Cholesky, symmetrised (ekf.inv_spd); out may alias A. */
void fsw_inv_spd(int n, const double A[4][4], double out[4][4])
{
    double L[4][4], T[4][4] = {{0.0}}, e[4], col[4];
    int i, j;
    fsw_cholesky(n, A, L);
    for (j = 0; j < n; j++) {
        for (i = 0; i < n; i++)
            e[i] = 0.0;
        e[j] = 1.0;
        fsw_chol_solve(n, L, e, col);
        for (i = 0; i < n; i++)
            T[i][j] = col[i];
    }
    symmetrise(n, T);
    memcpy(out, T, sizeof(T));
}

int fsw_inv_spd4(const double A[4][4], double out[4][4])
{
    fsw_inv_spd(4, A, out);
    return isnan(out[0][0]) ? -1 : 0;
}

/* R^TS from spacecraft (orbital) axes to tether axes (Eq. 20), in the 3 x 3 corner. */
void fsw_rts(double alpha, double beta, double R[4][4])
{
    double sa = sin(alpha), ca = cos(alpha), sb = sin(beta), cb = cos(beta);
    memset(R, 0, 16 * sizeof(double));
    R[0][0] = ca * cb;
    R[0][1] = sa * cb;
    R[0][2] = -sb;
    R[1][0] = -sa;
    R[1][1] = ca;
    R[1][2] = 0.0;
    R[2][0] = ca * sb;
    R[2][1] = sa * sb;
    R[2][2] = cb;
}

/* h = R^TS b_sat (Eq. 25) */
static void h_meas(const double x[4], const double b_sat_t[3], double h[4])
{
    double R[4][4], b[4] = {b_sat_t[0], b_sat_t[1], b_sat_t[2], 0.0};
    fsw_rts(x[0], x[1], R);
    mv(3, 3, R, b, h);
}

/* H = dh/dx (3 x 4); the rate columns are zero (ekf.jacobian_h). */
void fsw_jacobian_h(const double x[4], const double b_sat_t[3], double H[4][4])
{
    double sa = sin(x[0]), ca = cos(x[0]), sb = sin(x[1]), cb = cos(x[1]);
    double dRa[4][4] = {{0.0}}, dRb[4][4] = {{0.0}}, ca_[4], cb_[4];
    double b[4] = {b_sat_t[0], b_sat_t[1], b_sat_t[2], 0.0};
    int i;
    dRa[0][0] = -sa * cb;
    dRa[0][1] = ca * cb;
    dRa[1][0] = -ca;
    dRa[1][1] = -sa;
    dRa[2][0] = -sa * sb;
    dRa[2][1] = ca * sb;
    dRb[0][0] = -ca * sb;
    dRb[0][1] = -sa * sb;
    dRb[0][2] = -cb;
    dRb[2][0] = ca * cb;
    dRb[2][1] = sa * cb;
    dRb[2][2] = -sb;
    mv(3, 3, dRa, b, ca_);
    mv(3, 3, dRb, b, cb_);
    memset(H, 0, 16 * sizeof(double));
    for (i = 0; i < 3; i++) {
        H[i][0] = ca_[i];
        H[i][1] = cb_[i];
    }
}

/* Eq. 27: R_k = R_TAM,tet + R^TS R_TAM,sat R^TS^T from the diagonal TAM variances (T^2). */
void fsw_effective_noise_cov(const double x[4], const double r_sc_t2[3],
                             const double r_tet_t2[3], double Rn[4][4])
{
    double R[4][4];
    int i, j, k;
    fsw_rts(x[0], x[1], R);
    memset(Rn, 0, 16 * sizeof(double));
    for (i = 0; i < 3; i++) {
        for (j = 0; j < 3; j++) {
            double s = 0.0;
            for (k = 0; k < 3; k++)
                s += R[i][k] * r_sc_t2[k] * R[j][k];
            Rn[i][j] = s;
        }
        Rn[i][i] += r_tet_t2[i];
    }
}

/* Time update over one sample interval (ekf.predict; Eqs. 32-33), in place on x and Y.
 * The RK4 step is shortened so that an integer number of steps spans the interval. */
void fsw_ekf_predict(double x[4], double Y[4][4], const double p[5], const double b_orb_t[3],
                     double interval_s, double step_s, const double q_diag[4], int phi)
{
    double Phi[4][4], F[4][4], PhiT[4][4], P[4][4], y[4];
    long n = (long)(interval_s / step_s + 0.5), k;
    double h;
    int i, j;
    if (n < 1)
        n = 1;
    h = interval_s / (double)n;
    if (phi == FSW_PHI_PAPER) {
        fsw_model_jacobian(x, p, b_orb_t, F);                     /* Eq. 33 */
        for (i = 0; i < 4; i++)
            for (j = 0; j < 4; j++)
                Phi[i][j] = (i == j ? 1.0 : 0.0) + F[i][j] * interval_s;
        fsw_rk4_propagate(x, p, b_orb_t, h, n, y);
    } else {
        for (i = 0; i < 4; i++)
            for (j = 0; j < 4; j++)
                Phi[i][j] = (i == j ? 1.0 : 0.0);
        memcpy(y, x, sizeof(y));
        for (k = 0; k < n; k++) {
            fsw_model_jacobian(y, p, b_orb_t, F);
            for (i = 0; i < 4; i++)
                for (j = 0; j < 4; j++)
                    F[i][j] = (i == j ? 1.0 : 0.0) + F[i][j] * h;
            fsw_mm(4, 4, 4, F, Phi, Phi);
            fsw_rk4_propagate(y, p, b_orb_t, h, 1, y);
        }
    }
    fsw_inv_spd(4, Y, P);
    fsw_mm(4, 4, 4, Phi, P, P);
    transpose(4, 4, Phi, PhiT);
    fsw_mm(4, 4, 4, P, PhiT, P);
    for (i = 0; i < 4; i++)
        P[i][i] += q_diag[i];
    symmetrise(4, P);
    fsw_inv_spd(4, P, Y);
    memcpy(x, y, sizeof(y));
}

/* The information-form update of ekf.update about H: Yu = Y + H^T R^-1 H (symmetrised) and
 * the step dx = Yu^-1 H^T R^-1 v of the residual v. */
static void info_step(const double H[4][4], const double Rinv[4][4], const double Y[4][4],
                      const double v[4], double Yu[4][4], double dx[4])
{
    double HT[4][4], HtRinv[4][4], L[4][4], g[4];
    int i, j;
    transpose(3, 4, H, HT);
    fsw_mm(4, 3, 3, HT, Rinv, HtRinv);
    fsw_mm(4, 3, 4, HtRinv, H, Yu);
    for (i = 0; i < 4; i++)
        for (j = 0; j < 4; j++)
            Yu[i][j] = Y[i][j] + Yu[i][j];
    symmetrise(4, Yu);
    mv(4, 3, HtRinv, v, g);
    fsw_cholesky(4, Yu, L);
    fsw_chol_solve(4, L, g, dx);
}

/* One Gauss-Newton relinearisation of the iterated EKF (ekf.update's loop): x_new from
 * x- (xm), Y-, the last iterate xi; Yu receives Y_i.  Returns max |step| of the angles. */
static double iterate(const double xm[4], const double Y[4][4], const double xi[4],
                      const double z_t[3], const double b_sat_t[3], const double Rinv[4][4],
                      double Yu[4][4], double x_new[4])
{
    double Hi[4][4], hx[4], d[4], Hd[4], r[4] = {0.0}, dx[4];
    double step = 0.0;
    int i, j;
    fsw_jacobian_h(xi, b_sat_t, Hi);
    h_meas(xi, b_sat_t, hx);
    for (i = 0; i < 4; i++)
        d[i] = xm[i] - xi[i];
    mv(3, 4, Hi, d, Hd);
    for (i = 0; i < 3; i++)
        r[i] = z_t[i] - hx[i] - Hd[i];
    info_step(Hi, Rinv, Y, r, Yu, dx);
    for (i = 0; i < 4; i++)
        x_new[i] = xm[i] + dx[i];
    for (j = 0; j < 2; j++) {
        double a = fabs(x_new[j] - xi[j]);
        if (a > step)
            step = a;
    }
    return step;
}

/* Measurement update in information form (ekf.update), in place on x and Y; returns the
 * NIS nu^T S^-1 nu with S = H P- H^T + R_k at the prediction; innov_t = z - h(x-). */
double fsw_ekf_update(double x[4], double Y[4][4], const double z_t[3],
                      const double b_sat_t[3], const double r_sc_t2[3],
                      const double r_tet_t2[3], int n_iter, double innov_t[3])
{
    double H[4][4], HT[4][4], Rn[4][4], Rinv[4][4], P[4][4], S[4][4], L[4][4];
    double Yu[4][4], hx[4], nu[4] = {0.0}, s_nu[4], dx[4], xi[4], xn[4];
    double nis;
    int i, j, it;
    fsw_jacobian_h(x, b_sat_t, H);
    fsw_effective_noise_cov(x, r_sc_t2, r_tet_t2, Rn);
    fsw_inv_spd(3, Rn, Rinv);
    h_meas(x, b_sat_t, hx);
    for (i = 0; i < 3; i++) {
        nu[i] = z_t[i] - hx[i];
        innov_t[i] = nu[i];
    }
    transpose(3, 4, H, HT);
    fsw_inv_spd(4, Y, P);
    fsw_mm(3, 4, 4, H, P, S);
    fsw_mm(3, 4, 3, S, HT, S);
    for (i = 0; i < 3; i++)
        for (j = 0; j < 3; j++)
            S[i][j] += Rn[i][j];
    symmetrise(3, S);
    fsw_cholesky(3, S, L);
    fsw_chol_solve(3, L, nu, s_nu);
    nis = nu[0] * s_nu[0] + nu[1] * s_nu[1] + nu[2] * s_nu[2];
    info_step(H, Rinv, Y, nu, Yu, dx);
    for (i = 0; i < 4; i++)
        xi[i] = x[i] + dx[i];
    for (it = 1; it < n_iter; it++) {                 /* iterated EKF (option) */
        double step = iterate(x, Y, xi, z_t, b_sat_t, Rinv, Yu, xn);
        memcpy(xi, xn, sizeof(xi));
        if (step < 1e-12)
            break;
    }
    memcpy(x, xi, sizeof(xi));
    memcpy(Y, Yu, sizeof(Yu));
    return nis;
}
