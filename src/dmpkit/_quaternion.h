/* Quaternion helpers shared by dmpkit's compiled kernels (dmpkit._rotation_kernel,
 * dmpkit.robot._wdls_kernel): one copy, the operations of dmpkit.spaces' plain-float twins
 * in their order (static inline: each module holds its own copy). */
#ifndef DMPKIT_QUATERNION_H
#define DMPKIT_QUATERNION_H

#include <math.h>

/* Log(a conj(b)) of unit quaternions (w, x, y, z): dmpkit.spaces.quat_log_of_product */
static inline void
quat_log_of_product(const double *a, const double *b, double *out)
{
    double aw = a[0], ax = a[1], ay = a[2], az = a[3];
    double bw = b[0], bx = b[1], by = b[2], bz = b[3];
    double pw = aw * bw + ax * bx + ay * by + az * bz;
    double px = -aw * bx + ax * bw - ay * bz + az * by;
    double py = -aw * by + ax * bz + ay * bw - az * bx;
    double pz = -aw * bz - ax * by + ay * bx + az * bw;
    if (pw < 0) {
        pw = -pw;
        px = -px;
        py = -py;
        pz = -pz;
    }
    double s = sqrt(px * px + py * py + pz * pz);
    double kk;
    if (s > 1e-12)
        kk = 2.0 * atan2(s, pw) / s;
    else
        kk = 2.0 / (1e-300 > pw ? 1e-300 : pw);
    out[0] = kk * px;
    out[1] = kk * py;
    out[2] = kk * pz;
}

#endif
