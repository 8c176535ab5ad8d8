/* The SPD goal filter step of dmpkit.spaces in C (optional: dmpkit.spaces.spd_goal_filter_step
 * runs its numpy twin, _spd_goal_filter_step_numpy, when this module is not built).
 *
 * One call, goal_filter_step(), does for an n x n SPD space (n <= 6) what the twin does:
 *
 *   L = M diag(e^(c mu / 2)),  G = L L^T               (the moving goal, exactly symmetric)
 *   G = V diag(g) V^T,  G^-1/2 = V diag(g^-1/2) V^T,  G^1/2 = V diag(g^1/2) V^T
 *   W = G^-1/2 X G^-1/2 for the point, the start and the velocity
 *   W_x = V_x diag(l_x) V_x^T (point and start),  r = mandel(V_x diag(log l_x) V_x^T)
 *   U' = V_p ((V_p^T W' V_p) / F1) V_p^T,  F1[i][j] = exp[log l_i, log l_j]
 *
 * (the inverse of the Daleckii-Krein derivative of expm, Bhatia 1997, Eq. V.15; the first
 * divided differences as _first_divided_floats: e^a (1 - e^-(a - b)) / (a - b) through
 * expm1, e^a when a == b), gmax = max |log g|, and None when a whitened matrix is numerically
 * singular (l_min <= 1e-15 l_max) or G is not positive definite in floating point.
 *
 * The twin's eigendecompositions are LAPACK's (numpy eigh); here they are cyclic Jacobi
 * (Golub & Van Loan, "Matrix Computations", 4th ed., sec. 8.5, with Demmel & Veselic 1992's
 * stopping test), so the two agree to the rounding of the decompositions, not bit for bit:
 * tests/test_spd_kernel.py states the tolerance (relative to the largest entry, growing with
 * the condition of G and of the whitened point). Built with -ffp-contract=off as the other
 * kernels.
 *
 * Arguments: m (an n x n double buffer, any strides), mu_half (n floats, a list or tuple),
 * c (a float), point, start, velocity (n x n double buffers, any strides), out (a writable
 * C-contiguous buffer of 3 n n doubles: G, G^-1/2, G^1/2 are written there).
 * Returns (gmax, r, r0, rd) (r, r0, rd lists of n (n + 1) / 2 floats, the Mandel order of
 * dmpkit.spaces: the diagonal, then the upper triangle row by row times sqrt 2) or None.
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <math.h>
#include <string.h>

#define MAXN 6

#include "_buffers.h"
#include "_jacobi.h"

#if MAXN != JACOBI_MAX
#error "the eigensolver is sized for MAXN"
#endif

/* -- the eigensolver ------------------------------------------------------------------- */

/* All eigenvalues (e, ascending) and eigenvectors (columns of v, in the same order) of the
 * symmetric n x n matrix a (lower half read; n <= MAXN): the cyclic Jacobi method of
 * _jacobi.h (Golub & Van Loan 2013, sec. 8.5.2-8.5.3; Rutishauser's rotation; Demmel &
 * Veselic 1992, "Jacobi's method is more accurate than QR", SIAM J. Matrix Anal. Appl. 13(4):
 * the stopping test that keeps the small eigenvalues of a positive definite matrix to high
 * relative accuracy), then an insertion sort of the pairs. */
static void
jacobi_sorted(int n, const double a_in[][MAXN], double *e, double v[][MAXN])
{
    jacobi_eigen(n, (double(*)[JACOBI_MAX])a_in, e, v);
    for (int i = 1; i < n; i++) { /* insertion sort of the pairs, ascending */
        double x = e[i], col[MAXN];
        for (int r = 0; r < n; r++)
            col[r] = v[r][i];
        int j = i - 1;
        while (j >= 0 && e[j] > x) {
            e[j + 1] = e[j];
            for (int r = 0; r < n; r++)
                v[r][j + 1] = v[r][j];
            j--;
        }
        e[j + 1] = x;
        for (int r = 0; r < n; r++)
            v[r][j + 1] = col[r];
    }
}

/* -- reading and writing arguments ----------------------------------------------------- */


/* The n x n doubles of a 2-D double buffer (any strides) into out; n = 0 on entry: n is the
 * buffer's (1 to MAXN). 0, or -1 with a TypeError set. */
static int
read_mat(PyObject *obj, int *n, double out[][MAXN], const char *name)
{
    Py_buffer view;
    if (PyObject_GetBuffer(obj, &view, PyBUF_STRIDES | PyBUF_FORMAT) < 0) {
        PyErr_Clear();
        PyErr_Format(PyExc_TypeError, "%s: an n x n float64 array", name);
        return -1;
    }
    int ok = view.ndim == 2 && view.itemsize == 8 && is_double_format(view.format) &&
             view.shape[0] == view.shape[1] && view.shape[0] >= 1 && view.shape[0] <= MAXN &&
             (*n == 0 || view.shape[0] == *n);
    if (ok) {
        int k = (int)view.shape[0];
        const char *p = (const char *)view.buf;
        for (int i = 0; i < k; i++)
            for (int j = 0; j < k; j++)
                memcpy(&out[i][j], p + i * view.strides[0] + j * view.strides[1],
                       sizeof(double));
        *n = k;
    }
    PyBuffer_Release(&view);
    if (!ok) {
        PyErr_Format(PyExc_TypeError, "%s: an n x n float64 array, 1 <= n <= 6 (n of m)",
                     name);
        return -1;
    }
    return 0;
}

/* n floats of a list or tuple into out: 0, or -1 with a TypeError set */
static int
read_floats(PyObject *obj, double *out, int n)
{
    if (!(PyList_CheckExact(obj) || PyTuple_CheckExact(obj)) ||
        PySequence_Fast_GET_SIZE(obj) != n) {
        PyErr_SetString(PyExc_TypeError, "mu_half: a list or tuple of n floats");
        return -1;
    }
    PyObject **items = PySequence_Fast_ITEMS(obj);
    for (int i = 0; i < n; i++) {
        double x = PyFloat_AsDouble(items[i]);
        if (x == -1.0 && PyErr_Occurred())
            return -1;
        out[i] = x;
    }
    return 0;
}

/* the Mandel vector of the symmetric s (upper triangle read) as a new list */
static PyObject *
mandel_list(int n, double s[][MAXN])
{
    PyObject *out = PyList_New(n * (n + 1) / 2);
    if (out == NULL)
        return NULL;
    const double root2 = sqrt(2.0);
    Py_ssize_t k = 0;
    for (int i = 0; i < n; i++)
        PyList_SET_ITEM(out, k++, PyFloat_FromDouble(s[i][i]));
    for (int i = 0; i < n; i++)
        for (int j = i + 1; j < n; j++)
            PyList_SET_ITEM(out, k++, PyFloat_FromDouble(s[i][j] * root2));
    for (Py_ssize_t i = 0; i < k; i++)
        if (PyList_GET_ITEM(out, i) == NULL) {
            Py_DECREF(out);
            return NULL;
        }
    return out;
}

/* -- the step -------------------------------------------------------------------------- */

/* W = S X S (S symmetric; the lower triangle of W when lower, else all of it), as the twin's
 * (S @ X) @ S */
static void
sandwich(int n, double s[][MAXN], double x[][MAXN], double w[][MAXN], int lower)
{
    double t[MAXN][MAXN];
    for (int i = 0; i < n; i++)
        for (int j = 0; j < n; j++) {
            double acc = 0.0;
            for (int k = 0; k < n; k++)
                acc += s[i][k] * x[k][j];
            t[i][j] = acc;
        }
    for (int i = 0; i < n; i++)
        for (int j = 0; j < (lower ? i + 1 : n); j++) {
            double acc = 0.0;
            for (int k = 0; k < n; k++)
                acc += t[i][k] * s[k][j];
            w[i][j] = acc;
        }
}

/* V diag(f) V^T, upper triangle (i <= j), as the twin's (V * f) @ V^T */
static void
spectral(int n, double v[][MAXN], const double *f, double out[][MAXN])
{
    for (int i = 0; i < n; i++)
        for (int j = i; j < n; j++) {
            double acc = 0.0;
            for (int k = 0; k < n; k++)
                acc += (v[i][k] * f[k]) * v[j][k];
            out[i][j] = acc;
        }
}

/* The step of the docstring: 0, or 1 when a matrix is numerically singular (None) */
static int
step(int n, double m[][MAXN], const double *mu_half, double c, double x[][MAXN],
     double x0[][MAXN], double xd[][MAXN], double gih[3][MAXN][MAXN], double *gmax,
     double r[][MAXN], double r0[][MAXN], double rd[][MAXN])
{
    double low[MAXN][MAXN], ev[MAXN];
    for (int j = 0; j < n; j++)
        ev[j] = exp(c * mu_half[j]);
    for (int i = 0; i < n; i++)
        for (int j = 0; j < n; j++)
            low[i][j] = m[i][j] * ev[j];
    double (*g)[MAXN] = gih[0], (*ih)[MAXN] = gih[1], (*half)[MAXN] = gih[2];
    for (int i = 0; i < n; i++) /* G = L L^T, exactly symmetric */
        for (int j = 0; j <= i; j++) {
            double acc = 0.0;
            for (int k = 0; k < n; k++)
                acc += low[i][k] * low[j][k];
            g[i][j] = g[j][i] = acc;
        }
    double gl[MAXN], gv[MAXN][MAXN];
    jacobi_sorted(n, (const double(*)[MAXN])g, gl, gv);
    if (!(gl[0] > 0.0))
        return 1;
    double root[MAXN], inv_root[MAXN];
    for (int k = 0; k < n; k++) {
        root[k] = sqrt(gl[k]);
        inv_root[k] = 1.0 / root[k];
    }
    for (int i = 0; i < n; i++) /* G^-1/2, G^1/2: symmetric */
        for (int j = 0; j <= i; j++) {
            double a = 0.0, b = 0.0;
            for (int k = 0; k < n; k++) {
                a += (gv[i][k] * inv_root[k]) * gv[j][k];
                b += (gv[i][k] * root[k]) * gv[j][k];
            }
            ih[i][j] = ih[j][i] = a;
            half[i][j] = half[j][i] = b;
        }
    double wp[MAXN][MAXN], ws[MAXN][MAXN], wd[MAXN][MAXN];
    sandwich(n, ih, x, wp, 1);
    sandwich(n, ih, x0, ws, 1);
    sandwich(n, ih, xd, wd, 0);
    double lp[MAXN], vp[MAXN][MAXN], ls[MAXN], vs[MAXN][MAXN];
    jacobi_sorted(n, (const double(*)[MAXN])wp, lp, vp);
    jacobi_sorted(n, (const double(*)[MAXN])ws, ls, vs);
    if (lp[0] <= 1e-15 * lp[n - 1] || ls[0] <= 1e-15 * ls[n - 1])
        return 1;
    double logp[MAXN] = {0.0}, logs[MAXN] = {0.0}; /* (n >= 1: no warning of -O2) */
    for (int k = 0; k < n; k++) {
        logp[k] = log(lp[k]);
        logs[k] = log(ls[k]);
    }
    spectral(n, vp, logp, r);
    spectral(n, vs, logs, r0);
    /* F1[i][j] = exp[logp_i, logp_j] as _first_divided_floats (logp ascending) */
    double e[MAXN], f1[MAXN][MAXN];
    for (int i = 0; i < n; i++) {
        e[i] = exp(logp[i]);
        f1[i][i] = e[i];
        for (int j = 0; j < i; j++) {
            double d = logp[i] - logp[j];
            double val = d != 0.0 ? e[i] * (-expm1(-d) / d) : e[i];
            f1[i][j] = f1[j][i] = val;
        }
    }
    /* A = (V^T W') V, B = A / F1, U' = (V B) V^T as the twin's v @ ((v.T @ w @ v) / F1) @ v.T */
    double t[MAXN][MAXN], b[MAXN][MAXN];
    for (int i = 0; i < n; i++)
        for (int j = 0; j < n; j++) {
            double acc = 0.0;
            for (int k = 0; k < n; k++)
                acc += vp[k][i] * wd[k][j];
            t[i][j] = acc;
        }
    for (int i = 0; i < n; i++)
        for (int j = 0; j < n; j++) {
            double acc = 0.0;
            for (int k = 0; k < n; k++)
                acc += t[i][k] * vp[k][j];
            b[i][j] = acc / f1[i][j];
        }
    for (int i = 0; i < n; i++)
        for (int j = 0; j < n; j++) {
            double acc = 0.0;
            for (int k = 0; k < n; k++)
                acc += vp[i][k] * b[k][j];
            t[i][j] = acc;
        }
    for (int i = 0; i < n; i++)
        for (int j = i; j < n; j++) {
            double acc = 0.0;
            for (int k = 0; k < n; k++)
                acc += t[i][k] * vp[j][k];
            rd[i][j] = acc;
        }
    double hi = log(gl[n - 1]), lo = -log(gl[0]);
    *gmax = hi > lo ? hi : lo;
    return 0;
}

/* goal_filter_step(m, mu_half, c, point, start, velocity, out) -> (gmax, r, r0, rd) or None */
static PyObject *
goal_filter_step(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    (void)self;
    if (nargs != 7) {
        PyErr_SetString(PyExc_TypeError,
                        "goal_filter_step(m, mu_half, c, point, start, velocity, out)");
        return NULL;
    }
    int n = 0;
    double m[MAXN][MAXN], mu[MAXN], x[MAXN][MAXN], x0[MAXN][MAXN], xd[MAXN][MAXN];
    if (read_mat(args[0], &n, m, "m") < 0 || read_floats(args[1], mu, n) < 0)
        return NULL;
    double c = PyFloat_AsDouble(args[2]);
    if (c == -1.0 && PyErr_Occurred())
        return NULL;
    if (read_mat(args[3], &n, x, "point") < 0 || read_mat(args[4], &n, x0, "start") < 0 ||
        read_mat(args[5], &n, xd, "velocity") < 0)
        return NULL;
    double gih[3][MAXN][MAXN], gmax, r[MAXN][MAXN], r0[MAXN][MAXN], rd[MAXN][MAXN];
    if (step(n, m, mu, c, x, x0, xd, gih, &gmax, r, r0, rd))
        Py_RETURN_NONE;
    Py_buffer view;
    if (PyObject_GetBuffer(args[6], &view, PyBUF_WRITABLE | PyBUF_FORMAT | PyBUF_C_CONTIGUOUS) <
        0) {
        PyErr_Clear();
        PyErr_SetString(PyExc_TypeError, "out: a writable C-contiguous float64 array");
        return NULL;
    }
    if (view.len != 3 * n * n * (Py_ssize_t)sizeof(double) || !is_double_format(view.format)) {
        PyBuffer_Release(&view);
        PyErr_SetString(PyExc_TypeError, "out: 3 n n float64");
        return NULL;
    }
    double *o = (double *)view.buf;
    for (int p = 0; p < 3; p++)
        for (int i = 0; i < n; i++)
            for (int j = 0; j < n; j++)
                *o++ = gih[p][i][j];
    PyBuffer_Release(&view);
    PyObject *lr = mandel_list(n, r), *lr0 = NULL, *lrd = NULL;
    if (lr != NULL)
        lr0 = mandel_list(n, r0);
    if (lr0 != NULL)
        lrd = mandel_list(n, rd);
    if (lrd == NULL) {
        Py_XDECREF(lr);
        Py_XDECREF(lr0);
        return NULL;
    }
    PyObject *gm = PyFloat_FromDouble(gmax);
    if (gm == NULL) {
        Py_DECREF(lr);
        Py_DECREF(lr0);
        Py_DECREF(lrd);
        return NULL;
    }
    PyObject *out = PyTuple_New(4);
    if (out == NULL) {
        Py_DECREF(gm);
        Py_DECREF(lr);
        Py_DECREF(lr0);
        Py_DECREF(lrd);
        return NULL;
    }
    PyTuple_SET_ITEM(out, 0, gm);
    PyTuple_SET_ITEM(out, 1, lr);
    PyTuple_SET_ITEM(out, 2, lr0);
    PyTuple_SET_ITEM(out, 3, lrd);
    return out;
}

/* eigh(rows) -> (eigenvalues ascending, eigenvectors as rows of V): the Jacobi method (tests) */
static PyObject *
eigh(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    (void)self;
    int n = 0;
    double a[MAXN][MAXN], e[MAXN], v[MAXN][MAXN];
    if (nargs != 1) {
        PyErr_SetString(PyExc_TypeError, "eigh(a): one n x n float64 array");
        return NULL;
    }
    if (read_mat(args[0], &n, a, "a") < 0)
        return NULL;
    jacobi_sorted(n, (const double(*)[MAXN])a, e, v);
    PyObject *vals = PyList_New(n), *vecs = PyList_New(n);
    if (vals == NULL || vecs == NULL) {
        Py_XDECREF(vals);
        Py_XDECREF(vecs);
        return NULL;
    }
    for (int i = 0; i < n; i++) {
        PyList_SET_ITEM(vals, i, PyFloat_FromDouble(e[i]));
        PyObject *row = PyList_New(n);
        if (row == NULL) {
            Py_DECREF(vals);
            Py_DECREF(vecs);
            return NULL;
        }
        for (int j = 0; j < n; j++)
            PyList_SET_ITEM(row, j, PyFloat_FromDouble(v[i][j]));
        PyList_SET_ITEM(vecs, i, row);
    }
    return Py_BuildValue("(NN)", vals, vecs);
}

static PyMethodDef methods[] = {
    {"goal_filter_step", (PyCFunction)(void (*)(void))goal_filter_step, METH_FASTCALL,
     "goal_filter_step(m, mu_half, c, point, start, velocity, out) -> (gmax, r, r0, rd) or "
     "None: dmpkit.spaces.spd_goal_filter_step in one call (G, G^-1/2, G^1/2 written to out)."},
    {"eigh", (PyCFunction)(void (*)(void))eigh, METH_FASTCALL,
     "eigh(a) -> (eigenvalues ascending, rows of the eigenvector matrix): cyclic Jacobi."},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {
    PyModuleDef_HEAD_INIT,
    "dmpkit._spd_kernel",
    "The SPD goal filter step in C; numpy twin in dmpkit.spaces.",
    -1,
    methods,
    NULL,
    NULL,
    NULL,
    NULL,
};

PyMODINIT_FUNC
PyInit__spd_kernel(void)
{
    return PyModule_Create(&module);
}
