/* Compiled control-step kernels of dmpkit (optional: every function here has a plain-Python
 * twin that dmpkit uses when this module is not built).
 *
 * The obstacle terms are the plain-float loops of dmpkit.couplings
 * (ObstacleAvoidance._few, PotentialField._few), operation for operation, so that both give
 * the same floats (built with -ffp-contract=off: no fused multiply-adds the Python code does
 * not make). Obstacles come as one bytes object of M rows (o_1, ..., o_D, r) of doubles, the
 * state as sequences of D floats; the result is a tuple of D floats.
 *
 * Steering angle (Hoffmann et al. 2009; Pastor et al. 2009, Eq. 6, angle to the surface):
 *   p = gamma * (v * sum_j w_j (d_j^T v) - |v|^2 sum_j w_j d_j),
 *   w_j = phi_j exp(-(beta max(phi_j - alpha_j, 0) + max(|d_j| - r_j, 0) / scale))
 *         / (|d_j| |v| sin phi_j).
 * Potential field (Park et al. 2008, heading to the surface; 1 / p continued by its tangent
 * below the gap g, so that the term is bounded inside and near a sphere): see PotentialField.
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <math.h>

#define HALF_PI 1.5707963267948966

static int
read_vector(PyObject *seq, double *out, Py_ssize_t n, const char *name)
{
    PyObject *fast = PySequence_Fast(seq, name);
    if (fast == NULL)
        return -1;
    if (PySequence_Fast_GET_SIZE(fast) != n) {
        PyErr_Format(PyExc_ValueError, "%s must have %zd numbers", name, n);
        Py_DECREF(fast);
        return -1;
    }
    PyObject **items = PySequence_Fast_ITEMS(fast);
    for (Py_ssize_t k = 0; k < n; k++) {
        double value = PyFloat_CheckExact(items[k]) ? PyFloat_AS_DOUBLE(items[k])
                                                     : PyFloat_AsDouble(items[k]);
        if (value == -1.0 && PyErr_Occurred()) {
            Py_DECREF(fast);
            return -1;
        }
        out[k] = value;
    }
    Py_DECREF(fast);
    return 0;
}

static Py_ssize_t
read_rows(PyObject *rows, const double **data, Py_ssize_t width)
{
    if (!PyBytes_CheckExact(rows)) {
        PyErr_SetString(PyExc_TypeError, "rows must be bytes of packed doubles");
        return -1;
    }
    Py_ssize_t size = PyBytes_GET_SIZE(rows);
    if (size % (Py_ssize_t)(width * sizeof(double)) != 0) {
        PyErr_SetString(PyExc_ValueError, "rows do not hold whole obstacles");
        return -1;
    }
    *data = (const double *)PyBytes_AS_STRING(rows);
    return size / (Py_ssize_t)(width * sizeof(double));
}

static PyObject *
as_tuple(const double *values, Py_ssize_t n)
{
    PyObject *out = PyTuple_New(n);
    if (out == NULL)
        return NULL;
    for (Py_ssize_t k = 0; k < n; k++) {
        PyObject *item = PyFloat_FromDouble(values[k]);
        if (item == NULL) {
            Py_DECREF(out);
            return NULL;
        }
        PyTuple_SET_ITEM(out, k, item);
    }
    return out;
}

/* One steering-angle evaluation: out = gamma * (cv v - |v|^2 c) over rows [0, m). */
/* params: gamma, beta, inv_scale */
static void
steering_core(int n, const double *y, const double *vin, double tau, const double *rows,
              Py_ssize_t m, const double *params, double *out)
{
    double gamma = params[0], beta = params[1], inv_scale = params[2];
    double v[3] = {0.0, 0.0, 0.0}, c[3] = {0.0, 0.0, 0.0}, d[3];
    double speed2 = 0.0, cv = 0.0;
    for (int k = 0; k < n; k++) {
        v[k] = vin[k] * tau;
    }
    /* sums in the order of the Python loop: v0*v0 + v1*v1 (+ v2*v2) */
    speed2 = v[0] * v[0] + v[1] * v[1];
    if (n == 3)
        speed2 = speed2 + v[2] * v[2];
    double speed = sqrt(speed2);
    for (Py_ssize_t j = 0; j < m; j++) {
        const double *row = rows + j * (n + 1);
        double dist2 = 0.0, proj = 0.0;
        for (int k = 0; k < n; k++)
            d[k] = row[k] - y[k];
        dist2 = d[0] * d[0] + d[1] * d[1];
        proj = d[0] * v[0] + d[1] * v[1];
        if (n == 3) {
            dist2 = dist2 + d[2] * d[2];
            proj = proj + d[2] * v[2];
        }
        double radius = row[n];
        double dist = sqrt(dist2);
        double ds = dist * speed;
        if (ds < 1e-12)
            continue;
        double cosv = proj / ds;
        double sin2 = 1.0 - cosv * cosv;
        if (sin2 < 1e-24)
            continue;
        double phi = acos(cosv);
        double alpha, expo;
        if (radius < dist) {
            alpha = asin(radius / dist);
            expo = (dist - radius) * inv_scale;
        }
        else {
            alpha = HALF_PI;
            expo = 0.0;
        }
        if (phi > alpha)
            expo += beta * (phi - alpha);
        double w = phi * exp(-expo) / (ds * sqrt(sin2));
        cv += w * proj;
        for (int k = 0; k < n; k++)
            c[k] += w * d[k];
    }
    for (int k = 0; k < n; k++)
        out[k] = gamma * (cv * v[k] - speed2 * c[k]);
}

/* One potential-field evaluation for the velocity tau * vin over rows [0, m) into out. */
/* params: strength, beta, gap (PotentialField.min_gap, > 0) */
static void
potential_core(int n, const double *y, const double *vin, double tau, const double *rows,
               Py_ssize_t m, const double *params, double *out)
{
    double strength = params[0], beta = params[1], gap = params[2];
    double inv_gap2 = 1.0 / (gap * gap);
    double v[3] = {0.0, 0.0, 0.0}, u[3], d[3], e[3] = {0.0, 0.0, 0.0};
    double pw = beta - 1.0;
    for (int k = 0; k < n; k++) {
        v[k] = vin[k] * tau;
        out[k] = 0.0;
    }
    double speed2 = v[0] * v[0] + v[1] * v[1];
    if (n == 3)
        speed2 = speed2 + v[2] * v[2];
    double speed = sqrt(speed2);
    if (speed < 1e-12)
        return;
    double inv = 1.0 / speed;
    for (int k = 0; k < n; k++)
        u[k] = v[k] * inv;
    double cu = 0.0;
    for (Py_ssize_t j = 0; j < m; j++) {
        const double *row = rows + j * (n + 1);
        double radius = row[n];
        for (int k = 0; k < n; k++)
            d[k] = y[k] - row[k];
        double du = d[0] * u[0] + d[1] * u[1];
        if (n == 3)
            du = du + d[2] * u[2];
        if (du >= radius && radius > 0.0)
            continue;
        double dist2 = d[0] * d[0] + d[1] * d[1];
        if (n == 3)
            dist2 = dist2 + d[2] * d[2];
        double dist = sqrt(dist2);
        if (dist < 1e-12)
            continue;
        double ct = -du / dist;
        ct = ct < -1.0 ? -1.0 : ct > 1.0 ? 1.0 : ct;
        double st = sqrt(1.0 - ct * ct);
        double p = dist - radius; /* gap to the surface, negative inside */
        int near = p < gap;       /* in the band below the smallest gap, or inside */
        double dd = near ? radius + gap : dist;
        double sa = radius / dd;
        double ca = sqrt(1.0 - sa * sa);
        double sp = st * ca - ct * sa;
        double cp;
        if (sp > 0.0) {
            cp = ct * ca + st * sa;
            if (cp <= 0.0)
                continue;
        }
        else {
            sp = 0.0;
            cp = 1.0;
        }
        double cpb = pow(cp, pw);
        double a_e;
        if (near) { /* 1 / p continued by its tangent at the band's edge */
            double h = (gap + gap - p) * inv_gap2;
            a_e = cpb * cp * inv_gap2;
            if (sp > 0.0 && st > 1e-12) {
                double a_u = beta * cpb * sp * h / (dd * st);
                cu += a_u;
                a_e += a_u * ct;
                a_e += a_u * st * sa / ca;
            }
        }
        else {
            a_e = cpb * cp / (p * p);
            if (sp > 0.0 && st > 1e-12) {
                double a_u = beta * cpb * sp / (p * dist * st);
                cu += a_u;
                a_e += a_u * ct;
                a_e += a_u * st * sa / ca;
            }
        }
        a_e /= dist;
        for (int k = 0; k < n; k++)
            e[k] += a_e * d[k];
    }
    double gain = strength * speed;
    for (int k = 0; k < n; k++)
        out[k] = gain * (cu * u[k] + e[k]);
}

typedef void (*obstacle_core)(int, const double *, const double *, double, const double *,
                              Py_ssize_t, const double *, double *);

/* The calling convention of both terms: (y, yd, tau, rows, p_1, ..., p_np[, velocities]),
 * the term of `core` over all obstacles, or with velocities the sum, obstacle by obstacle,
 * of each one's term on the velocity relative to it (tau (yd - v_j)). */
static PyObject *
obstacle_term(obstacle_core core, int n_params, const char *name, PyObject *const *args,
              Py_ssize_t nargs)
{
    if (nargs != 4 + n_params && nargs != 5 + n_params) {
        PyErr_Format(PyExc_TypeError, "%s takes %d or %d arguments", name, 4 + n_params,
                     5 + n_params);
        return NULL;
    }
    Py_ssize_t n = PyObject_Length(args[0]);
    if (n < 0)
        return NULL;
    if (n != 2 && n != 3) {
        PyErr_SetString(PyExc_ValueError, "y must have 2 or 3 numbers");
        return NULL;
    }
    double y[3], yd[3], out[3] = {0.0, 0.0, 0.0}, params[3];
    if (read_vector(args[0], y, n, "y") < 0 || read_vector(args[1], yd, n, "yd") < 0)
        return NULL;
    double tau = PyFloat_AsDouble(args[2]);
    for (int k = 0; k < n_params; k++)
        params[k] = PyFloat_AsDouble(args[4 + k]);
    if (PyErr_Occurred())
        return NULL;
    const double *rows;
    Py_ssize_t m = read_rows(args[3], &rows, n + 1);
    if (m < 0)
        return NULL;
    PyObject *velocities = nargs == 5 + n_params ? args[4 + n_params] : Py_None;
    if (velocities == Py_None) {
        core((int)n, y, yd, tau, rows, m, params, out);
        return as_tuple(out, n);
    }
    const double *vel;
    Py_ssize_t mv = read_rows(velocities, &vel, n);
    if (mv < 0)
        return NULL;
    if (mv != m) {
        PyErr_SetString(PyExc_ValueError, "one velocity per obstacle");
        return NULL;
    }
    for (Py_ssize_t j = 0; j < m; j++) {
        double rel[3], term[3];
        for (int k = 0; k < n; k++)
            rel[k] = yd[k] - vel[j * n + k];
        core((int)n, y, rel, tau, rows + j * (n + 1), 1, params, term);
        for (int k = 0; k < n; k++)
            out[k] = j == 0 ? term[k] : out[k] + term[k];
    }
    return as_tuple(out, n);
}

/* steering(y, yd, tau, rows, gamma, beta, inv_scale[, velocities]) -> tuple of D floats */
static PyObject *
steering(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    (void)self;
    return obstacle_term(steering_core, 3, "steering", args, nargs);
}

/* potential(y, yd, tau, rows, strength, beta, gap[, velocities]) -> tuple of D floats */
static PyObject *
potential(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    (void)self;
    return obstacle_term(potential_core, 3, "potential", args, nargs);
}

static PyMethodDef methods[] = {
    {"steering", (PyCFunction)(void (*)(void))steering, METH_FASTCALL,
     "steering(y, yd, tau, rows, gamma, beta, inv_scale[, velocities]): the steering-angle "
     "obstacle term for the velocity tau * yd (tau * (yd - velocity_j) for moving "
     "obstacles), a tuple of D floats."},
    {"potential", (PyCFunction)(void (*)(void))potential, METH_FASTCALL,
     "potential(y, yd, tau, rows, strength, beta, gap[, velocities]): the dynamic potential field "
     "term for the velocity tau * yd (tau * (yd - velocity_j) for moving obstacles), a tuple "
     "of D floats."},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {
    PyModuleDef_HEAD_INIT, "dmpkit._kernels",
    "Compiled control-step kernels (obstacle terms); plain-Python twins in dmpkit.couplings.",
    -1, methods, NULL, NULL, NULL, NULL,
};

PyMODINIT_FUNC
PyInit__kernels(void)
{
    return PyModule_Create(&module);
}
