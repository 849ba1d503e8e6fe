/*
 * fsw_internal.h -- what the C flight algorithms share among their files (not the public
 * interface, which is fsw_core.h): pi, the small dense linear algebra of fsw_ekf.c and the
 * pieces of the EKF that the acquisition and the step reuse.
 */
#ifndef FSW_INTERNAL_H
#define FSW_INTERNAL_H

#include "fsw_core.h"

#define FSW_PI 3.14159265358979323846     /* the double nearest pi, as Python's math.pi */
#define FSW_NT 1e-9                       /* T per nT */

/* n x n (n <= 4) matrices stored in double[4][4]; the Python originals are in ekf.py. */
void fsw_mm(int n, int m, int q, const double A[4][4], const double B[4][4], double C[4][4]);
void fsw_cholesky(int n, const double A[4][4], double L[4][4]);
void fsw_chol_solve(int n, const double L[4][4], const double b[4], double x[4]);
void fsw_inv_spd(int n, const double A[4][4], double out[4][4]);
void fsw_rts(double alpha, double beta, double R[4][4]);
void fsw_jacobian_h(const double x[4], const double b_sat_t[3], double H[4][4]);
void fsw_effective_noise_cov(const double x[4], const double r_sc_t2[3],
                             const double r_tet_t2[3], double Rn[4][4]);

/* acquisition.py */
int fsw_acq_in_joint_range(double alpha, double beta);
int fsw_acq_plausible_seed(double alpha, double beta);
double fsw_acq_half_separation_min(const double b_sat[3], const double r_sc_t2[3],
                                   const double r_tet_t2[3]);
void fsw_acq_seed_prior(double x[4], double Y[4][4], double alpha, double beta,
                        double angle_prior_rad, double rate_prior_rad_s);
double fsw_acq_log_det_s(const double x[4], const double Y[4][4], const double b_sat_t[3],
                         const double r_sc_t2[3], const double r_tet_t2[3]);

#endif /* FSW_INTERNAL_H */
