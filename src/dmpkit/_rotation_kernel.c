/* The lean steps of dmpkit's runners in C, with the output map of the rotation runners
 * (optional: without this module dmpkit.runner and dmpkit.manifold take their numpy and
 * plain-float paths, which agree with it to rounding).
 *
 * measured() is the phase-stopping step of Runner._step_measured_lists (temporal coupling,
 * see dmpkit.runner): the error e - sigma held over the step, s = 1 / (1 + alpha_px |e -
 * sigma|^2), theta += s h, the step matrix sum_p s^p C_p (6 x 7) times the inputs
 * [y, z, sigma, e - sigma, u_k, u_k+1, g*] (7 x D), u_k+1 the Hermite interpolation of the
 * input table at the new phase (Runner._forcing_floats), and sigma forgotten once
 * alpha_px |sigma|^2 < 1e-9 on a step without measurement.
 * nominal() is the nominal step of Runner.step: hom' = M3 hom (3 x 3 times 3 x D) and
 * [y; yd; ydd] = hom' + the Hermite interpolation of the combined table at the new phase.
 *
 * For a quaternion (mode 1) or pose (mode 2) runner both also do what ManifoldRunner does
 * around the step in plain floats: the measured point's tangent coordinates Log(q conj(g))
 * (the quaternion divided by its norm, which must lie in (low, high); a pose's position
 * finite; else the call returns None and the caller's own path validates) and the output
 * map (dmpkit.manifold._rotation_floats: Exp(r) g, omega = J_l(r) r', omega' = J_l(r) r'' +
 * (d/dt J_l(r)) r'), the quaternion on the hemisphere of the last one.
 *
 * The arithmetic is the twin's (tests/test_rotation_kernel.py: the plain-float functions of
 * dmpkit.spaces, dmpkit.manifold and dmpkit.runner, and the products as explicit sums in
 * this order) operation for operation; built with -ffp-contract=off (no fused multiply-adds)
 * both give the same floats.
 *
 * Arguments: numpy arrays of C-contiguous doubles (read through the buffer protocol, no
 * numpy C API), lists or tuples of floats, floats. The callers validate; this module only
 * refuses what they never pass (TypeError, ValueError).
 *   ctx (measured): [h, alpha_x, K, C (4 x 6 x 7)]; nodes (J), steps (J - 1) of the table;
 *   uin (J - 1, 4, D) and comb (J - 1, 4, 3 D): the Hermite pairs of the input and of the
 *   forced response; m3 (3, 3); hom (3, D); out, hom_out: writable (3, D).
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <math.h>
#include <string.h>

/* a NULL format (none asked or given) passes where noted: unsigned bytes would have
 * itemsize 1 */
#include "_buffers.h"
#include "_quaternion.h"

#define MAXD 16
#define CTX_C 3 /* offset of C in ctx */
#define CTX_LEN (3 + 4 * 42)

/* -- reading arguments ---------------------------------------------------------------- */


typedef struct {
    Py_buffer view;
    double *p;
    Py_ssize_t n; /* number of doubles */
    int held;
} dbuf;

/* a C-contiguous buffer of doubles (writable if asked): a memoryview (the callers keep one
 * per array they pass every step: reading it exports nothing) or any object with the buffer
 * protocol; -1 with TypeError */
static int
get_doubles(PyObject *obj, dbuf *b, int writable, const char *name)
{
    b->held = 0;
    if (PyMemoryView_Check(obj)) {
        Py_buffer *v = PyMemoryView_GET_BUFFER(obj);
        if (v->itemsize != 8 || !(v->format == NULL || is_double_format(v->format)) ||
            !PyBuffer_IsContiguous(v, 'C') || (writable && v->readonly)) {
            PyErr_Format(PyExc_TypeError, "%s must view C-contiguous%s doubles", name,
                         writable ? " writable" : "");
            return -1;
        }
        b->p = (double *)v->buf;
        b->n = v->len / 8;
        return 0;
    }
    int flags = PyBUF_C_CONTIGUOUS | PyBUF_FORMAT | (writable ? PyBUF_WRITABLE : 0);
    if (PyObject_GetBuffer(obj, &b->view, flags) < 0) {
        PyErr_Clear();
        PyErr_Format(PyExc_TypeError, "%s must be a C-contiguous%s array of doubles", name,
                     writable ? " writable" : "");
        return -1;
    }
    b->held = 1;
    if (b->view.itemsize != 8 || !(b->view.format == NULL || is_double_format(b->view.format))) {
        PyErr_Format(PyExc_TypeError, "%s must hold doubles", name);
        return -1;
    }
    b->p = (double *)b->view.buf;
    b->n = b->view.len / 8;
    return 0;
}

static void
release(dbuf *b)
{
    if (b->held)
        PyBuffer_Release(&b->view);
    b->held = 0;
}

/* read_vec that raises (a vector the caller always passes) */
static int
need_vec(PyObject *obj, double *out, Py_ssize_t n, const char *name)
{
    if (read_vec(obj, out, n) < 0) {
        PyErr_Format(PyExc_TypeError, "%s must be %zd floats", name, n);
        return -1;
    }
    return 0;
}

static int
need_float(PyObject *obj, double *out)
{
    *out = PyFloat_AsDouble(obj);
    return *out == -1.0 && PyErr_Occurred() ? -1 : 0;
}

static PyObject *
as_list(const double *v, Py_ssize_t n)
{
    PyObject *out = PyList_New(n);
    if (out == NULL)
        return NULL;
    for (Py_ssize_t k = 0; k < n; k++) {
        PyObject *item = PyFloat_FromDouble(v[k]);
        if (item == NULL) {
            Py_DECREF(out);
            return NULL;
        }
        PyList_SET_ITEM(out, k, item);
    }
    return out;
}

/* -- the table ---------------------------------------------------------------------------- */

/* bisect.bisect_right(nodes, theta) - 1, at most n_int - 1 (and at least 0: theta >= 0 =
 * nodes[0] on every call) */
static Py_ssize_t
interval(const double *nodes, Py_ssize_t len, double theta)
{
    Py_ssize_t lo = 0, hi = len;
    while (lo < hi) {
        Py_ssize_t mid = (lo + hi) / 2;
        if (theta < nodes[mid])
            hi = mid;
        else
            lo = mid + 1;
    }
    Py_ssize_t i = lo - 1;
    if (i >= len - 1)
        i = len - 2;
    if (i < 0)
        i = 0;
    return i;
}

/* the cubic Hermite weights of Runner._forcing_floats (value, slope, value, slope) */
static void
hermite(const double *nodes, const double *steps, Py_ssize_t i, double theta, double *w)
{
    double h = steps[i];
    double s = (theta - nodes[i]) / h;
    double s2 = s * s;
    double s3 = s2 * s;
    w[0] = 1 - 3 * s2 + 2 * s3;
    w[1] = (s - 2 * s2 + s3) * h;
    w[2] = 3 * s2 - 2 * s3;
    w[3] = (s3 - s2) * h;
}

/* u = sum_k w_k uin[i][k] - k_x shift (Runner._forcing_floats) */
static void
forcing(const double *nodes, const double *steps, const double *uin, Py_ssize_t len,
        Py_ssize_t n, double theta, const double *shift, double k_x, double *u)
{
    double w[4];
    Py_ssize_t i = interval(nodes, len, theta);
    hermite(nodes, steps, i, theta, w);
    const double *a = uin + i * 4 * n, *b = a + n, *c = b + n, *d = c + n;
    for (Py_ssize_t k = 0; k < n; k++)
        u[k] = w[0] * a[k] + w[1] * b[k] + w[2] * c[k] + w[3] * d[k] - k_x * shift[k];
}

/* -- rotations (dmpkit.spaces.quat_log_of_product, dmpkit.manifold._rotation_floats) ---- */

/* Exp(r) q (dmpkit.ude._exp_times) */
static void
exp_times(double rx, double ry, double rz, const double *q, double *out)
{
    double t2 = rx * rx + ry * ry + rz * rz;
    double t = sqrt(t2);
    double k = t > 1e-8 ? sin(0.5 * t) / t : 0.5 - t2 / 48;
    double aw = cos(0.5 * t), ax = k * rx, ay = k * ry, az = k * rz;
    double qw = q[0], qx = q[1], qy = q[2], qz = q[3];
    out[0] = aw * qw - ax * qx - ay * qy - az * qz;
    out[1] = aw * qx + ax * qw + ay * qz - az * qy;
    out[2] = aw * qy - ax * qz + ay * qw + az * qx;
    out[3] = aw * qz + ax * qy - ay * qx + az * qw;
}

/* J_l(r)^-1 v (dmpkit.manifold._jl_inverse_times) */
static void
jl_inverse_times(const double *r, const double *v, double *out)
{
    double rx = r[0], ry = r[1], rz = r[2];
    double vx = v[0], vy = v[1], vz = v[2];
    double t2 = rx * rx + ry * ry + rz * rz;
    double c;
    if (t2 < 1e-8)
        c = 1.0 / 12.0 + t2 / 720.0;
    else {
        double t = sqrt(t2);
        c = (1.0 - 0.5 * t / tan(0.5 * t)) / t2;
    }
    double cx = ry * vz - rz * vy, cy = rz * vx - rx * vz, cz = rx * vy - ry * vx;
    double ccx = ry * cz - rz * cy, ccy = rz * cx - rx * cz, ccz = rx * cy - ry * cx;
    out[0] = vx - 0.5 * cx + c * ccx;
    out[1] = vy - 0.5 * cy + c * ccy;
    out[2] = vz - 0.5 * cz + c * ccz;
}

/* Exp(r) g, omega, omega dot */
static void
rotation_floats(const double *r, const double *rd, const double *rdd, const double *g,
                double *q, double *omega, double *omega_dot)
{
    double rx = r[0], ry = r[1], rz = r[2];
    double vx = rd[0], vy = rd[1], vz = rd[2];
    double ux = rdd[0], uy = rdd[1], uz = rdd[2];
    double t2 = rx * rx + ry * ry + rz * rz;
    double t = sqrt(t2);
    double a, b, da, db;
    if (t < 1e-3) {
        a = 0.5 - t2 / 24;
        b = 1.0 / 6 - t2 / 120;
        da = -t / 12;
        db = -t / 60;
    }
    else {
        double c = cos(t), sn = sin(t);
        double omc = 1 - c, tms = t - sn, t3 = t2 * t;
        a = omc / t2;
        b = tms / t3;
        da = (t * sn - 2 * omc) / t3;
        db = (t * omc - 3 * tms) / (t2 * t2);
    }
    double cx = ry * vz - rz * vy, cy = rz * vx - rx * vz, cz = rx * vy - ry * vx;
    double ccx = ry * cz - rz * cy, ccy = rz * cx - rx * cz, ccz = rx * cy - ry * cx;
    double dx = ry * uz - rz * uy, dy = rz * ux - rx * uz, dz = rx * uy - ry * ux;
    double ddx = ry * dz - rz * dy, ddy = rz * dx - rx * dz, ddz = rx * dy - ry * dx;
    double ex = vy * cz - vz * cy, ey = vz * cx - vx * cz, ez = vx * cy - vy * cx;
    double rate = t > 0 ? (rx * vx + ry * vy + rz * vz) / t : 0.0;
    double ra = da * rate, rb = db * rate;
    omega[0] = vx + a * cx + b * ccx;
    omega[1] = vy + a * cy + b * ccy;
    omega[2] = vz + a * cz + b * ccz;
    omega_dot[0] = ux + a * dx + b * ddx + ra * cx + rb * ccx + b * ex;
    omega_dot[1] = uy + a * dy + b * ddy + ra * cy + rb * ccy + b * ey;
    omega_dot[2] = uz + a * dz + b * ddz + ra * cz + rb * ccz + b * ez;
    double half = 0.5 * t;
    double k = t > 1e-8 ? sin(half) / t : 0.5 - t2 / 48;
    double pw = cos(half), px = k * rx, py = k * ry, pz = k * rz;
    double gw = g[0], gx = g[1], gy = g[2], gz = g[3];
    double qw = pw * gw - px * gx - py * gy - pz * gz;
    double qx = pw * gx + px * gw + py * gz - pz * gy;
    double qy = pw * gy - px * gz + py * gw + pz * gx;
    double qz = pw * gz + px * gy - py * gx + pz * gw;
    double n = sqrt(qw * qw + qx * qx + qy * qy + qz * qz);
    q[0] = qw / n;
    q[1] = qx / n;
    q[2] = qy / n;
    q[3] = qz / n;
}

/* the rotation arguments: mode 0 (none), 1 (quaternion, D = 3), 2 (pose, D = 6) */
typedef struct {
    long mode;
    double g[4];
    double prev[4];
    int has_prev;
    double low, high;
} rot_args;

static int
read_rot(PyObject *const *args, Py_ssize_t n, rot_args *rot, int with_bounds)
{
    rot->mode = PyLong_AsLong(args[0]);
    if (rot->mode == -1 && PyErr_Occurred())
        return -1;
    if (rot->mode == 0)
        return 0;
    if (rot->mode != 1 && rot->mode != 2) {
        PyErr_SetString(PyExc_ValueError, "mode must be 0, 1 (quaternion) or 2 (pose)");
        return -1;
    }
    if (n != (rot->mode == 1 ? 3 : 6)) {
        PyErr_SetString(PyExc_ValueError, "a quaternion runner has 3, a pose runner 6 dims");
        return -1;
    }
    if (need_vec(args[1], rot->g, 4, "gq") < 0)
        return -1;
    rot->has_prev = args[2] != Py_None;
    if (rot->has_prev && need_vec(args[2], rot->prev, 4, "prev") < 0)
        return -1;
    if (with_bounds && (need_float(args[3], &rot->low) < 0 || need_float(args[4], &rot->high) < 0))
        return -1;
    return 0;
}

/* the measured point's tangent coordinates (ManifoldRunner._measured_floats): 0, or -1 when
 * the point is not a sequence of floats of the right length, its quaternion norm is outside
 * (low, high) or a pose's position is not finite (no Python error set) */
static int
measured_tangent(PyObject *obj, const rot_args *rot, double *r)
{
    double y[7];
    if (rot->mode == 2) {
        if (read_vec(obj, y, 7) < 0)
            return -1;
        double px = y[0], py = y[1], pz = y[2], qw = y[3], qx = y[4], qy = y[5], qz = y[6];
        double n = sqrt(qw * qw + qx * qx + qy * qy + qz * qz);
        if (!(rot->low < n && n < rot->high && isfinite(px + py + pz)))
            return -1;
        double q[4] = {qw / n, qx / n, qy / n, qz / n};
        r[0] = px;
        r[1] = py;
        r[2] = pz;
        quat_log_of_product(q, rot->g, r + 3);
        return 0;
    }
    if (read_vec(obj, y, 4) < 0)
        return -1;
    double qw = y[0], qx = y[1], qy = y[2], qz = y[3];
    double n = sqrt(qw * qw + qx * qx + qy * qy + qz * qz);
    if (!(rot->low < n && n < rot->high))
        return -1;
    double q[4] = {qw / n, qx / n, qy / n, qz / n};
    quat_log_of_product(q, rot->g, r);
    return 0;
}

/* item k of the tuple out: the list of v (None for v NULL); -1 on a failed allocation */
static int
put_list(PyObject *out, Py_ssize_t k, const double *v, Py_ssize_t n)
{
    PyObject *item;
    if (v == NULL) {
        item = Py_None;
        Py_INCREF(item);
    }
    else if ((item = as_list(v, n)) == NULL)
        return -1;
    PyTuple_SET_ITEM(out, k, item);
    return 0;
}

static int
put_float(PyObject *out, Py_ssize_t k, double v)
{
    PyObject *item = PyFloat_FromDouble(v);
    if (item == NULL)
        return -1;
    PyTuple_SET_ITEM(out, k, item);
    return 0;
}

/* items k.. of out: point, q, p or None, yd, ydd of the tangent sample [y; yd; ydd]
 * (ManifoldRunner._convert_floats for quaternions and poses); -1 on a failed allocation */
static int
rotation_output(const rot_args *rot, const double *y, const double *yd, const double *ydd,
                PyObject *out, Py_ssize_t k)
{
    int pose = rot->mode == 2;
    int o = pose ? 3 : 0;
    double q[4], w[3], a[3], point[7], vel[6], acc[6];
    rotation_floats(y + o, yd + o, ydd + o, rot->g, q, w, a);
    if (rot->has_prev) {
        const double *p = rot->prev;
        if (q[0] * p[0] + q[1] * p[1] + q[2] * p[2] + q[3] * p[3] < 0) {
            q[0] = -q[0];
            q[1] = -q[1];
            q[2] = -q[2];
            q[3] = -q[3];
        }
    }
    for (int k = 0; k < o; k++) {
        point[k] = y[k];
        vel[k] = yd[k];
        acc[k] = ydd[k];
    }
    for (int k = 0; k < 4; k++)
        point[o + k] = q[k];
    for (int k = 0; k < 3; k++) {
        vel[o + k] = w[k];
        acc[o + k] = a[k];
    }
    if (put_list(out, k, point, o + 4) < 0 || put_list(out, k + 1, q, 4) < 0 ||
        put_list(out, k + 2, pose ? y : NULL, 3) < 0 || put_list(out, k + 3, vel, o + 3) < 0 ||
        put_list(out, k + 4, acc, o + 3) < 0)
        return -1;
    return 0;
}

/* The phase-stopping step (Runner._step_measured_lists) on the inputs y, z, sigma (zeros
 * without one; ysig = y + sigma, NULL without one), u_k, the amplitude shift, the measured
 * tangent ym (NULL: none) and the goal, at the phase *theta: *theta and *phase after the
 * step, the rows [y, yd, ydd, z, sigma, y + sigma] in full, u_k+1 in un, *keep_sig 0 once
 * sigma is forgotten. -1 (nothing written) when |e - sigma|^2 is not finite. */
static int
measured_core(const double *ctx, const double *nodes, const double *steps, const double *uin,
              Py_ssize_t len, Py_ssize_t n, const double *y, const double *z, const double *sig,
              const double *ysig, const double *u, const double *shift, const double *ym,
              const double *goal, double gain, double *theta, double *phase,
              double full[6][MAXD], double *un, int *keep_sig)
{
    double err[MAXD], mat[42];
    if (ym != NULL) {
        const double *ref = ysig != NULL ? ysig : y;
        for (Py_ssize_t k = 0; k < n; k++)
            err[k] = ym[k] - ref[k];
    }
    else {
        for (Py_ssize_t k = 0; k < n; k++)
            err[k] = -sig[k];
    }
    double ee = 0.0;
    for (Py_ssize_t k = 0; k < n; k++)
        ee += err[k] * err[k];
    if (!isfinite(ee))
        return -1;
    const double h = ctx[0], alpha_x = ctx[1], stiffness = ctx[2];
    const double *c0 = ctx + CTX_C, *c1 = c0 + 42, *c2 = c1 + 42, *c3 = c2 + 42;
    double slow = 1.0 / (1.0 + gain * ee);
    double th = *theta + slow * h;
    double s2 = slow * slow;
    double s3 = s2 * slow;
    for (int k = 0; k < 42; k++)
        mat[k] = c0[k] + slow * c1[k] + s2 * c2[k] + s3 * c3[k];
    double ph = exp(-alpha_x * th);
    forcing(nodes, steps, uin, len, n, th, shift, stiffness * ph, un);
    const double *rows[7] = {y, z, sig, err, u, un, goal};
    for (int r = 0; r < 6; r++) {
        const double *m = mat + 7 * r;
        for (Py_ssize_t k = 0; k < n; k++) {
            double acc = m[0] * rows[0][k];
            for (int j = 1; j < 7; j++)
                acc = acc + m[j] * rows[j][k];
            full[r][k] = acc;
        }
    }
    *keep_sig = 1;
    if (ym == NULL) { /* forgotten once s is within 1e-9 of 1: the nominal path resumes */
        double ss = 0.0;
        for (Py_ssize_t k = 0; k < n; k++)
            ss += full[4][k] * full[4][k];
        *keep_sig = !(gain * ss < 1e-9);
    }
    *theta = th;
    *phase = ph;
    return 0;
}

/* -- the steps ---------------------------------------------------------------------------- */

/* measured(ctx, nodes, steps, uin, y, z, sig, ysig, u, shift, meas, goal, theta, gain, out,
 *          mode, gq, prev, low, high) */
static PyObject *
measured(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    (void)self;
    if (nargs != 20) {
        PyErr_SetString(PyExc_TypeError, "measured() takes 20 arguments");
        return NULL;
    }
    dbuf ctx = {0}, nodes = {0}, steps = {0}, uin = {0}, out = {0};
    PyObject *result = NULL;
    double y[MAXD], z[MAXD], sig[MAXD], ysig[MAXD], u[MAXD], shift[MAXD], ym[MAXD],
        goal[MAXD], un[MAXD], full[6][MAXD];
    if (get_doubles(args[0], &ctx, 0, "ctx") < 0 || get_doubles(args[1], &nodes, 0, "nodes") < 0 ||
        get_doubles(args[2], &steps, 0, "steps") < 0 || get_doubles(args[3], &uin, 0, "uin") < 0 ||
        get_doubles(args[14], &out, 1, "out") < 0)
        goto done;
    Py_ssize_t n = out.n / 3, len = nodes.n;
    if (ctx.n != CTX_LEN || n < 1 || n > MAXD || out.n != 3 * n || len < 2 ||
        steps.n < len - 1 || uin.n != (len - 1) * 4 * n) {
        PyErr_SetString(PyExc_ValueError, "measured(): inconsistent sizes");
        goto done;
    }
    rot_args rot;
    if (read_rot(args + 15, n, &rot, 1) < 0)
        goto done;
    int has_sig = args[6] != Py_None, has_meas = args[10] != Py_None;
    double theta, gain;
    if (need_vec(args[4], y, n, "y") < 0 || need_vec(args[5], z, n, "z") < 0 ||
        need_vec(args[8], u, n, "u") < 0 || need_vec(args[11], goal, n, "goal") < 0 ||
        need_float(args[12], &theta) < 0 || need_float(args[13], &gain) < 0)
        goto done;
    if (has_sig) {
        if (need_vec(args[6], sig, n, "sig") < 0 || need_vec(args[7], ysig, n, "ysig") < 0)
            goto done;
    }
    else {
        for (Py_ssize_t k = 0; k < n; k++)
            sig[k] = 0.0;
    }
    if (args[9] == Py_None) {
        for (Py_ssize_t k = 0; k < n; k++)
            shift[k] = 0.0;
    }
    else if (need_vec(args[9], shift, n, "shift") < 0)
        goto done;
    if (has_meas) {
        if (rot.mode != 0) {
            if (measured_tangent(args[10], &rot, ym) < 0) {
                result = Py_None; /* the caller's path validates the measurement */
                Py_INCREF(result);
                goto done;
            }
        }
        else if (need_vec(args[10], ym, n, "meas") < 0)
            goto done;
    }
    else if (!has_sig) {
        PyErr_SetString(PyExc_ValueError, "measured(): nothing to stop the phase with");
        goto done;
    }
    double phase;
    int keep_sig;
    if (measured_core(ctx.p, nodes.p, steps.p, uin.p, len, n, y, z, sig, has_sig ? ysig : NULL, u,
                      shift, has_meas ? ym : NULL, goal, gain, &theta, &phase, full, un,
                      &keep_sig) < 0) {
        result = Py_None; /* the general step names the bad measurement */
        Py_INCREF(result);
        goto done;
    }
    for (int r = 0; r < 3; r++)
        memcpy(out.p + r * n, full[r], sizeof(double) * (size_t)n);
    /* the tangent velocity and acceleration only as lists for mode 0 (the rotation runners
     * take the output map's) */
    int lists = rot.mode == 0;
    result = PyTuple_New(rot.mode == 0 ? 9 : 14);
    if (result == NULL)
        goto done;
    if (put_float(result, 0, theta) < 0 || put_float(result, 1, phase) < 0 ||
        put_list(result, 2, full[0], n) < 0 || put_list(result, 3, lists ? full[1] : NULL, n) < 0 ||
        put_list(result, 4, lists ? full[2] : NULL, n) < 0 || put_list(result, 5, full[3], n) < 0 ||
        put_list(result, 6, keep_sig ? full[4] : NULL, n) < 0 ||
        put_list(result, 7, full[5], n) < 0 || put_list(result, 8, un, n) < 0 ||
        (rot.mode != 0 && rotation_output(&rot, full[0], full[1], full[2], result, 9) < 0))
        Py_CLEAR(result);
done:
    release(&ctx);
    release(&nodes);
    release(&steps);
    release(&uin);
    release(&out);
    return result;
}

/* nominal(m3, comb, nodes, steps, hom, theta, alpha_x, hom_out, out, mode, gq, prev) */
static PyObject *
nominal(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    (void)self;
    if (nargs != 12) {
        PyErr_SetString(PyExc_TypeError, "nominal() takes 12 arguments");
        return NULL;
    }
    dbuf m3 = {0}, comb = {0}, nodes = {0}, steps = {0}, hom = {0}, hom_out = {0}, out = {0};
    PyObject *result = NULL;
    double theta, alpha_x, w[4];
    if (get_doubles(args[0], &m3, 0, "m3") < 0 || get_doubles(args[1], &comb, 0, "comb") < 0 ||
        get_doubles(args[2], &nodes, 0, "nodes") < 0 ||
        get_doubles(args[3], &steps, 0, "steps") < 0 || get_doubles(args[4], &hom, 0, "hom") < 0 ||
        get_doubles(args[7], &hom_out, 1, "hom_out") < 0 ||
        get_doubles(args[8], &out, 1, "out") < 0 || need_float(args[5], &theta) < 0 ||
        need_float(args[6], &alpha_x) < 0)
        goto done;
    Py_ssize_t n = hom.n / 3, len = nodes.n, n3 = 3 * n;
    if (m3.n != 9 || n < 1 || n > MAXD || hom.n != n3 || hom_out.n != n3 || out.n != n3 ||
        len < 2 || steps.n < len - 1 || comb.n != (len - 1) * 4 * n3) {
        PyErr_SetString(PyExc_ValueError, "nominal(): inconsistent sizes");
        goto done;
    }
    rot_args rot;
    if (read_rot(args + 9, n, &rot, 0) < 0)
        goto done;
    double new_hom[3 * MAXD], res[3 * MAXD];
    const double *m = m3.p, *x = hom.p;
    for (int r = 0; r < 3; r++)
        for (Py_ssize_t k = 0; k < n; k++)
            new_hom[r * n + k] =
                m[3 * r] * x[k] + m[3 * r + 1] * x[n + k] + m[3 * r + 2] * x[2 * n + k];
    Py_ssize_t i = interval(nodes.p, len, theta);
    hermite(nodes.p, steps.p, i, theta, w);
    const double *a = comb.p + i * 4 * n3, *b = a + n3, *c = b + n3, *d = c + n3;
    for (Py_ssize_t k = 0; k < n3; k++)
        res[k] = new_hom[k] + (w[0] * a[k] + w[1] * b[k] + w[2] * c[k] + w[3] * d[k]);
    memcpy(hom_out.p, new_hom, sizeof(double) * (size_t)n3);
    memcpy(out.p, res, sizeof(double) * (size_t)n3);
    double phase = exp(-alpha_x * theta);
    if (rot.mode == 0) {
        result = PyFloat_FromDouble(phase);
        goto done;
    }
    result = PyTuple_New(6);
    if (result != NULL && (put_float(result, 0, phase) < 0 ||
                           rotation_output(&rot, res, res + n, res + 2 * n, result, 1) < 0))
        Py_CLEAR(result);
done:
    release(&m3);
    release(&comb);
    release(&nodes);
    release(&steps);
    release(&hom);
    release(&hom_out);
    release(&out);
    return result;
}

/* goal(ctx, mm, nodes, steps, uin, c, gap, tq, q_out, yd_out, start_q, p_out, start_p,
 *      ptarget, pgap, amp, theta, out, mode, lean, tau, meas, sig, ysig, gain, low, high) */
static PyObject *
goal(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    (void)self;
    if (nargs != 27) {
        PyErr_SetString(PyExc_TypeError, "goal() takes 27 arguments");
        return NULL;
    }
    dbuf ctx = {0}, mm = {0}, nodes = {0}, steps = {0}, uin = {0}, out = {0};
    PyObject *result = NULL;
    double c, theta, gap[3], tq[4], q_out[4], yd_out[6], start_q[4], p_out[3], start_p[3],
        ptarget[3], pgap[3], amp[6], q[4], nq[4], r[3], rd[3], r0[3];
    double y[6], yd[6], start[6], goal_v[6], shift[6], u[6], un[6], res[18];
    if (get_doubles(args[0], &ctx, 0, "ctx") < 0 || get_doubles(args[1], &mm, 0, "mm") < 0 ||
        get_doubles(args[2], &nodes, 0, "nodes") < 0 ||
        get_doubles(args[3], &steps, 0, "steps") < 0 || get_doubles(args[4], &uin, 0, "uin") < 0 ||
        get_doubles(args[17], &out, 1, "out") < 0)
        goto done;
    Py_ssize_t n = out.n / 3, len = nodes.n;
    rot_args rot;
    if (ctx.n != CTX_LEN || mm.n != 15 || len < 2 || steps.n < len - 1 ||
        uin.n != (len - 1) * 4 * n || out.n != 3 * n) {
        PyErr_SetString(PyExc_ValueError, "goal(): inconsistent sizes");
        goto done;
    }
    PyObject *mode_args[3] = {args[18], args[7], args[8]};
    if (read_rot(mode_args, n, &rot, 0) < 0)
        goto done;
    if (rot.mode == 0) {
        PyErr_SetString(PyExc_ValueError, "goal(): mode must be 1 or 2");
        goto done;
    }
    int pose = rot.mode == 2, o = pose ? 3 : 0;
    if (need_float(args[5], &c) < 0 || need_vec(args[6], gap, 3, "gap") < 0 ||
        need_vec(args[7], tq, 4, "tq") < 0 || need_vec(args[8], q_out, 4, "q_out") < 0 ||
        need_vec(args[9], yd_out, n, "yd_out") < 0 ||
        need_vec(args[10], start_q, 4, "start_q") < 0 ||
        need_vec(args[15], amp, n, "amp") < 0 || need_float(args[16], &theta) < 0)
        goto done;
    if (pose && (need_vec(args[11], p_out, 3, "p_out") < 0 ||
                 need_vec(args[12], start_p, 3, "start_p") < 0 ||
                 need_vec(args[13], ptarget, 3, "ptarget") < 0 ||
                 need_vec(args[14], pgap, 3, "pgap") < 0))
        goto done;
    long lean = PyLong_AsLong(args[19]);
    if (lean == -1 && PyErr_Occurred())
        goto done;
    int has_meas = args[21] != Py_None, has_sig = args[22] != Py_None;
    double tau = 0.0, gain = 0.0, low = 0.0, high = 0.0, sig[6] = {0.0}, ysig[6], ym[6];
    double ys[6], zs[6], sigs[6], ysigs[6];
    if (lean) {
        if (need_float(args[20], &tau) < 0 || need_float(args[24], &gain) < 0 ||
            need_float(args[25], &low) < 0 || need_float(args[26], &high) < 0)
            goto done;
        if (has_sig && (need_vec(args[22], sig, n, "sig") < 0 ||
                        need_vec(args[23], ysig, n, "ysig") < 0))
            goto done;
        if (!has_meas && !has_sig) {
            PyErr_SetString(PyExc_ValueError, "goal(): nothing to stop the phase with");
            goto done;
        }
    }
    /* the goal filter's step (ManifoldRunner._move_rotation_goal) */
    exp_times(c * gap[0], c * gap[1], c * gap[2], tq, q);
    double qn = sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3]);
    for (int k = 0; k < 4; k++)
        nq[k] = q[k] / qn;
    quat_log_of_product(q_out, nq, r);
    jl_inverse_times(r, yd_out + o, rd);
    quat_log_of_product(start_q, nq, r0);
    for (int k = 0; k < 3; k++) {
        if (pose) {
            goal_v[k] = ptarget[k] + c * pgap[k];
            y[k] = p_out[k];
            yd[k] = yd_out[k];
            start[k] = start_p[k];
        }
        goal_v[o + k] = 0.0;
        y[o + k] = r[k];
        yd[o + k] = rd[k];
        start[o + k] = r0[k];
    }
    /* re-anchored (Runner._reanchor_moving_floats), the forcing at the current phase looked
     * up, and stepped: Runner._step_moving_lists (lean 0) or, with the measured point's
     * tangent at the new goal and sigma, Runner._step_measured_lists (lean 1) */
    for (Py_ssize_t k = 0; k < n; k++)
        shift[k] = (goal_v[k] - start[k]) - amp[k];
    rot.g[0] = nq[0];
    rot.g[1] = nq[1];
    rot.g[2] = nq[2];
    rot.g[3] = nq[3];
    rot.has_prev = 1;
    memcpy(rot.prev, q_out, sizeof q_out);
    const double h = ctx.p[0], alpha_x = ctx.p[1], stiffness = ctx.p[2];
    forcing(nodes.p, steps.p, uin.p, len, n, theta, shift, stiffness * exp(-alpha_x * theta), u);
    double phase;
    int keep_sig = 1;
    if (lean) {
        double z[6], full[6][MAXD];
        for (Py_ssize_t k = 0; k < n; k++)
            z[k] = yd[k] * tau;
        if (has_meas) {
            rot.low = low;
            rot.high = high;
            if (measured_tangent(args[21], &rot, ym) < 0) {
                result = Py_None; /* the caller's path validates the measurement */
                Py_INCREF(result);
                goto done;
            }
        }
        if (measured_core(ctx.p, nodes.p, steps.p, uin.p, len, n, y, z, sig,
                          has_sig ? ysig : NULL, u, shift, has_meas ? ym : NULL, goal_v, gain,
                          &theta, &phase, full, un, &keep_sig) < 0) {
            result = Py_None; /* the general step names the bad measurement */
            Py_INCREF(result);
            goto done;
        }
        for (int i = 0; i < 3; i++)
            memcpy(res + i * n, full[i], sizeof(double) * (size_t)n);
        memcpy(ys, full[0], sizeof ys);
        memcpy(zs, full[3], sizeof zs);
        memcpy(sigs, full[4], sizeof sigs);
        memcpy(ysigs, full[5], sizeof ysigs);
    }
    else {
        theta = theta + h;
        phase = exp(-alpha_x * theta);
        forcing(nodes.p, steps.p, uin.p, len, n, theta, shift, stiffness * phase, un);
        const double *rows[5] = {y, yd, u, un, goal_v};
        for (int i = 0; i < 3; i++) {
            const double *m = mm.p + 5 * i;
            for (Py_ssize_t k = 0; k < n; k++) {
                double acc = m[0] * rows[0][k];
                for (int j = 1; j < 5; j++)
                    acc = acc + m[j] * rows[j][k];
                res[i * n + k] = acc;
            }
        }
    }
    memcpy(out.p, res, sizeof(double) * (size_t)(3 * n));
    double new_g[7];
    for (int k = 0; k < o; k++)
        new_g[k] = goal_v[k];
    for (int k = 0; k < 4; k++)
        new_g[o + k] = nq[k];
    result = PyTuple_New(lean ? 17 : 12);
    if (result == NULL)
        goto done;
    if (put_float(result, 0, theta) < 0 || put_float(result, 1, phase) < 0 ||
        put_list(result, 2, nq, 4) < 0 || put_list(result, 3, new_g, o + 4) < 0 ||
        put_list(result, 4, goal_v, n) < 0 || put_list(result, 5, start, n) < 0 ||
        put_list(result, 6, shift, n) < 0 ||
        rotation_output(&rot, res, res + n, res + 2 * n, result, 7) < 0 ||
        (lean && (put_list(result, 12, ys, n) < 0 || put_list(result, 13, zs, n) < 0 ||
                  put_list(result, 14, keep_sig ? sigs : NULL, n) < 0 ||
                  put_list(result, 15, ysigs, n) < 0 || put_list(result, 16, un, n) < 0)))
        Py_CLEAR(result);
done:
    release(&ctx);
    release(&mm);
    release(&nodes);
    release(&steps);
    release(&uin);
    release(&out);
    return result;
}

static PyMethodDef methods[] = {
    {"measured", (PyCFunction)(void (*)(void))measured, METH_FASTCALL,
     "measured(ctx, nodes, steps, uin, y, z, sig, ysig, u, shift, meas, goal, theta, gain, "
     "out, mode, gq, prev, low, high) -> (theta, phase, y, yd, ydd, z, sigma or None, "
     "y + sigma, u_next[, point, q, p or None, yd, ydd]) or None: the lean phase-stopping "
     "step (rows 0-2 also written into out), for mode 1 or 2 from the measured point and "
     "with the output map."},
    {"nominal", (PyCFunction)(void (*)(void))nominal, METH_FASTCALL,
     "nominal(m3, comb, nodes, steps, hom, theta, alpha_x, hom_out, out, mode, gq, prev) -> "
     "phase (mode 0) or (phase, point, q, p or None, yd, ydd): the nominal step written into "
     "hom_out and out."},
    {"goal", (PyCFunction)(void (*)(void))goal, METH_FASTCALL,
     "goal(ctx, mm, nodes, steps, uin, c, gap, tq, q_out, yd_out, start_q, p_out, start_p, "
     "ptarget, pgap, amp, theta, out, mode, lean, tau, meas, sig, ysig, gain, low, high) -> "
     "(theta, phase, goal quaternion, goal point, tangent goal, start, shift, point, q, p or "
     "None, yd, ydd[, y, z, sigma or None, y + sigma, u_next]) or None: a step of the "
     "rotation goal filter (the goal at c times the first gap from the target), the state "
     "re-anchored at it and stepped (rows written into out): without feedback (lean 0) or "
     "phase stopping (lean 1, the lists after it), with the output map."},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {
    PyModuleDef_HEAD_INIT, "dmpkit._rotation_kernel",
    "The runners' lean steps and the rotation output map in C; twin in "
    "tests/test_rotation_kernel.py, numpy paths in dmpkit.runner and dmpkit.manifold.",
    -1, methods, NULL, NULL, NULL, NULL,
};

PyMODINIT_FUNC
PyInit__rotation_kernel(void)
{
    return PyModule_Create(&module);
}
