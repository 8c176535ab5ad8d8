/* The WDLS velocity IK of dmpkit.robot in C (optional: dmpkit.robot.ik uses the generated
 * plain-float kernel of dmpkit.robot._wdls and LAPACK when this module is not built).
 *
 * One call, solve(), does what WDLS.velocity does on the hot path: the task rows (the first m
 * rows of the Jacobian, rotated into the tip frame for weights_frame="tip", rows of weight 0
 * dropped, the rest scaled by sqrt(weight)), the Chan & Lawrence inverse joint weights
 * W^-1 = diag(w_i), the null-space posture term, A = J W^-1 J^T, the exact damping decision
 * (the Cholesky factorization of A - s I exists iff lambda_min(A) > s, with
 * s = eps^2 + rho tr(A)), the undamped Cholesky solve, or else sigma_min^2 = lambda_min(A) by
 * cyclic Jacobi (all eigenvalues of the k x k matrix, k <= 6, to full precision), the damping
 * lambda^2 = (1 - (sigma_min / eps)^2) lambda_max^2 and the Cholesky solve of
 * (A + lambda^2 I) y = b (a truncated eigen-solve when that matrix is singular), then
 * qd = qd_0 + W^-1 J^T y, the joint speed scaling and the position-limit stop of the tick.
 *
 * The undamped path repeats the generated float kernel's operations one for one (the same
 * order of the sums; built with -ffp-contract=off: no fused multiply-adds), so both give the
 * same floats there.
 *
 * Layouts (doubles; the Python side in dmpkit.robot.ik builds them):
 *   ctx:   [n, m, k, tip, all_ones, weighting, eps, lambda_max, posture_gain, rho,
 *           keep[6], sqrt_w[6], per joint (mid, h2, two_h2, floor) x n, ivl[n], lo[n], hi[n],
 *           vmax[n]]
 *   state: [qd_prev[n], damping, ratio, clamped, sigma_min (nan: not computed), rows of A
 *           (k), A[36], error[6]]
 * Error codes (negative return values; the Python side raises InvalidInputError naming the
 * argument): -1 NaN or inf, -2 q, -3 jacobian, -4 xdot, -5 rotation, -6 outputs.
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <math.h>
#include <string.h>

#include "../_buffers.h"
#include "../_jacobi.h"
#include "../_quaternion.h"

#define MAXN 16
#define MAXM 6
#if MAXM != JACOBI_MAX
#error "the eigensolver is sized for MAXM"
#endif

/* ctx offsets */
#define C_N 0
#define C_M 1
#define C_K 2
#define C_TIP 3
#define C_ALLONES 4
#define C_WEIGHTING 5
#define C_EPS 6
#define C_LMAX 7
#define C_PGAIN 8
#define C_RHO 9
#define C_KEEP 10
#define C_SQW 16
#define C_JOINTS 22
#define C_LEN(n) (22 + 8 * (n))

/* state offsets after qd_prev[n] */
#define S_DAMP 0
#define S_RATIO 1
#define S_CLAMP 2
#define S_SIGMA 3
#define S_ROWS 4
#define S_GRAM 5
#define S_ERR (5 + 36)
#define S_LEN(n) ((n) + 5 + 36 + 6)

#define F_SCALED 1
#define F_CLAMPED 2
#define F_DAMPED 4
#define F_CERTIFIED 8

#define E_NAN -1
#define E_Q -2
#define E_JAC -3
#define E_XDOT -4
#define E_ROT -5
#define E_OUT -6

/* -- reading arguments ---------------------------------------------------------------- */

/* a writable 1-D buffer of n doubles */
static int
write_vec(PyObject *obj, const double *v, Py_ssize_t n)
{
    Py_buffer view;
    if (PyObject_GetBuffer(obj, &view, PyBUF_STRIDES | PyBUF_FORMAT | PyBUF_WRITABLE) < 0) {
        PyErr_Clear();
        return -1;
    }
    int ok = view.ndim == 1 && view.shape[0] == n && view.itemsize == 8 &&
             is_double_format(view.format);
    if (ok) {
        char *p = (char *)view.buf;
        Py_ssize_t st = view.strides[0];
        for (Py_ssize_t i = 0; i < n; i++)
            memcpy(p + i * st, &v[i], sizeof(double));
    }
    PyBuffer_Release(&view);
    return ok ? 0 : -1;
}

/* row `row` of a bytearray holding rows of n doubles (no buffer export: the cheap path
 * for the logs execute() makes once per run); 0, or -1 when it has no such row */
static int
write_row(PyObject *obj, Py_ssize_t row, const double *v, Py_ssize_t n)
{
    if (!PyByteArray_CheckExact(obj) || row < 0 ||
        (row + 1) * n * (Py_ssize_t)sizeof(double) > PyByteArray_GET_SIZE(obj))
        return -1;
    memcpy(PyByteArray_AS_STRING(obj) + row * n * (Py_ssize_t)sizeof(double), v,
           sizeof(double) * (size_t)n);
    return 0;
}

/* out: a writable 1-D buffer of n doubles (row < 0) or row `row` of a bytearray */
static int
write_out(PyObject *obj, Py_ssize_t row, const double *v, Py_ssize_t n)
{
    return row < 0 ? write_vec(obj, v, n) : write_row(obj, row, v, n);
}

/* an (r, c) matrix of doubles (any strides) into out[r][MAXN]; the rows kept: the first
 * `want` (the buffer may have more: a pose Jacobian cut to the position rows) */
static int
read_mat(PyObject *obj, double out[][MAXN], Py_ssize_t want_rows, Py_ssize_t alt_rows,
         Py_ssize_t cols)
{
    Py_buffer view;
    if (PyObject_GetBuffer(obj, &view, PyBUF_STRIDES | PyBUF_FORMAT) < 0) {
        PyErr_Clear();
        return -1;
    }
    int ok = view.ndim == 2 && (view.shape[0] == want_rows || view.shape[0] == alt_rows) &&
             view.shape[1] == cols && view.itemsize == 8 && is_double_format(view.format);
    if (ok) {
        const char *p = (const char *)view.buf;
        Py_ssize_t s0 = view.strides[0], s1 = view.strides[1];
        for (Py_ssize_t r = 0; r < want_rows; r++)
            for (Py_ssize_t c = 0; c < cols; c++)
                memcpy(&out[r][c], p + r * s0 + c * s1, sizeof(double));
    }
    PyBuffer_Release(&view);
    return ok ? 0 : -1;
}

static double *bytearray_doubles(PyObject *obj, Py_ssize_t min_len);

/* the ctx, checked: 1 <= n <= 16, 1 <= k <= m <= 6, long enough */
static const double *
get_ctx(PyObject *obj)
{
    const double *ctx = bytearray_doubles(obj, C_JOINTS);
    if (ctx == NULL)
        return NULL;
    double n = ctx[C_N], m = ctx[C_M], k = ctx[C_K];
    int bad = !(n >= 1 && n <= MAXN && m >= 1 && m <= MAXM && k >= 1 && k <= m) ||
              PyByteArray_GET_SIZE(obj) < C_LEN((int)n) * (Py_ssize_t)sizeof(double);
    for (int r = 0; !bad && r < (int)k; r++)  /* the rows kept index the task's m rows */
        bad = !(ctx[C_KEEP + r] >= 0.0 && ctx[C_KEEP + r] < m);
    if (bad) {
        PyErr_SetString(PyExc_ValueError, "ctx: not a WDLS context");
        return NULL;
    }
    return ctx;
}

static double *
bytearray_doubles(PyObject *obj, Py_ssize_t min_len)
{
    if (!PyByteArray_CheckExact(obj) ||
        PyByteArray_GET_SIZE(obj) < min_len * (Py_ssize_t)sizeof(double)) {
        PyErr_SetString(PyExc_TypeError, "ctx and state must be bytearrays of doubles");
        return NULL;
    }
    return (double *)PyByteArray_AS_STRING(obj);
}

/* -- linear algebra --------------------------------------------------------------------- */

/* Cholesky of a - shift I (lower half of a, k x k) into l, the reciprocal pivots into d, in
 * the generated kernel's order; 0, or -1 at the first pivot that is not positive. */
static int
cholesky(int k, double a[][MAXM], double shift, int use_shift, double l[][MAXM], double *d)
{
    for (int j = 0; j < k; j++) {
        double s = use_shift ? a[j][j] - shift : a[j][j];
        for (int c = 0; c < j; c++)
            s = s - l[j][c] * l[j][c];
        if (!(s > 0.0))
            return -1;
        double r = 1.0 / sqrt(s);
        d[j] = r;
        for (int i = j + 1; i < k; i++) {
            double e = a[i][j];
            for (int c = 0; c < j; c++)
                e = e - l[i][c] * l[j][c];
            l[i][j] = e * r;
        }
    }
    return 0;
}

/* L L^T y = b (d: reciprocal pivots) by forward and back substitution */
static void
substitute(int k, double l[][MAXM], const double *d, const double *b, double *y)
{
    double z[MAXM];
    for (int i = 0; i < k; i++) {
        double e = b[i];
        for (int c = 0; c < i; c++)
            e = e - l[i][c] * z[c];
        z[i] = e * d[i];
    }
    for (int i = k - 1; i >= 0; i--) {
        double e = z[i];
        for (int c = i + 1; c < k; c++)
            e = e - l[c][i] * y[c];
        y[i] = e * d[i];
    }
}

static double
min_of(const double *e, int k)
{
    double m = e[0];
    for (int i = 1; i < k; i++)
        if (e[i] < m)
            m = e[i];
    return m;
}

/* -- the solve -------------------------------------------------------------------------- */

/* The hot path. Inputs read, xdot already the task rows' right-hand side before weighting.
 * Writes qd (n) and, with dt > 0, q_next (n); returns flags or an error code. */
static int
wdls_core(const double *ctx, double *state, const double *q, double jac[][MAXN],
          const double *xdot, double dt, int have_dt, const double *rot, const double *posture,
          double *qd_out, double *qn_out)
{
    int n = (int)ctx[C_N], m = (int)ctx[C_M], k = (int)ctx[C_K];
    double *qprev = state;
    double *st = state + n;
    double jr[MAXM][MAXN], b[MAXM], w[MAXN], vv[MAXM][MAXN];
    double a[MAXM][MAXM], l[MAXM][MAXM], d[MAXM], y[MAXM], qd[MAXN], qd0[MAXN];

    double qsum = 0.0;
    for (int i = 0; i < n; i++)
        qsum += q[i];
    if (!isfinite(qsum))
        return E_NAN;
    /* the task rows */
    if (ctx[C_ALLONES] != 0.0) {
        for (int r = 0; r < k; r++) {
            memcpy(jr[r], jac[r], sizeof(double) * (size_t)n);
            b[r] = xdot[r];
        }
    }
    else {
        double rj[MAXM][MAXN], rx[MAXM];
        if (ctx[C_TIP] != 0.0) {  /* rows in the tip frame: R^T J_v, R^T J_w (R row-major) */
            int blocks = m == 6 ? 2 : 1;
            for (int blk = 0; blk < blocks; blk++) {
                int o = 3 * blk;
                for (int r = 0; r < 3; r++) {
                    for (int i = 0; i < n; i++)
                        rj[o + r][i] = rot[0 * 3 + r] * jac[o + 0][i] +
                                       rot[1 * 3 + r] * jac[o + 1][i] +
                                       rot[2 * 3 + r] * jac[o + 2][i];
                    rx[o + r] = rot[0 * 3 + r] * xdot[o + 0] + rot[1 * 3 + r] * xdot[o + 1] +
                                rot[2 * 3 + r] * xdot[o + 2];
                }
            }
        }
        else {
            for (int r = 0; r < m; r++) {
                memcpy(rj[r], jac[r], sizeof(double) * (size_t)n);
                rx[r] = xdot[r];
            }
        }
        for (int r = 0; r < k; r++) {
            int src = (int)ctx[C_KEEP + r];
            double sw = ctx[C_SQW + r];
            for (int i = 0; i < n; i++)
                jr[r][i] = rj[src][i] * sw;
            b[r] = rx[src] * sw;
        }
    }
    /* the posture term: b <- b - J qd0, qd0 = g (q_posture - q) */
    double g = ctx[C_PGAIN];
    int posture_on = g > 0.0;
    if (posture_on) {
        for (int i = 0; i < n; i++)
            qd0[i] = g * (posture[i] - q[i]);
        for (int r = 0; r < k; r++) {
            double s = 0.0;
            for (int i = 0; i < n; i++)
                s += jr[r][i] * qd0[i];
            b[r] = b[r] - s;
        }
    }
    /* W^-1 (Chan & Lawrence, centred form) */
    if (ctx[C_WEIGHTING] != 0.0) {
        const double *jl = ctx + C_JOINTS;
        for (int i = 0; i < n; i++) {
            double mid = jl[4 * i], h2 = jl[4 * i + 1], two_h2 = jl[4 * i + 2];
            double floor_ = jl[4 * i + 3];
            double u = q[i] - mid, p = qprev[i];
            if ((u > 0.0 && p > 0.0) || (u < 0.0 && p < 0.0)) {
                double dd = h2 - u * u;
                if (dd < floor_)
                    dd = floor_;
                dd = dd * dd;
                w[i] = dd / (dd + two_h2 * (u > 0.0 ? u : -u));
            }
            else
                w[i] = 1.0;
        }
    }
    else
        for (int i = 0; i < n; i++)
            w[i] = 1.0;
    /* V = J W^-1, A = V J^T (lower half) */
    for (int r = 0; r < k; r++)
        for (int i = 0; i < n; i++)
            vv[r][i] = jr[r][i] * w[i];
    for (int r = 0; r < k; r++)
        for (int c = 0; c <= r; c++) {
            double s = vv[r][0] * jr[c][0];
            for (int i = 1; i < n; i++)
                s = s + vv[r][i] * jr[c][i];
            a[r][c] = s;
        }
    double *gram = st + S_GRAM;
    for (int r = 0; r < k; r++)
        for (int c = 0; c < k; c++)
            gram[r * k + c] = r >= c ? a[r][c] : a[c][r];
    st[S_ROWS] = (double)k;
    /* the exact test lambda_min(A) > eps^2 + rho tr(A) */
    double eps = ctx[C_EPS], lmax = ctx[C_LMAX];
    double eps2 = eps * eps;
    double tr = a[0][0];
    for (int r = 1; r < k; r++)
        tr = tr + a[r][r];
    double shift = eps2 + ctx[C_RHO] * tr;
    int flags = 0;
    int certified = cholesky(k, a, shift, 1, l, d) == 0 && cholesky(k, a, 0.0, 0, l, d) == 0;
    if (certified) {
        substitute(k, l, d, b, y);
        st[S_DAMP] = 0.0;
        st[S_SIGMA] = NAN;  /* computed from A when read */
        flags |= F_CERTIFIED;
    }
    else {
        for (int r = 0; r < k; r++)
            for (int c = 0; c <= r; c++)
                if (!isfinite(a[r][c]))
                    return E_NAN;
        double e[MAXM], v[MAXM][MAXM];
        jacobi_eigen(k, a, e, v);
        double e0 = min_of(e, k);
        if (!isfinite(e0))
            return E_NAN;
        double smin2 = e0 > 0.0 ? e0 : 0.0;
        double lam2 = smin2 >= eps2 ? 0.0 : lmax * lmax * (1.0 - smin2 / eps2);
        st[S_SIGMA] = sqrt(smin2);
        st[S_DAMP] = sqrt(lam2);
        if (lam2 > 0.0)
            flags |= F_DAMPED;
        int solved = 0;
        if (e0 + lam2 > 1e-12) {  /* (A + lambda^2 I) y = b by Cholesky */
            double ad[MAXM][MAXM];
            for (int r = 0; r < k; r++)
                for (int c = 0; c <= r; c++)
                    ad[r][c] = r == c && lam2 > 0.0 ? a[r][c] + lam2 : a[r][c];
            if (cholesky(k, ad, 0.0, 0, l, d) == 0) {
                substitute(k, l, d, b, y);
                solved = 1;
            }
        }
        if (!solved) {  /* singular: the truncated eigen-solve V diag(1/(e + lambda^2)) V^T b */
            double t[MAXM];
            for (int c = 0; c < k; c++) {
                double den = (e[c] > 0.0 ? e[c] : 0.0) + lam2;
                double inv = den > 1e-12 ? 1.0 / den : 0.0;
                double s = 0.0;
                for (int r = 0; r < k; r++)
                    s += v[r][c] * b[r];
                t[c] = inv * s;
            }
            for (int r = 0; r < k; r++) {
                double s = 0.0;
                for (int c = 0; c < k; c++)
                    s += v[r][c] * t[c];
                y[r] = s;
            }
        }
    }
    /* qd = qd0 + V^T y */
    double qdsum = 0.0;
    for (int i = 0; i < n; i++) {
        double s = vv[0][i] * y[0];
        for (int r = 1; r < k; r++)
            s = s + vv[r][i] * y[r];
        qd[i] = posture_on ? s + qd0[i] : s;
        qdsum += qd[i];
    }
    if (!isfinite(qdsum))
        return E_NAN;
    /* joint speed limits: the whole vector scaled by 1 / max_i |qd_i| / qdmax_i */
    const double *ivl = ctx + C_JOINTS + 4 * n;
    const double *lo = ivl + n, *hi = lo + n, *vmax = hi + n;
    double ratio = fabs(qd[0] * ivl[0]);
    for (int i = 1; i < n; i++) {
        double x = fabs(qd[i] * ivl[i]);
        if (x > ratio)
            ratio = x;
    }
    if (ratio > 1.0) {
        for (int i = 0; i < n; i++)
            qd[i] = qd[i] / ratio;
        flags |= F_SCALED;
    }
    st[S_RATIO] = ratio;
    st[S_CLAMP] = 0.0;
    if (have_dt) {  /* each joint stopped at its position limit within the tick */
        double qn[MAXN];
        int out = 0;
        for (int i = 0; i < n; i++) {
            qn[i] = q[i] + qd[i] * dt;
            if (qn[i] < lo[i] || qn[i] > hi[i])
                out = 1;
        }
        if (out) {
            for (int i = 0; i < n; i++) {
                if (qn[i] < lo[i])
                    qn[i] = lo[i];
                else if (qn[i] > hi[i])
                    qn[i] = hi[i];
            }
            for (int i = 0; i < n; i++) {  /* the recovery, at most at the speed limit */
                double r = (qn[i] - q[i]) / dt;
                if (isfinite(vmax[i])) {
                    if (r > vmax[i]) {
                        r = vmax[i];
                        qn[i] = q[i] + r * dt;
                    }
                    else if (r < -vmax[i]) {
                        r = -vmax[i];
                        qn[i] = q[i] + r * dt;
                    }
                }
                qd[i] = r;
            }
            flags |= F_CLAMPED;
            st[S_CLAMP] = 1.0;
        }
        memcpy(qn_out, qn, sizeof(double) * (size_t)n);
    }
    memcpy(qd_out, qd, sizeof(double) * (size_t)n);
    memcpy(qprev, qd, sizeof(double) * (size_t)n);
    return flags;
}

/* Common argument handling of solve() and tick(): everything but xdot. */
static int
run(const double *ctx, double *state, PyObject *qo, PyObject *jo, const double *xdot,
    PyObject *dto, PyObject *roto, PyObject *po, PyObject *qdo, PyObject *qno, Py_ssize_t row)
{
    int n = (int)ctx[C_N], m = (int)ctx[C_M];
    double q[MAXN], jac[MAXM][MAXN], rot[9], posture[MAXN], qd[MAXN], qn[MAXN];
    if (read_vec(qo, q, n) < 0)
        return E_Q;
    if (read_mat(jo, jac, m, 6, n) < 0)
        return E_JAC;
    int have_dt = dto != Py_None;
    double dt = 0.0;
    if (have_dt) {
        dt = PyFloat_CheckExact(dto) ? PyFloat_AS_DOUBLE(dto) : PyFloat_AsDouble(dto);
        if (dt == -1.0 && PyErr_Occurred())
            return -100;
    }
    if (ctx[C_TIP] != 0.0) {
        if (roto == Py_None)
            return E_ROT;
        double r33[MAXM][MAXN];
        if (read_mat(roto, r33, 3, 3, 3) < 0)
            return E_ROT;
        for (int i = 0; i < 3; i++)
            for (int j = 0; j < 3; j++)
                rot[3 * i + j] = r33[i][j];
    }
    if (ctx[C_PGAIN] > 0.0 && read_vec(po, posture, n) < 0)
        return E_Q;
    int f = wdls_core(ctx, state, q, jac, xdot, dt, have_dt, rot, posture, qd, qn);
    if (f < 0)
        return f;
    if (write_out(qdo, row, qd, n) < 0)
        return E_OUT;
    if (have_dt && qno != Py_None && write_out(qno, row, qn, n) < 0)
        return E_OUT;
    return f;
}

/* The opening of solve/tick/measure: `nargs` is `base` or, with a trailing row index,
 * `base + 1` (when `with_row`); *row gets that index (-1 without), *ctx the checked context
 * and *state the state (args[0], args[1]). 0, or -1 with a Python error set. */
static int
open_call(PyObject *const *args, Py_ssize_t nargs, Py_ssize_t base, int with_row,
          const char *name, Py_ssize_t *row, const double **ctx, double **state)
{
    if (nargs != base && !(with_row && nargs == base + 1)) {
        if (with_row)
            PyErr_Format(PyExc_TypeError, "%s takes %zd or %zd arguments", name, base, base + 1);
        else
            PyErr_Format(PyExc_TypeError, "%s takes %zd arguments", name, base);
        return -1;
    }
    *row = -1;
    if (nargs == base + 1) {
        *row = PyLong_AsSsize_t(args[base]);
        if (*row == -1 && PyErr_Occurred())
            return -1;
        if (*row < 0) {
            PyErr_SetString(PyExc_ValueError, "row must be >= 0");
            return -1;
        }
    }
    *ctx = get_ctx(args[0]);
    if (*ctx == NULL)
        return -1;
    *state = bytearray_doubles(args[1], S_LEN((int)(*ctx)[C_N]));
    return *state == NULL ? -1 : 0;
}

/* solve(ctx, state, q, jacobian, xdot, dt, rotation, posture, qd_out, qn_out) -> int */
static PyObject *
solve(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    (void)self;
    Py_ssize_t row;
    const double *ctx;
    double *state;
    if (open_call(args, nargs, 10, 0, "solve", &row, &ctx, &state) < 0)
        return NULL;
    double xdot[MAXM];
    if (read_vec(args[4], xdot, (Py_ssize_t)ctx[C_M]) < 0)
        return PyLong_FromLong(E_XDOT);
    int f = run(ctx, state, args[2], args[3], xdot, args[5], args[6], args[7], args[8], args[9],
                row);
    if (f == -100)
        return NULL;
    return PyLong_FromLong(f);
}

/* tick(ctx, state, q, jacobian, yd0, yd1, kp, dt, rotation, posture, qd_out, qn_out[, row])
 * -> int: solve() for xdot_r = (yd0 + yd1) / 2 + kp e, e the error measure() left in the
 * state; with `row`, qd_out and qn_out are bytearrays of rows of n doubles and row `row` is
 * written */
static PyObject *
tick(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    (void)self;
    Py_ssize_t row;
    const double *ctx;
    double *state;
    if (open_call(args, nargs, 12, 1, "tick", &row, &ctx, &state) < 0)
        return NULL;
    int n = (int)ctx[C_N], m = (int)ctx[C_M];
    double a[MAXM], b[MAXM], xdot[MAXM];
    if (read_vec(args[4], a, m) < 0 || read_vec(args[5], b, m) < 0)
        return PyLong_FromLong(E_XDOT);
    double kp = PyFloat_AsDouble(args[6]);
    if (kp == -1.0 && PyErr_Occurred())
        return NULL;
    const double *err = state + n + S_ERR;
    for (int r = 0; r < m; r++)
        xdot[r] = 0.5 * (a[r] + b[r]) + kp * err[r];
    int f = run(ctx, state, args[2], args[3], xdot, args[7], args[8], args[9], args[10],
                args[11], row);
    if (f == -100)
        return NULL;
    return PyLong_FromLong(f);
}

/* measure(ctx, state, desired, source, x_out, mode[, row]) -> (ep, eo); with `row`, x_out is
 * a bytearray of rows (7 or 3 doubles) and row `row` is written
 * mode 0 (pose): source is Pinocchio's XYZQUAT (x, y, z, qx, qy, qz, qw); x_out gets
 *   (x, y, z, qw, qx, qy, qz) with qw >= 0; the error [p_d - p; Log(q_d q^*)].
 * mode 1 (position): source as for a pose; x_out gets (x, y, z); the error p_d - p.
 * mode 2 (a plain vector of m values, e.g. a planar position): x_out None; error d - x.
 * The error is left in the state for tick(); ep = |position error|, eo = |rotation error|. */
static PyObject *
measure(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    (void)self;
    Py_ssize_t row;
    const double *ctx;
    double *state;
    if (open_call(args, nargs, 6, 1, "measure", &row, &ctx, &state) < 0)
        return NULL;
    int n = (int)ctx[C_N], m = (int)ctx[C_M];
    long mode = PyLong_AsLong(args[5]);
    if (mode == -1 && PyErr_Occurred())
        return NULL;
    double *err = state + n + S_ERR;
    double des[7], src[7], x[7];
    double ep, eo = 0.0;
    if (mode == 0 || mode == 1) {
        int dn = mode == 0 ? 7 : 3;
        if (read_vec(args[2], des, dn) < 0 || read_vec(args[3], src, 7) < 0) {
            PyErr_SetString(PyExc_ValueError, "measure: desired or measured pose");
            return NULL;
        }
        x[0] = src[0];
        x[1] = src[1];
        x[2] = src[2];
        if (src[6] < 0.0) {
            x[3] = -src[6];
            x[4] = -src[3];
            x[5] = -src[4];
            x[6] = -src[5];
        }
        else {
            x[3] = src[6];
            x[4] = src[3];
            x[5] = src[4];
            x[6] = src[5];
        }
        if (write_out(args[4], row, x, mode == 0 ? 7 : 3) < 0) {
            PyErr_SetString(PyExc_ValueError, "measure: x_out");
            return NULL;
        }
        for (int i = 0; i < 3; i++)
            err[i] = des[i] - x[i];
        ep = sqrt(err[0] * err[0] + err[1] * err[1] + err[2] * err[2]);
        if (mode == 0) {
            quat_log_of_product(des + 3, x + 3, err + 3);
            eo = sqrt(err[3] * err[3] + err[4] * err[4] + err[5] * err[5]);
        }
    }
    else {
        if (m > 7 || read_vec(args[2], des, m) < 0 || read_vec(args[3], src, m) < 0) {
            PyErr_SetString(PyExc_ValueError, "measure: desired or measured point");
            return NULL;
        }
        double s = 0.0;
        for (int i = 0; i < m; i++) {
            err[i] = des[i] - src[i];
            s += err[i] * err[i];
        }
        ep = sqrt(s);
    }
    PyObject *out = PyTuple_New(2);
    if (out == NULL)
        return NULL;
    PyTuple_SET_ITEM(out, 0, PyFloat_FromDouble(ep));
    PyTuple_SET_ITEM(out, 1, PyFloat_FromDouble(eo));
    return out;
}

/* sigma_min(state, n) -> float: sqrt(max(lambda_min(A), 0)) of the A the last solve left */
static PyObject *
sigma_min(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    (void)self;
    if (nargs != 2) {
        PyErr_SetString(PyExc_TypeError, "sigma_min takes 2 arguments");
        return NULL;
    }
    long n = PyLong_AsLong(args[1]);
    if (n == -1 && PyErr_Occurred())
        return NULL;
    if (n < 1 || n > MAXN) {
        PyErr_SetString(PyExc_ValueError, "n: 1 to 16 joints");
        return NULL;
    }
    double *state = bytearray_doubles(args[0], S_LEN(n));
    if (state == NULL)
        return NULL;
    double *st = state + n;
    int k = (int)st[S_ROWS];
    if (k < 1 || k > MAXM)
        return PyFloat_FromDouble(NAN);
    double a[MAXM][MAXM], e[MAXM], v[MAXM][MAXM];
    for (int r = 0; r < k; r++)
        for (int c = 0; c < k; c++)
            a[r][c] = st[S_GRAM + r * k + c];
    jacobi_eigen(k, a, e, v);
    double e0 = min_of(e, k);
    return PyFloat_FromDouble(sqrt(e0 > 0.0 ? e0 : 0.0));
}

/* eigenvalues(matrix rows as a list of lists) -> list, ascending: the Jacobi method (tests) */
static PyObject *
eigenvalues(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    (void)self;
    if (nargs != 1 || !PyList_Check(args[0])) {
        PyErr_SetString(PyExc_TypeError, "eigenvalues takes a list of rows");
        return NULL;
    }
    Py_ssize_t k = PyList_GET_SIZE(args[0]);
    if (k < 1 || k > MAXM) {
        PyErr_SetString(PyExc_ValueError, "1 to 6 rows");
        return NULL;
    }
    double a[MAXM][MAXM], e[MAXM], v[MAXM][MAXM];
    for (Py_ssize_t r = 0; r < k; r++)
        if (read_vec(PyList_GET_ITEM(args[0], r), a[r], k) < 0) {
            PyErr_SetString(PyExc_ValueError, "rows of k numbers");
            return NULL;
        }
    jacobi_eigen((int)k, a, e, v);
    for (int i = 1; i < k; i++) {  /* insertion sort */
        double x = e[i];
        int j = i - 1;
        while (j >= 0 && e[j] > x) {
            e[j + 1] = e[j];
            j--;
        }
        e[j + 1] = x;
    }
    PyObject *out = PyList_New(k);
    if (out == NULL)
        return NULL;
    for (Py_ssize_t i = 0; i < k; i++)
        PyList_SET_ITEM(out, i, PyFloat_FromDouble(e[i]));
    return out;
}

/* check_joints(q, lo, hi) -> 0 finite and within [lo, hi], 1 finite and outside, -1 NaN or
 * inf, -2 not n doubles (q any 1-D double buffer or sequence; lo, hi bytearrays of n doubles) */
static PyObject *
check_joints(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    (void)self;
    if (nargs != 3 || !PyByteArray_CheckExact(args[1]) || !PyByteArray_CheckExact(args[2])) {
        PyErr_SetString(PyExc_TypeError, "check_joints(q, lo, hi): lo, hi bytearrays");
        return NULL;
    }
    Py_ssize_t n = PyByteArray_GET_SIZE(args[1]) / (Py_ssize_t)sizeof(double);
    if (n > MAXN || PyByteArray_GET_SIZE(args[2]) != n * (Py_ssize_t)sizeof(double)) {
        PyErr_SetString(PyExc_ValueError, "lo and hi: n <= 16 doubles each");
        return NULL;
    }
    const double *lo = (const double *)PyByteArray_AS_STRING(args[1]);
    const double *hi = (const double *)PyByteArray_AS_STRING(args[2]);
    double q[MAXN];
    if (read_vec(args[0], q, n) < 0)
        return PyLong_FromLong(-2);
    double s = 0.0;
    int out = 0;
    for (Py_ssize_t i = 0; i < n; i++) {
        s += q[i];
        if (q[i] < lo[i] || q[i] > hi[i])
            out = 1;
    }
    if (!isfinite(s))
        return PyLong_FromLong(-1);
    return PyLong_FromLong(out);
}

/* follow(q_ref, qd_ref, lo, hi, q_store, qd_store, held) -> 0, or -1 (q_ref NaN or inf),
 * -2 (qd_ref NaN or inf), -3 (not n doubles; nothing written): a kinematic robot's command.
 * Unless held, q_store = q_ref clipped into [lo, hi] and qd_store = qd_ref; held:
 * qd_store = 0. lo, hi: bytearrays of n doubles; the stores: bytearrays of n doubles
 * (written without a buffer export) or writable 1-D double buffers. */
static PyObject *
follow(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    (void)self;
    if (nargs != 7 || !PyByteArray_CheckExact(args[2]) || !PyByteArray_CheckExact(args[3])) {
        PyErr_SetString(PyExc_TypeError, "follow(q_ref, qd_ref, lo, hi, q, qd, held)");
        return NULL;
    }
    Py_ssize_t n = PyByteArray_GET_SIZE(args[2]) / (Py_ssize_t)sizeof(double);
    if (n > MAXN || PyByteArray_GET_SIZE(args[3]) != n * (Py_ssize_t)sizeof(double)) {
        PyErr_SetString(PyExc_ValueError, "lo and hi: n <= 16 doubles each");
        return NULL;
    }
    const double *lo = (const double *)PyByteArray_AS_STRING(args[2]);
    const double *hi = (const double *)PyByteArray_AS_STRING(args[3]);
    double q[MAXN], qd[MAXN];
    if (read_vec(args[0], q, n) < 0 || read_vec(args[1], qd, n) < 0)
        return PyLong_FromLong(-3);
    double sq = 0.0, sd = 0.0;
    for (Py_ssize_t i = 0; i < n; i++) {
        sq += q[i];
        sd += qd[i];
    }
    if (!isfinite(sq))
        return PyLong_FromLong(-1);
    if (!isfinite(sd))
        return PyLong_FromLong(-2);
    int held = PyObject_IsTrue(args[6]);
    if (held < 0)
        return NULL;
    Py_ssize_t rq = PyByteArray_CheckExact(args[4]) ? 0 : -1;  /* a bytearray: written as is */
    Py_ssize_t rd = PyByteArray_CheckExact(args[5]) ? 0 : -1;
    if (held) {
        for (Py_ssize_t i = 0; i < n; i++)
            qd[i] = 0.0;
    }
    else {
        for (Py_ssize_t i = 0; i < n; i++)
            q[i] = q[i] < lo[i] ? lo[i] : (q[i] > hi[i] ? hi[i] : q[i]);
        if (write_out(args[4], rq, q, n) < 0)
            return PyLong_FromLong(-3);
    }
    if (write_out(args[5], rd, qd, n) < 0)
        return PyLong_FromLong(-3);
    return PyLong_FromLong(0);
}

static PyMethodDef methods[] = {
    {"follow", (PyCFunction)(void (*)(void))follow, METH_FASTCALL,
     "follow(q_ref, qd_ref, lo, hi, q, qd, held): a kinematic robot's command in place."},
    {"solve", (PyCFunction)(void (*)(void))solve, METH_FASTCALL,
     "solve(ctx, state, q, jacobian, xdot, dt, rotation, posture, qd_out, qn_out) -> flags: "
     "the WDLS velocity of one tick written into qd_out (and q + qd dt into qn_out)."},
    {"tick", (PyCFunction)(void (*)(void))tick, METH_FASTCALL,
     "tick(ctx, state, q, jacobian, yd0, yd1, kp, dt, rotation, posture, qd_out, qn_out) -> "
     "flags: solve() for xdot_r = (yd0 + yd1) / 2 + kp e, e the error left by measure()."},
    {"measure", (PyCFunction)(void (*)(void))measure, METH_FASTCALL,
     "measure(ctx, state, desired, source, x_out, mode) -> (ep, eo): the measured point and "
     "the tracking error of a tick."},
    {"sigma_min", (PyCFunction)(void (*)(void))sigma_min, METH_FASTCALL,
     "sigma_min(state, n): the smallest singular value of the last weighted Jacobian."},
    {"eigenvalues", (PyCFunction)(void (*)(void))eigenvalues, METH_FASTCALL,
     "eigenvalues(rows): ascending eigenvalues of a symmetric matrix (k <= 6) by Jacobi."},
    {"check_joints", (PyCFunction)(void (*)(void))check_joints, METH_FASTCALL,
     "check_joints(q, lo, hi): 0 within, 1 outside the limits, -1 NaN or inf, -2 bad shape."},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {
    PyModuleDef_HEAD_INIT, "dmpkit.robot._wdls_kernel",
    "The WDLS velocity IK of dmpkit.robot in C; plain-float twin in dmpkit.robot._wdls.",
    -1, methods,
};

PyMODINIT_FUNC
PyInit__wdls_kernel(void)
{
    return PyModule_Create(&module);
}
