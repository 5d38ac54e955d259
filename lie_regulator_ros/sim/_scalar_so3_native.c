/*
 * Compiled plant and reference steps on SO(3): the per-sample hot path of the plant and
 * exosystem nodes (and of the sampled simulator) in C.
 *
 * Mirrors lie_regulator_ros/sim/scalar_so3.py (the reference and the fallback when this
 * module is not built) expression by expression; built with -ffp-contract=off so that no
 * FMA changes the rounding.  Only the Python C API is used (buffer protocol for arrays),
 * so building needs no numpy headers.
 *
 * rigid_body_step(R, omega, torque, dt, J, J_inv, substeps, R_out, omega_out)
 *     RKMK4 (torque held) of R' = R hat(Omega), J Omega' = -Omega x J Omega + Gamma.
 * reference_step(X, w, stacked, h, substeps, X_out, w_out)
 *     Magnus-4 of X' = hat(a(t)) X with [a(c1 h); a(c2 h); w(t + h)] = stacked @ w.
 *
 * Inputs: float64 C-contiguous buffers (numpy arrays) or sequences of floats; outputs:
 * writable float64 C-contiguous buffers of the right size.  Any other input raises
 * TypeError/ValueError naming the argument.
 */

#define PY_SSIZE_T_CLEAN
#include <Python.h>

#include <math.h>
#include <stdlib.h>
#include <string.h>

/* Read exactly n doubles from a float64 contiguous buffer or a sequence of numbers. */
static int
read_doubles(PyObject *obj, double *dst, Py_ssize_t n, const char *name)
{
    if (PyObject_CheckBuffer(obj)) {
        Py_buffer view;
        if (PyObject_GetBuffer(obj, &view, PyBUF_C_CONTIGUOUS | PyBUF_FORMAT) == 0) {
            int ok = view.itemsize == 8 && view.format != NULL
                && (strcmp(view.format, "d") == 0 || strcmp(view.format, "<d") == 0
                    || strcmp(view.format, "=d") == 0)
                && view.len == n * 8;
            if (ok) {
                memcpy(dst, view.buf, (size_t)n * sizeof(double));
            }
            PyBuffer_Release(&view);
            if (ok) {
                return 1;
            }
        } else {
            PyErr_Clear();
        }
    }
    PyObject *seq = PySequence_Fast(obj, "");
    if (seq == NULL) {
        PyErr_Format(PyExc_TypeError, "%s: expected %zd floats", name, n);
        return 0;
    }
    if (PySequence_Fast_GET_SIZE(seq) != n) {
        PyErr_Format(PyExc_ValueError, "%s: expected %zd floats, got %zd", name, n,
                     PySequence_Fast_GET_SIZE(seq));
        Py_DECREF(seq);
        return 0;
    }
    PyObject **items = PySequence_Fast_ITEMS(seq);
    for (Py_ssize_t i = 0; i < n; i++) {
        dst[i] = PyFloat_AsDouble(items[i]);
        if (dst[i] == -1.0 && PyErr_Occurred()) {
            Py_DECREF(seq);
            PyErr_Format(PyExc_TypeError, "%s: item %zd is not a number", name, i);
            return 0;
        }
    }
    Py_DECREF(seq);
    return 1;
}

/* Write n doubles into a writable float64 C-contiguous buffer of exactly that size. */
static int
write_doubles(PyObject *obj, const double *src, Py_ssize_t n, const char *name)
{
    Py_buffer view;
    if (PyObject_GetBuffer(obj, &view, PyBUF_C_CONTIGUOUS | PyBUF_FORMAT | PyBUF_WRITABLE)
            != 0) {
        PyErr_Clear();
        PyErr_Format(PyExc_TypeError, "%s: expected a writable float64 array", name);
        return 0;
    }
    int ok = view.itemsize == 8 && view.format != NULL && strchr(view.format, 'd') != NULL
        && view.len == n * 8;
    if (ok) {
        memcpy(view.buf, src, (size_t)n * sizeof(double));
    } else {
        PyErr_Format(PyExc_ValueError, "%s: expected a float64 array of %zd items", name, n);
    }
    PyBuffer_Release(&view);
    return ok;
}

/* exp(hat(t)), row-major (scalar_so3.rexp). */
static void
rexp(double t0, double t1, double t2, double *e)
{
    double half = 0.5 * sqrt(t0 * t0 + t1 * t1 + t2 * t2);
    double q = half > 1e-8 ? sin(half) / half : 1.0 - half * half / 6.0;
    double a = q * cos(half);
    double b = 0.5 * q * q;
    e[0] = 1.0 - b * (t1 * t1 + t2 * t2);
    e[1] = b * t0 * t1 - a * t2;
    e[2] = b * t0 * t2 + a * t1;
    e[3] = b * t0 * t1 + a * t2;
    e[4] = 1.0 - b * (t0 * t0 + t2 * t2);
    e[5] = b * t1 * t2 - a * t0;
    e[6] = b * t0 * t2 - a * t1;
    e[7] = b * t1 * t2 + a * t0;
    e[8] = 1.0 - b * (t0 * t0 + t1 * t1);
}

/* out = r e (3x3 row-major; out may not alias r or e) (scalar_so3.mul). */
static void
mul(const double *r, const double *e, double *out)
{
    for (int i = 0; i < 3; i++) {
        const double *ri = r + 3 * i;
        for (int j = 0; j < 3; j++) {
            out[3 * i + j] = ri[0] * e[j] + ri[1] * e[3 + j] + ri[2] * e[6 + j];
        }
    }
}

/* xi + 1/2 th x xi + 1/12 th x (th x xi) (scalar_so3.dexpinv). */
static void
dexpinv(const double *a, const double *x, double *out)
{
    double c0 = a[1] * x[2] - a[2] * x[1];
    double c1 = a[2] * x[0] - a[0] * x[2];
    double c2 = a[0] * x[1] - a[1] * x[0];
    double d0 = a[1] * c2 - a[2] * c1;
    double d1 = a[2] * c0 - a[0] * c2;
    double d2 = a[0] * c1 - a[1] * c0;
    out[0] = x[0] + 0.5 * c0 + d0 / 12.0;
    out[1] = x[1] + 0.5 * c1 + d1 / 12.0;
    out[2] = x[2] + 0.5 * c2 + d2 / 12.0;
}

/* (Gamma - Omega x J^T Omega) J^-T (RigidBodyStepper._omega_dot). */
static void
omega_dot(const double *o, const double *g, const double *j, const double *ji, double *out)
{
    double jo0 = o[0] * j[0] + o[1] * j[3] + o[2] * j[6];
    double jo1 = o[0] * j[1] + o[1] * j[4] + o[2] * j[7];
    double jo2 = o[0] * j[2] + o[1] * j[5] + o[2] * j[8];
    double x0 = g[0] - (o[1] * jo2 - o[2] * jo1);
    double x1 = g[1] - (o[2] * jo0 - o[0] * jo2);
    double x2 = g[2] - (o[0] * jo1 - o[1] * jo0);
    out[0] = x0 * ji[0] + x1 * ji[3] + x2 * ji[6];
    out[1] = x0 * ji[1] + x1 * ji[4] + x2 * ji[7];
    out[2] = x0 * ji[2] + x1 * ji[5] + x2 * ji[8];
}

static PyObject *
rigid_body_step(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    (void)self;
    if (nargs != 9) {
        PyErr_SetString(PyExc_TypeError, "rigid_body_step: expected 9 arguments (R, omega, "
                        "torque, dt, J, J_inv, substeps, R_out, omega_out)");
        return NULL;
    }
    double R[9], o[3], g[3], j[9], ji[9];
    if (!read_doubles(args[0], R, 9, "R") || !read_doubles(args[1], o, 3, "omega")
            || !read_doubles(args[2], g, 3, "torque") || !read_doubles(args[4], j, 9, "J")
            || !read_doubles(args[5], ji, 9, "J_inv")) {
        return NULL;
    }
    double dt = PyFloat_AsDouble(args[3]);
    if (dt == -1.0 && PyErr_Occurred()) {
        return NULL;
    }
    long n = PyLong_AsLong(args[6]);
    if (n == -1 && PyErr_Occurred()) {
        return NULL;
    }
    if (!(dt > 0.0 && isfinite(dt)) || n < 1) {
        PyErr_Format(PyExc_ValueError, "rigid_body_step: need dt > 0 finite and substeps >= 1"
                     " (got %R, %ld)", args[3], n);
        return NULL;
    }
    double h = dt / (double)n, hh = 0.5 * h, hs = h / 6.0;
    double k1[3], k2[3], k3[3], k4[3], w2[3], w3[3], w4[3], d2[3], d3[3], d4[3], th[3];
    double e[9], Rn[9];
    for (long s = 0; s < n; s++) {
        omega_dot(o, g, j, ji, k1);
        for (int i = 0; i < 3; i++) {
            th[i] = hh * o[i];
            w2[i] = o[i] + hh * k1[i];
        }
        omega_dot(w2, g, j, ji, k2);
        dexpinv(th, w2, d2);
        for (int i = 0; i < 3; i++) {
            th[i] = hh * d2[i];
            w3[i] = o[i] + hh * k2[i];
        }
        omega_dot(w3, g, j, ji, k3);
        dexpinv(th, w3, d3);
        for (int i = 0; i < 3; i++) {
            th[i] = h * d3[i];
            w4[i] = o[i] + h * k3[i];
        }
        omega_dot(w4, g, j, ji, k4);
        dexpinv(th, w4, d4);
        double t[3];
        for (int i = 0; i < 3; i++) {
            t[i] = hs * (o[i] + 2.0 * (d2[i] + d3[i]) + d4[i]);
        }
        rexp(t[0], t[1], t[2], e);
        mul(R, e, Rn);
        memcpy(R, Rn, sizeof R);
        for (int i = 0; i < 3; i++) {
            o[i] = o[i] + hs * (k1[i] + 2.0 * (k2[i] + k3[i]) + k4[i]);
        }
    }
    if (!write_doubles(args[7], R, 9, "R_out") || !write_doubles(args[8], o, 3, "omega_out")) {
        return NULL;
    }
    Py_RETURN_NONE;
}

static PyObject *
reference_step(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    (void)self;
    if (nargs != 7) {
        PyErr_SetString(PyExc_TypeError, "reference_step: expected 7 arguments (X, w, "
                        "stacked, h, substeps, X_out, w_out)");
        return NULL;
    }
    Py_ssize_t m = PyObject_Length(args[1]);
    if (m < 0) {
        PyErr_Clear();
        PyErr_SetString(PyExc_TypeError, "w: expected a vector of floats");
        return NULL;
    }
    double X[9], Xn[9], e[9];
    double *buf = PyMem_Malloc(sizeof(double) * (size_t)(2 * m + (6 + m) * m + 6));
    if (buf == NULL) {
        return PyErr_NoMemory();
    }
    double *w = buf, *out = buf + m, *stacked = buf + 2 * m + 6;
    PyObject *result = NULL;
    if (!read_doubles(args[0], X, 9, "X") || !read_doubles(args[1], w, m, "w")
            || !read_doubles(args[2], stacked, (6 + m) * m, "stacked")) {
        goto done;
    }
    double h = PyFloat_AsDouble(args[3]);
    if (h == -1.0 && PyErr_Occurred()) {
        goto done;
    }
    long n = PyLong_AsLong(args[4]);
    if (n == -1 && PyErr_Occurred()) {
        goto done;
    }
    if (!isfinite(h) || n < 1) {
        PyErr_Format(PyExc_ValueError, "reference_step: need h finite and substeps >= 1 "
                     "(got %R, %ld)", args[3], n);
        goto done;
    }
    const double c = sqrt(3.0) / 12.0 * h * h, hh = 0.5 * h;
    for (long s = 0; s < n; s++) {
        for (Py_ssize_t r = 0; r < 6 + m; r++) {
            const double *row = stacked + r * m;
            double acc = 0.0;
            for (Py_ssize_t k = 0; k < m; k++) {
                acc += row[k] * w[k];
            }
            out[r] = acc;
        }
        const double *p = out, *q = out + 3;
        rexp(hh * (p[0] + q[0]) + c * (q[1] * p[2] - q[2] * p[1]),
             hh * (p[1] + q[1]) + c * (q[2] * p[0] - q[0] * p[2]),
             hh * (p[2] + q[2]) + c * (q[0] * p[1] - q[1] * p[0]), e);
        mul(e, X, Xn);
        memcpy(X, Xn, sizeof X);
        memcpy(w, out + 6, sizeof(double) * (size_t)m);
    }
    if (write_doubles(args[5], X, 9, "X_out") && write_doubles(args[6], w, m, "w_out")) {
        Py_INCREF(Py_None);
        result = Py_None;
    }
done:
    PyMem_Free(buf);
    return result;
}

static PyMethodDef methods[] = {
    {"rigid_body_step", (PyCFunction)(void (*)(void))rigid_body_step, METH_FASTCALL,
     "rigid_body_step(R, omega, torque, dt, J, J_inv, substeps, R_out, omega_out): RKMK4 "
     "of the rigid body with the torque held (see scalar_so3.RigidBodyStepper.step)."},
    {"reference_step", (PyCFunction)(void (*)(void))reference_step, METH_FASTCALL,
     "reference_step(X, w, stacked, h, substeps, X_out, w_out): Magnus-4 steps of the "
     "exosystem (see components.ReferenceGenerator.advance)."},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {
    PyModuleDef_HEAD_INIT, "_scalar_so3_native",
    "Compiled SO(3) plant and reference steps (see scalar_so3.py).", -1, methods,
    NULL, NULL, NULL, NULL,
};

PyMODINIT_FUNC
PyInit__scalar_so3_native(void)
{
    return PyModule_Create(&module);
}
