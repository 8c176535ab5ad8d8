/* Argument readers shared by dmpkit's compiled kernels (dmpkit._spd_kernel,
 * dmpkit._rotation_kernel, dmpkit.robot._wdls_kernel): one copy, included by each after
 * Python.h (static inline, so each module holds its own copy and an unused one warns not). */
#ifndef DMPKIT_BUFFERS_H
#define DMPKIT_BUFFERS_H

#include <string.h>

static inline int
is_double_format(const char *f)
{
    if (f == NULL)
        return 0;
    if (f[0] == '@' || f[0] == '=' || f[0] == '<')
        f++;
    return f[0] == 'd' && f[1] == '\0';
}

/* n doubles from a 1-D buffer (any stride) or a list/tuple of numbers; 0, or -1 when the
 * object is not that (no Python error left set). */
static inline int
read_vec(PyObject *obj, double *out, Py_ssize_t n)
{
    if (PyList_CheckExact(obj) || PyTuple_CheckExact(obj)) {
        Py_ssize_t len = PySequence_Fast_GET_SIZE(obj);
        if (len != n)
            return -1;
        PyObject **items = PySequence_Fast_ITEMS(obj);
        for (Py_ssize_t i = 0; i < n; i++) {
            PyObject *it = items[i];
            double v;
            if (PyFloat_CheckExact(it))
                v = PyFloat_AS_DOUBLE(it);
            else {
                v = PyFloat_AsDouble(it);
                if (v == -1.0 && PyErr_Occurred()) {
                    PyErr_Clear();
                    return -1;
                }
            }
            out[i] = v;
        }
        return 0;
    }
    Py_buffer view;
    if (PyObject_GetBuffer(obj, &view, PyBUF_STRIDES | PyBUF_FORMAT) < 0) {
        PyErr_Clear();
        return -1;
    }
    int ok = view.ndim == 1 && view.shape[0] == n && view.itemsize == 8 &&
             is_double_format(view.format);
    if (ok) {
        const char *p = (const char *)view.buf;
        Py_ssize_t st = view.strides[0];
        for (Py_ssize_t i = 0; i < n; i++)
            memcpy(&out[i], p + i * st, sizeof(double));
    }
    PyBuffer_Release(&view);
    return ok ? 0 : -1;
}

#endif
