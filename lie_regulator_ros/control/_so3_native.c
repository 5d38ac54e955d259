/*
 * Compiled SO(3) regulator step: the hot path of SampledRegulator.step in C.
 *
 * One call of Kernel.step(state, y, rate, dt) does what SampledRegulator._kernel_step does
 * with the pure-Python SO3Kernel (lie_regulator_ros/control/so3_kernel.py, the reference
 * and fallback): gyro attitude propagation (zoh or coning), the SO(3) law (Proposition 3
 * backstepping with the LAW_COEFFICIENTS of the chosen law, or Proposition 2 kinematic),
 * the exact ZOH internal-model update delta+ = Phi delta + 2 Psi C^T beta, the command
 * prediction, the per-axis saturation / anti-windup, and it builds the returned
 * (command, RegulatorState, StepInfo) directly.
 *
 * It returns None, and SampledRegulator then runs the Python kernel, whenever the Python
 * kernel has to decide: inputs that are not float64 ndarrays of the expected shapes (lists,
 * other dtypes), a non-float dt, and non-finite law outputs (the hold).  So every case
 * this file does not cover is, by construction, the reference behaviour.
 *
 * The arithmetic mirrors so3_kernel.py expression by expression (same operand order);
 * build with -ffp-contract=off so that no FMA changes the rounding.  Only the two small
 * matrix-vector products differ from numpy's BLAS summation order (relative 1e-16).
 */

#define PY_SSIZE_T_CLEAN
#include <Python.h>

#ifndef NPY_NO_DEPRECATED_API
#define NPY_NO_DEPRECATED_API NPY_1_7_API_VERSION
#endif
#include <numpy/arrayobject.h>

#include <math.h>
#include <string.h>

typedef struct {
    PyObject_HEAD
    int backstepping;
    int coning;
    int linear_prediction;
    int anti_windup;
    int has_limit;
    double c_sigma, c_gamma, c_beta;
    double k_p, k_i, k_d;
    double J[9];          /* controller inertia, row-major */
    double cc[9];         /* 2 C C^T, row-major */
    double limit[3];
    Py_ssize_t nu;        /* number of measured directions */
    Py_ssize_t m;         /* internal-model state dimension */
    double *refs;         /* nu x 4: weight, y_ref (3) */
    PyObject *matrices;   /* callable dt -> (stacked (6+m, m), G (m, 3)) */
    PyObject *state_type; /* RegulatorState */
    PyObject *info_type;  /* StepInfo */
    /* per-dt cache: C-contiguous float64 copies of matrices(dt) */
    double cached_dt;
    PyObject *stacked;
    PyObject *G;
} Kernel;

/* interned attribute names and constants, created at module init */
static PyObject *s_delta, *s_attitude, *s_last_rate, *s_steps, *s_last_command;
static PyObject *s_cost, *s_rate_error, *s_omega_c, *s_saturated, *s_held;
static PyObject *empty_tuple, *one;

/*
 * Read a float64 ndarray of exactly the given shape (ndim 1 or 2, any strides) into out.
 * Return 1 on success, 0 if obj is not such an array (the caller then falls back).
 */
static int
read_array(PyObject *obj, int ndim, npy_intp d0, npy_intp d1, double *out)
{
    if (!PyArray_Check(obj)) {
        return 0;
    }
    PyArrayObject *a = (PyArrayObject *)obj;
    if (PyArray_TYPE(a) != NPY_DOUBLE || !PyArray_ISNOTSWAPPED(a) || PyArray_NDIM(a) != ndim) {
        return 0;
    }
    const npy_intp *shape = PyArray_DIMS(a);
    const npy_intp *strides = PyArray_STRIDES(a);
    const char *base = PyArray_BYTES(a);
    if (shape[0] != d0 || (ndim == 2 && shape[1] != d1)) {
        return 0;
    }
    if (ndim == 1) {
        for (npy_intp i = 0; i < d0; i++) {
            memcpy(out + i, base + i * strides[0], sizeof(double));
        }
    } else {
        for (npy_intp i = 0; i < d0; i++) {
            for (npy_intp j = 0; j < d1; j++) {
                memcpy(out + i * d1 + j, base + i * strides[0] + j * strides[1],
                       sizeof(double));
            }
        }
    }
    return 1;
}

/* New 1-d (or 2-d when d1 > 0) float64 array holding a copy of data. */
static PyObject *
new_array(const double *data, npy_intp d0, npy_intp d1)
{
    npy_intp dims[2] = {d0, d1};
    PyObject *a = PyArray_SimpleNew(d1 > 0 ? 2 : 1, dims, NPY_DOUBLE);
    if (a != NULL) {
        memcpy(PyArray_DATA((PyArrayObject *)a), data,
               (size_t)(d0 * (d1 > 0 ? d1 : 1)) * sizeof(double));
    }
    return a;
}

/* Read n floats from a Python sequence into out; -1 with an exception on failure. */
static int
read_doubles(PyObject *seq, Py_ssize_t n, double *out, const char *name)
{
    PyObject *fast = PySequence_Fast(seq, name);
    if (fast == NULL) {
        return -1;
    }
    if (PySequence_Fast_GET_SIZE(fast) != n) {
        PyErr_Format(PyExc_ValueError, "%s: expected %zd values, got %zd", name, n,
                     PySequence_Fast_GET_SIZE(fast));
        Py_DECREF(fast);
        return -1;
    }
    for (Py_ssize_t i = 0; i < n; i++) {
        out[i] = PyFloat_AsDouble(PySequence_Fast_GET_ITEM(fast, i));
        if (out[i] == -1.0 && PyErr_Occurred()) {
            Py_DECREF(fast);
            return -1;
        }
    }
    Py_DECREF(fast);
    return 0;
}

/*
 * Make self->stacked / self->G the matrices of period dt (one Python call per new dt;
 * the regulator's period is constant, so this is a compare in the steady state).
 */
static int
ensure_matrices(Kernel *self, PyObject *dt_obj, double dt)
{
    if (self->stacked != NULL && self->cached_dt == dt) {
        return 0;
    }
    PyObject *pair = PyObject_CallOneArg(self->matrices, dt_obj);
    if (pair == NULL) {
        return -1;
    }
    if (!PyTuple_Check(pair) || PyTuple_GET_SIZE(pair) != 2) {
        Py_DECREF(pair);
        PyErr_SetString(PyExc_TypeError, "matrices(dt) must return (stacked, G)");
        return -1;
    }
    PyObject *stacked = PyArray_FROM_OTF(PyTuple_GET_ITEM(pair, 0), NPY_DOUBLE,
                                         NPY_ARRAY_IN_ARRAY);
    PyObject *G = stacked == NULL ? NULL : PyArray_FROM_OTF(PyTuple_GET_ITEM(pair, 1),
                                                            NPY_DOUBLE, NPY_ARRAY_IN_ARRAY);
    Py_DECREF(pair);
    if (G == NULL) {
        Py_XDECREF(stacked);
        return -1;
    }
    PyArrayObject *sa = (PyArrayObject *)stacked, *ga = (PyArrayObject *)G;
    if (PyArray_NDIM(sa) != 2 || PyArray_DIM(sa, 0) != 6 + self->m
            || PyArray_DIM(sa, 1) != self->m || PyArray_NDIM(ga) != 2
            || PyArray_DIM(ga, 0) != self->m || PyArray_DIM(ga, 1) != 3) {
        Py_DECREF(stacked);
        Py_DECREF(G);
        PyErr_SetString(PyExc_ValueError, "matrices(dt): expected shapes (6+m, m) and (m, 3)");
        return -1;
    }
    /* Swap in new references: a step of another thread that holds the old ones keeps them
       alive (it took its own references). */
    PyObject *old_s = self->stacked, *old_g = self->G;
    self->stacked = stacked;
    self->G = G;
    self->cached_dt = dt;
    Py_XDECREF(old_s);
    Py_XDECREF(old_g);
    return 0;
}

/* Set the attributes of a fresh dataclass instance, bypassing the frozen __setattr__. */
static int
set_fields(PyObject *obj, PyObject *const *names, PyObject *const *values, int n)
{
    for (int i = 0; i < n; i++) {
        if (PyObject_GenericSetAttr(obj, names[i], values[i]) < 0) {
            return -1;
        }
    }
    return 0;
}

static PyObject *
Kernel_step(Kernel *self, PyObject *const *args, Py_ssize_t nargs)
{
    if (nargs != 4) {
        PyErr_Format(PyExc_TypeError, "step expects (state, y, rate, dt), got %zd arguments",
                     nargs);
        return NULL;
    }
    PyObject *state = args[0], *y_obj = args[1], *rate_obj = args[2], *dt_obj = args[3];
    if (!PyFloat_Check(dt_obj)) {
        Py_RETURN_NONE;
    }
    const double dt = PyFloat_AS_DOUBLE(dt_obj);
    const Py_ssize_t m = self->m, nu = self->nu;

    /* small fixed buffers on the stack; delta and y of any size in one heap block */
    double R0[9], rate[3], last_rate[3], last_cmd[3];
    double stack_buf[256];
    const Py_ssize_t need = 2 * m + 6 + 3 * nu;
    double *buf = need <= 256 ? stack_buf : PyMem_Malloc((size_t)need * sizeof(double));
    if (buf == NULL) {
        return PyErr_NoMemory();
    }
    double *delta = buf, *prod = buf + m, *Y = buf + 2 * m + 6;

    PyObject *result = NULL;
    PyObject *delta_o = NULL, *att_o = NULL, *lr_o = NULL, *steps_o = NULL, *lc_o = NULL;
    PyObject *stacked = NULL, *G = NULL;
    PyObject *out_a = NULL, *raw_a = NULL, *rate_a = NULL, *oc_a = NULL, *re_a = NULL;
    PyObject *delta_a = NULL, *R_a = NULL, *steps_next = NULL, *cost_o = NULL;
    PyObject *st = NULL, *info = NULL;
    int fallback = 1;

    if ((delta_o = PyObject_GetAttr(state, s_delta)) == NULL
            || (att_o = PyObject_GetAttr(state, s_attitude)) == NULL
            || (lr_o = PyObject_GetAttr(state, s_last_rate)) == NULL
            || (steps_o = PyObject_GetAttr(state, s_steps)) == NULL
            || (lc_o = PyObject_GetAttr(state, s_last_command)) == NULL) {
        fallback = 0;   /* a missing attribute is an error of the caller, raise it */
        goto done;
    }
    const int has_last_rate = lr_o != Py_None;
    const int has_last_cmd = lc_o != Py_None;
    if (!read_array(delta_o, 1, m, 0, delta) || !read_array(att_o, 2, 3, 3, R0)
            || !read_array(y_obj, 2, nu, 3, Y) || !read_array(rate_obj, 1, 3, 0, rate)
            || (has_last_rate && !read_array(lr_o, 1, 3, 0, last_rate))
            || (has_last_cmd && !read_array(lc_o, 1, 3, 0, last_cmd))) {
        goto done;
    }
    fallback = 0;
    if (ensure_matrices(self, dt_obj, dt) < 0) {
        goto done;
    }
    stacked = self->stacked;
    G = self->G;
    Py_INCREF(stacked);
    Py_INCREF(G);

    /* ---- attitude propagation: R = R0 exp(theta), see SO3Kernel.propagate ---- */
    double R[9];
    if (!has_last_rate) {
        memcpy(R, R0, sizeof R);
    } else {
        const double a0 = last_rate[0], a1 = last_rate[1], a2 = last_rate[2];
        const double b0 = rate[0], b1 = rate[1], b2 = rate[2];
        double t0, t1, t2;
        if (self->coning) {
            const double h = 0.5 * dt, c = dt * dt / 12.0;
            t0 = h * (a0 + b0) + c * (a1 * b2 - a2 * b1);
            t1 = h * (a1 + b1) + c * (a2 * b0 - a0 * b2);
            t2 = h * (a2 + b2) + c * (a0 * b1 - a1 * b0);
        } else {
            t0 = dt * b0;
            t1 = dt * b1;
            t2 = dt * b2;
        }
        const double th2 = t0 * t0 + t1 * t1 + t2 * t2;
        const double half = 0.5 * sqrt(th2);
        const double q = half > 1e-8 ? sin(half) / half : 1.0 - half * half / 6.0;
        const double a = q * cos(half);           /* sin(theta) / theta */
        const double b = 0.5 * q * q;             /* (1 - cos theta) / theta^2 */
        const double e00 = 1.0 - b * (t1 * t1 + t2 * t2);
        const double e11 = 1.0 - b * (t0 * t0 + t2 * t2);
        const double e22 = 1.0 - b * (t0 * t0 + t1 * t1);
        const double e01 = b * t0 * t1 - a * t2, e10 = b * t0 * t1 + a * t2;
        const double e02 = b * t0 * t2 + a * t1, e20 = b * t0 * t2 - a * t1;
        const double e12 = b * t1 * t2 - a * t0, e21 = b * t1 * t2 + a * t0;
        for (int i = 0; i < 3; i++) {
            const double r0 = R0[3 * i], r1 = R0[3 * i + 1], r2 = R0[3 * i + 2];
            R[3 * i] = r0 * e00 + r1 * e10 + r2 * e20;
            R[3 * i + 1] = r0 * e01 + r1 * e11 + r2 * e21;
            R[3 * i + 2] = r0 * e02 + r1 * e12 + r2 * e22;
        }
    }

    /* ---- prod = stacked @ delta = [C delta; C S delta; A delta] ---- */
    {
        const double *S = (const double *)PyArray_DATA((PyArrayObject *)stacked);
        for (Py_ssize_t i = 0; i < 6 + m; i++) {
            const double *row = S + i * m;
            double acc = 0.0;
            for (Py_ssize_t j = 0; j < m; j++) {
                acc += row[j] * delta[j];
            }
            prod[i] = acc;
        }
    }

    /* ---- the law, see SO3Kernel.law ---- */
    const double D0 = prod[0], D1 = prod[1], D2 = prod[2];
    const double cs0 = prod[3], cs1 = prod[4], cs2 = prod[5];
    const double r00 = R[0], r01 = R[1], r02 = R[2], r10 = R[3], r11 = R[4], r12 = R[5];
    const double r20 = R[6], r21 = R[7], r22 = R[8];
    double s0 = 0.0, s1 = 0.0, s2 = 0.0, cost = 0.0;
    double m00 = 0.0, m01 = 0.0, m02 = 0.0, m10 = 0.0, m11 = 0.0, m12 = 0.0;
    double m20 = 0.0, m21 = 0.0, m22 = 0.0;
    const int backstepping = self->backstepping;
    for (Py_ssize_t i = 0; i < nu; i++) {
        const double w = self->refs[4 * i], q0 = self->refs[4 * i + 1];
        const double q1 = self->refs[4 * i + 2], q2 = self->refs[4 * i + 3];
        const double y0 = Y[3 * i], y1 = Y[3 * i + 1], y2 = Y[3 * i + 2];
        s0 += w * (q1 * y2 - q2 * y1);
        s1 += w * (q2 * y0 - q0 * y2);
        s2 += w * (q0 * y1 - q1 * y0);
        const double e0 = q0 - y0, e1 = q1 - y1, e2 = q2 - y2;
        cost += w * (e0 * e0 + e1 * e1 + e2 * e2);
        if (backstepping) {
            const double d = w * (q0 * y0 + q1 * y1 + q2 * y2);
            const double wy0 = w * y0, wy1 = w * y1, wy2 = w * y2;
            m00 += wy0 * q0 - d;
            m01 += wy0 * q1;
            m02 += wy0 * q2;
            m10 += wy1 * q0;
            m11 += wy1 * q1 - d;
            m12 += wy1 * q2;
            m20 += wy2 * q0;
            m21 += wy2 * q1;
            m22 += wy2 * q2 - d;
        }
    }
    const double kp = self->k_p;
    const double a0 = 0.5 * kp * s0, a1 = 0.5 * kp * s1, a2 = 0.5 * kp * s2;
    /* R^T Delta */
    const double bd0 = r00 * D0 + r10 * D1 + r20 * D2;
    const double bd1 = r01 * D0 + r11 * D1 + r21 * D2;
    const double bd2 = r02 * D0 + r12 * D1 + r22 * D2;
    const double oc[3] = {bd0 + a0, bd1 + a1, bd2 + a2};
    const double hk = 0.5 * self->k_i;
    double command[3], beta[3], x[3];
    if (!backstepping) {
        beta[0] = hk * (r00 * s0 + r01 * s1 + r02 * s2);
        beta[1] = hk * (r10 * s0 + r11 * s1 + r12 * s2);
        beta[2] = hk * (r20 * s0 + r21 * s1 + r22 * s2);
        memcpy(command, oc, sizeof command);
    } else {
        const double *J = self->J, *cc = self->cc;
        const double o0 = rate[0], o1 = rate[1], o2 = rate[2];
        const double x0 = o0 - oc[0], x1 = o1 - oc[1], x2 = o2 - oc[2];
        x[0] = x0;
        x[1] = x1;
        x[2] = x2;
        const double jx0 = J[0] * x0 + J[1] * x1 + J[2] * x2;
        const double jx1 = J[3] * x0 + J[4] * x1 + J[5] * x2;
        const double jx2 = J[6] * x0 + J[7] * x1 + J[8] * x2;
        const double cb = self->c_beta * kp;
        const double v0 = s0 + cb * (m00 * jx0 + m10 * jx1 + m20 * jx2);
        const double v1 = s1 + cb * (m01 * jx0 + m11 * jx1 + m21 * jx2);
        const double v2 = s2 + cb * (m02 * jx0 + m12 * jx1 + m22 * jx2);
        const double be0 = hk * (r00 * v0 + r01 * v1 + r02 * v2);
        const double be1 = hk * (r10 * v0 + r11 * v1 + r12 * v2);
        const double be2 = hk * (r20 * v0 + r21 * v1 + r22 * v2);
        beta[0] = be0;
        beta[1] = be1;
        beta[2] = be2;
        const double dd0 = cs0 + cc[0] * be0 + cc[1] * be1 + cc[2] * be2;
        const double dd1 = cs1 + cc[3] * be0 + cc[4] * be1 + cc[5] * be2;
        const double dd2 = cs2 + cc[6] * be0 + cc[7] * be1 + cc[8] * be2;
        /* R^T Delta' - Omega x R^T Delta + c_gamma k_p M (Omega~ + alpha) */
        const double cg = self->c_gamma * kp;
        const double p0 = x0 + a0, p1 = x1 + a1, p2 = x2 + a2;
        const double u0 = (r00 * dd0 + r10 * dd1 + r20 * dd2 - (o1 * bd2 - o2 * bd1)
                           + cg * (m00 * p0 + m01 * p1 + m02 * p2));
        const double u1 = (r01 * dd0 + r11 * dd1 + r21 * dd2 - (o2 * bd0 - o0 * bd2)
                           + cg * (m10 * p0 + m11 * p1 + m12 * p2));
        const double u2 = (r02 * dd0 + r12 * dd1 + r22 * dd2 - (o0 * bd1 - o1 * bd0)
                           + cg * (m20 * p0 + m21 * p1 + m22 * p2));
        const double jo0 = J[0] * o0 + J[1] * o1 + J[2] * o2;
        const double jo1 = J[3] * o0 + J[4] * o1 + J[5] * o2;
        const double jo2 = J[6] * o0 + J[7] * o1 + J[8] * o2;
        const double csg = self->c_sigma, kd = self->k_d;
        command[0] = o1 * jo2 - o2 * jo1 + J[0] * u0 + J[1] * u1 + J[2] * u2 + csg * s0
                     - kd * x0;
        command[1] = o2 * jo0 - o0 * jo2 + J[3] * u0 + J[4] * u1 + J[5] * u2 + csg * s1
                     - kd * x1;
        command[2] = o0 * jo1 - o1 * jo0 + J[6] * u0 + J[7] * u1 + J[8] * u2 + csg * s2
                     - kd * x2;
    }
    /* NaN and Inf propagate into the sum (an overflowing sum also counts as bad): the
       Python kernel then takes the hold. */
    if (!isfinite(((command[0] + command[1]) + command[2]) + ((beta[0] + beta[1]) + beta[2]))) {
        fallback = 1;
        goto done;
    }

    /* ---- prediction and saturation, see SampledRegulator._output ---- */
    double out[3];
    int saturated = 0;
    for (int i = 0; i < 3; i++) {
        out[i] = (self->linear_prediction && has_last_cmd)
            ? 1.5 * command[i] - 0.5 * last_cmd[i] : command[i];
    }
    if (self->has_limit) {
        for (int i = 0; i < 3; i++) {
            const double lim = self->limit[i];
            if (fabs(out[i]) > lim) {
                saturated = 1;
            }
            /* min(max(c, -lim), lim) with Python's argument-order semantics */
            double c = -lim > out[i] ? -lim : out[i];
            out[i] = lim < c ? lim : c;
        }
    }

    /* ---- internal model: delta+ = A delta (+ G beta unless anti-windup holds it) ---- */
    double *delta_next = delta;   /* delta is no longer needed: reuse its storage */
    if (saturated && self->anti_windup) {
        memcpy(delta_next, prod + 6, (size_t)m * sizeof(double));
    } else {
        const double *g = (const double *)PyArray_DATA((PyArrayObject *)G);
        for (Py_ssize_t i = 0; i < m; i++) {
            const double gb = g[3 * i] * beta[0] + g[3 * i + 1] * beta[1]
                + g[3 * i + 2] * beta[2];
            delta_next[i] = prod[6 + i] + gb;
        }
    }

    /* ---- results ---- */
    if ((out_a = new_array(out, 3, 0)) == NULL || (raw_a = new_array(command, 3, 0)) == NULL
            || (rate_a = new_array(rate, 3, 0)) == NULL
            || (delta_a = new_array(delta_next, m, 0)) == NULL
            || (R_a = new_array(R, 3, 3)) == NULL
            || (steps_next = PyNumber_Add(steps_o, one)) == NULL
            || (cost_o = PyFloat_FromDouble(0.5 * cost)) == NULL) {
        goto done;
    }
    if (backstepping) {
        if ((oc_a = new_array(oc, 3, 0)) == NULL || (re_a = new_array(x, 3, 0)) == NULL) {
            goto done;
        }
    } else {
        oc_a = Py_NewRef(Py_None);
        re_a = Py_NewRef(Py_None);
    }
    /* object.__new__ + object.__setattr__: what the frozen dataclasses' __init__ does,
       without running it (no __post_init__ in either class). */
    st = PyBaseObject_Type.tp_new((PyTypeObject *)self->state_type, empty_tuple, NULL);
    if (st == NULL) {
        goto done;
    }
    {
        PyObject *names[5] = {s_delta, s_attitude, s_last_rate, s_steps, s_last_command};
        PyObject *values[5] = {delta_a, R_a, rate_a, steps_next, raw_a};
        if (set_fields(st, names, values, 5) < 0) {
            goto done;
        }
    }
    info = PyBaseObject_Type.tp_new((PyTypeObject *)self->info_type, empty_tuple, NULL);
    if (info == NULL) {
        goto done;
    }
    {
        PyObject *names[5] = {s_cost, s_rate_error, s_omega_c, s_saturated, s_held};
        PyObject *values[5] = {cost_o, re_a, oc_a, saturated ? Py_True : Py_False, Py_False};
        if (set_fields(info, names, values, 5) < 0) {
            goto done;
        }
    }
    result = PyTuple_New(3);
    if (result != NULL) {
        PyTuple_SET_ITEM(result, 0, out_a);
        PyTuple_SET_ITEM(result, 1, st);
        PyTuple_SET_ITEM(result, 2, info);
        out_a = st = info = NULL;   /* references moved into the tuple */
    }

done:
    if (buf != stack_buf) {
        PyMem_Free(buf);
    }
    Py_XDECREF(delta_o);
    Py_XDECREF(att_o);
    Py_XDECREF(lr_o);
    Py_XDECREF(steps_o);
    Py_XDECREF(lc_o);
    Py_XDECREF(stacked);
    Py_XDECREF(G);
    Py_XDECREF(out_a);
    Py_XDECREF(raw_a);
    Py_XDECREF(rate_a);
    Py_XDECREF(oc_a);
    Py_XDECREF(re_a);
    Py_XDECREF(delta_a);
    Py_XDECREF(R_a);
    Py_XDECREF(steps_next);
    Py_XDECREF(cost_o);
    Py_XDECREF(st);
    Py_XDECREF(info);
    if (result == NULL && fallback && !PyErr_Occurred()) {
        Py_RETURN_NONE;
    }
    return result;
}

static int
Kernel_init(Kernel *self, PyObject *args, PyObject *kwds)
{
    static char *kwlist[] = {
        "backstepping", "coning", "coefficients", "gains", "refs", "inertia", "cc",
        "state_dim", "matrices", "linear_prediction", "limit", "anti_windup",
        "state_type", "info_type", NULL};
    int backstepping, coning, linear_prediction, anti_windup;
    PyObject *coefficients, *gains, *refs, *inertia, *cc, *matrices, *limit;
    PyObject *state_type, *info_type;
    Py_ssize_t m;
    if (!PyArg_ParseTupleAndKeywords(
            args, kwds, "$ppOOOOOnOpOpOO:Kernel", kwlist, &backstepping, &coning,
            &coefficients, &gains, &refs, &inertia, &cc, &m, &matrices, &linear_prediction,
            &limit, &anti_windup, &state_type, &info_type)) {
        return -1;
    }
    if (m < 0 || !PyCallable_Check(matrices) || !PyType_Check(state_type)
            || !PyType_Check(info_type)) {
        PyErr_SetString(PyExc_TypeError,
                        "Kernel: state_dim >= 0, matrices callable, state/info types");
        return -1;
    }
    double coef[3], gain[3];
    if (read_doubles(coefficients, 3, coef, "coefficients") < 0
            || read_doubles(gains, 3, gain, "gains") < 0
            || read_doubles(inertia, 9, self->J, "inertia") < 0
            || read_doubles(cc, 9, self->cc, "cc") < 0) {
        return -1;
    }
    self->has_limit = limit != Py_None;
    if (self->has_limit && read_doubles(limit, 3, self->limit, "limit") < 0) {
        return -1;
    }
    PyObject *fast = PySequence_Fast(refs, "refs");
    if (fast == NULL) {
        return -1;
    }
    Py_ssize_t nu = PySequence_Fast_GET_SIZE(fast);
    double *r = PyMem_Malloc((size_t)(nu > 0 ? nu : 1) * 4 * sizeof(double));
    if (r == NULL) {
        Py_DECREF(fast);
        PyErr_NoMemory();
        return -1;
    }
    for (Py_ssize_t i = 0; i < nu; i++) {
        if (read_doubles(PySequence_Fast_GET_ITEM(fast, i), 4, r + 4 * i, "refs[i]") < 0) {
            Py_DECREF(fast);
            PyMem_Free(r);
            return -1;
        }
    }
    Py_DECREF(fast);
    PyMem_Free(self->refs);
    self->refs = r;
    self->nu = nu;
    self->m = m;
    self->backstepping = backstepping;
    self->coning = coning;
    self->linear_prediction = linear_prediction;
    self->anti_windup = anti_windup;
    self->c_sigma = coef[0];
    self->c_gamma = coef[1];
    self->c_beta = coef[2];
    self->k_p = gain[0];
    self->k_i = gain[1];
    self->k_d = gain[2];
    Py_XSETREF(self->matrices, Py_NewRef(matrices));
    Py_XSETREF(self->state_type, Py_NewRef(state_type));
    Py_XSETREF(self->info_type, Py_NewRef(info_type));
    Py_CLEAR(self->stacked);
    Py_CLEAR(self->G);
    return 0;
}

static int
Kernel_traverse(Kernel *self, visitproc visit, void *arg)
{
    Py_VISIT(self->matrices);
    Py_VISIT(self->state_type);
    Py_VISIT(self->info_type);
    return 0;
}

static int
Kernel_clear(Kernel *self)
{
    Py_CLEAR(self->matrices);
    Py_CLEAR(self->state_type);
    Py_CLEAR(self->info_type);
    Py_CLEAR(self->stacked);
    Py_CLEAR(self->G);
    return 0;
}

static void
Kernel_dealloc(Kernel *self)
{
    PyObject_GC_UnTrack(self);
    Kernel_clear(self);
    PyMem_Free(self->refs);
    Py_TYPE(self)->tp_free((PyObject *)self);
}

static PyMethodDef Kernel_methods[] = {
    {"step", (PyCFunction)(void (*)(void))Kernel_step, METH_FASTCALL,
     "step(state, y, rate, dt) -> (command, RegulatorState, StepInfo), or None when the "
     "Python kernel has to take the step (inputs it does not cover, non-finite law)."},
    {NULL, NULL, 0, NULL}
};

static PyTypeObject KernelType = {
    PyVarObject_HEAD_INIT(NULL, 0)
    .tp_name = "lie_regulator_ros.control._so3_native.Kernel",
    .tp_doc = PyDoc_STR("Constants of one SO(3) regulator configuration (see so3_kernel.py)."),
    .tp_basicsize = sizeof(Kernel),
    .tp_flags = Py_TPFLAGS_DEFAULT | Py_TPFLAGS_HAVE_GC,
    .tp_new = PyType_GenericNew,
    .tp_init = (initproc)Kernel_init,
    .tp_dealloc = (destructor)Kernel_dealloc,
    .tp_traverse = (traverseproc)Kernel_traverse,
    .tp_clear = (inquiry)Kernel_clear,
    .tp_methods = Kernel_methods,
};

static struct PyModuleDef module = {
    PyModuleDef_HEAD_INIT,
    .m_name = "_so3_native",
    .m_doc = PyDoc_STR("Compiled SO(3) regulator step (see so3_kernel.py for the reference)."),
    .m_size = -1,
};

PyMODINIT_FUNC
PyInit__so3_native(void)
{
    import_array();
#define INTERN(var, text) if ((var = PyUnicode_InternFromString(text)) == NULL) return NULL
    INTERN(s_delta, "delta");
    INTERN(s_attitude, "attitude");
    INTERN(s_last_rate, "last_rate");
    INTERN(s_steps, "steps");
    INTERN(s_last_command, "last_command");
    INTERN(s_cost, "cost");
    INTERN(s_rate_error, "rate_error");
    INTERN(s_omega_c, "omega_c");
    INTERN(s_saturated, "saturated");
    INTERN(s_held, "held");
#undef INTERN
    if ((empty_tuple = PyTuple_New(0)) == NULL || (one = PyLong_FromLong(1)) == NULL) {
        return NULL;
    }
    if (PyType_Ready(&KernelType) < 0) {
        return NULL;
    }
    PyObject *mod = PyModule_Create(&module);
    if (mod == NULL) {
        return NULL;
    }
    if (PyModule_AddObjectRef(mod, "Kernel", (PyObject *)&KernelType) < 0) {
        Py_DECREF(mod);
        return NULL;
    }
    return mod;
}
