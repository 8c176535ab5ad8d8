/* The cyclic Jacobi eigensolver shared by dmpkit's compiled kernels (dmpkit._spd_kernel,
 * dmpkit.robot._wdls_kernel): one copy of the rotation code, included by each (a static
 * function, so each extension module holds its own compiled copy and exports nothing). */
#ifndef DMPKIT_JACOBI_H
#define DMPKIT_JACOBI_H

#include <math.h>

#define JACOBI_MAX 6 /* the largest matrix size */

/* All eigenvalues (e) and eigenvectors (columns of v) of the symmetric k x k matrix a
 * (lower half read; k <= JACOBI_MAX) by the cyclic Jacobi method (Golub & Van Loan, "Matrix
 * Computations", 4th ed., sec. 8.5; Rutishauser's rotation): sweeps of plane rotations
 * until every off-diagonal entry is negligible against the geometric mean of its diagonal
 * pair (Demmel & Veselic 1992's stopping test, which gives the small eigenvalues of a
 * positive definite matrix to high relative accuracy) or underflows. */
static void
jacobi_eigen(int k, double a_in[][JACOBI_MAX], double *e, double v[][JACOBI_MAX])
{
    double a[JACOBI_MAX][JACOBI_MAX];
    for (int i = 0; i < k; i++)
        for (int j = 0; j < k; j++) {
            a[i][j] = i >= j ? a_in[i][j] : a_in[j][i];
            v[i][j] = i == j ? 1.0 : 0.0;
        }
    const double tol = 2.220446049250313e-16;
    double scale = 0.0; /* an off-diagonal entry below 1e-30 tr|A| moves no eigenvalue */
    for (int i = 0; i < k; i++)
        scale += fabs(a[i][i]);
    double tiny = 1e-30 * scale > 1e-300 ? 1e-30 * scale : 1e-300;
    for (int sweep = 0; sweep < 60; sweep++) {
        int rotated = 0;
        for (int p = 0; p < k - 1; p++) {
            for (int q = p + 1; q < k; q++) {
                double apq = a[p][q];
                if (apq == 0.0)
                    continue;
                double app = a[p][p], aqq = a[q][q];
                if (fabs(apq) <= tol * sqrt(fabs(app)) * sqrt(fabs(aqq)) ||
                    fabs(apq) < tiny) {
                    a[p][q] = a[q][p] = 0.0;
                    continue;
                }
                rotated = 1;
                double theta = (aqq - app) / (2.0 * apq);
                double t;
                if (fabs(theta) > 1e150)
                    t = 0.5 / theta;
                else
                    t = (theta >= 0.0 ? 1.0 : -1.0) / (fabs(theta) + sqrt(theta * theta + 1.0));
                double c = 1.0 / sqrt(t * t + 1.0);
                double s = t * c;
                for (int r = 0; r < k; r++) {  /* A <- A G (columns p, q) */
                    double arp = a[r][p], arq = a[r][q];
                    a[r][p] = c * arp - s * arq;
                    a[r][q] = s * arp + c * arq;
                }
                for (int r = 0; r < k; r++) {  /* A <- G^T A (rows p, q) */
                    double apr = a[p][r], aqr = a[q][r];
                    a[p][r] = c * apr - s * aqr;
                    a[q][r] = s * apr + c * aqr;
                }
                a[p][p] = app - t * apq;  /* exact forms of the rotated diagonal */
                a[q][q] = aqq + t * apq;
                a[p][q] = a[q][p] = 0.0;
                for (int r = 0; r < k; r++) {  /* V <- V G */
                    double vrp = v[r][p], vrq = v[r][q];
                    v[r][p] = c * vrp - s * vrq;
                    v[r][q] = s * vrp + c * vrq;
                }
            }
        }
        if (!rotated)
            break;
    }
    for (int i = 0; i < k; i++)
        e[i] = a[i][i];
}

#endif
