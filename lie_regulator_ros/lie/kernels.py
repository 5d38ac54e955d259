"""
SO(3) on scalars: the group operations of every compiled kernel, each defined once.

A rotation is a 9-tuple of floats (row-major), a vector a 3-tuple.  These are the scalar
twins of the batched numpy reference :mod:`.so3` (``exp`` = :func:`.so3.exp`, Rodrigues'
formula; ``log`` = :func:`.so3.log`, principal branch) and of the RKMK4 correction
``dexpinv`` of :mod:`lie_regulator_ros.sim.integrators`; test/lie/test_kernels.py checks
each against the reference at random points (hypothesis) to 1e-12.  They are compiled by
:func:`.jit.jit` and inlined into the callers' kernels (control, sim); with
``NUMBA_DISABLE_JIT=1`` they are plain Python on floats.
"""

import math

import numpy as np

from .jit import jit


@jit
def cross(a: tuple, b: tuple) -> tuple:
    """Return a x b (the paper's a ^ b = a_x b)."""
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


@jit
def exp(t0: float, t1: float, t2: float) -> tuple:
    """
    Return the exponential of hat(t) as 9 floats (row-major): Rodrigues' formula.

    The coefficients sin(th)/th and (1 - cos th)/th^2 come from q = sin(th/2)/(th/2)
    without cancellation down to th = 0.  A non-finite t gives NaN (Python's math.sin
    raises on inf, the compiled one would return NaN: both now agree).
    """
    th2 = t0 * t0 + t1 * t1 + t2 * t2
    if not math.isfinite(th2):
        nan = math.nan
        return (nan, nan, nan, nan, nan, nan, nan, nan, nan)
    half = 0.5 * math.sqrt(th2)
    q = math.sin(half) / half if half > 1e-8 else 1.0 - half * half / 6.0
    a = q * math.cos(half)            # sin(th) / th
    b = 0.5 * q * q                   # (1 - cos th) / th^2
    return (1.0 - b * (t1 * t1 + t2 * t2), b * t0 * t1 - a * t2, b * t0 * t2 + a * t1,
            b * t0 * t1 + a * t2, 1.0 - b * (t0 * t0 + t2 * t2), b * t1 * t2 - a * t0,
            b * t0 * t2 - a * t1, b * t1 * t2 + a * t0, 1.0 - b * (t0 * t0 + t1 * t1))


@jit
def log(r: tuple) -> tuple:
    """
    Return the rotation vector vrp(log R) (principal branch, angle in [0, pi]).

    The scalar form of :func:`.so3.log`: th = atan2(|s|, (tr R - 1)/2) with s = vrp((R -
    R^T)/2); s th / sin th for cos th >= -1/2, else the axis from the dominant column of the
    symmetric part, signed by s.
    """
    s0 = 0.5 * (r[7] - r[5])
    s1 = 0.5 * (r[2] - r[6])
    s2 = 0.5 * (r[3] - r[1])
    sin_t = math.sqrt(s0 * s0 + s1 * s1 + s2 * s2)
    cos_t = min(max(0.5 * (r[0] + r[4] + r[8] - 1.0), -1.0), 1.0)
    th = math.atan2(sin_t, cos_t)
    if cos_t >= -0.5:
        f = th / sin_t if sin_t != 0.0 else 1.0
        return (f * s0, f * s1, f * s2)
    k = 0
    if r[4] > r[0]:
        k = 1
    if r[8] > r[4 * k]:
        k = 2
    # column k of (R + R^T)/2 minus cos(th) e_k = (1 - cos th) a a_k
    c0 = 0.5 * (r[k] + r[3 * k])
    c1 = 0.5 * (r[3 + k] + r[3 * k + 1])
    c2 = 0.5 * (r[6 + k] + r[3 * k + 2])
    if k == 0:
        c0 -= cos_t
    elif k == 1:
        c1 -= cos_t
    else:
        c2 -= cos_t
    n = math.sqrt(c0 * c0 + c1 * c1 + c2 * c2)
    if n == 0.0:
        n = 1.0
    sign = -1.0 if c0 * s0 + c1 * s1 + c2 * s2 < 0.0 else 1.0
    g = sign * th / n
    return (g * c0, g * c1, g * c2)


@jit
def mul(r: tuple, e: tuple) -> tuple:
    """Return the product R E of two 3 x 3 matrices given as 9 floats (row-major)."""
    r00, r01, r02, r10, r11, r12, r20, r21, r22 = r
    e00, e01, e02, e10, e11, e12, e20, e21, e22 = e
    return (r00 * e00 + r01 * e10 + r02 * e20, r00 * e01 + r01 * e11 + r02 * e21,
            r00 * e02 + r01 * e12 + r02 * e22,
            r10 * e00 + r11 * e10 + r12 * e20, r10 * e01 + r11 * e11 + r12 * e21,
            r10 * e02 + r11 * e12 + r12 * e22,
            r20 * e00 + r21 * e10 + r22 * e20, r20 * e01 + r21 * e11 + r22 * e21,
            r20 * e02 + r21 * e12 + r22 * e22)


@jit
def transpose(r: tuple) -> tuple:
    """Return R^T (= R^-1 for a rotation)."""
    return (r[0], r[3], r[6], r[1], r[4], r[7], r[2], r[5], r[8])


@jit
def apply(r: tuple, v: tuple) -> tuple:
    """Return R v for R as 9 floats (row-major) and v 3 floats."""
    return (r[0] * v[0] + r[1] * v[1] + r[2] * v[2], r[3] * v[0] + r[4] * v[1] + r[5] * v[2],
            r[6] * v[0] + r[7] * v[1] + r[8] * v[2])


@jit
def apply_transpose(r: tuple, v: tuple) -> tuple:
    """Return R^T v (= R^-1 v on SO(3)) for R as 9 floats (row-major) and v 3 floats."""
    return (r[0] * v[0] + r[3] * v[1] + r[6] * v[2], r[1] * v[0] + r[4] * v[1] + r[7] * v[2],
            r[2] * v[0] + r[5] * v[1] + r[8] * v[2])


@jit
def dexpinv(th: tuple, xi: tuple) -> tuple:
    """
    Return dexp^-1_th(xi) = xi + 1/2 th x xi + 1/12 th x (th x xi).

    The left-trivialised inverse differential of exp truncated after the double
    commutator, as in the RKMK4 scheme (fourth order needs no more).
    """
    c = cross(th, xi)
    d = cross(th, c)
    return (xi[0] + 0.5 * c[0] + d[0] / 12.0, xi[1] + 0.5 * c[1] + d[1] / 12.0,
            xi[2] + 0.5 * c[2] + d[2] / 12.0)


@jit
def scale(h: float, v: tuple) -> tuple:
    """Return h v for a 3-vector v."""
    return (h * v[0], h * v[1], h * v[2])


@jit
def axpy(v: tuple, h: float, k: tuple) -> tuple:
    """Return v + h k for 3-vectors."""
    return (v[0] + h * k[0], v[1] + h * k[1], v[2] + h * k[2])


@jit
def rk4_combine(h6: float, a: tuple, b: tuple, c: tuple, d: tuple) -> tuple:
    """Return h6 (a + 2 (b + c) + d), the RK4 weights of four stage 3-vectors."""
    return (h6 * (a[0] + 2.0 * (b[0] + c[0]) + d[0]), h6 * (a[1] + 2.0 * (b[1] + c[1]) + d[1]),
            h6 * (a[2] + 2.0 * (b[2] + c[2]) + d[2]))


@jit(inline=True)
def read9(a: np.ndarray, i: int) -> tuple:
    """Return a[i:i + 9] as a 9-tuple (a rotation stored row-major in an array)."""
    return (a[i], a[i + 1], a[i + 2], a[i + 3], a[i + 4], a[i + 5], a[i + 6], a[i + 7],
            a[i + 8])


@jit(inline=True)
def read3(a: np.ndarray, i: int) -> tuple:
    """Return a[i:i + 3] as a 3-tuple."""
    return (a[i], a[i + 1], a[i + 2])


@jit(inline=True)
def write(out: np.ndarray, i: int, v: tuple) -> None:
    """Write the tuple v into out[i:i + len(v)]."""
    for k in range(len(v)):
        out[i + k] = v[k]


@jit
def to_quaternion(r: tuple) -> tuple:
    """
    Return the unit quaternion (x, y, z, w), w >= 0, of a rotation (Shepperd's method).

    The branch on the largest of tr and the diagonal keeps the division well conditioned;
    the result is normalised.  The plant's estimator attitude and ground truth are sent
    as these quaternions (sensor_msgs/Imu.orientation, QuaternionStamped).
    """
    m00, m01, m02, m10, m11, m12, m20, m21, m22 = r
    tr = m00 + m11 + m22
    if tr > 0.0:
        s = 2.0 * math.sqrt(tr + 1.0)
        q0, q1, q2, q3 = (m21 - m12) / s, (m02 - m20) / s, (m10 - m01) / s, 0.25 * s
    elif m00 > m11 and m00 > m22:
        s = 2.0 * math.sqrt(1.0 + m00 - m11 - m22)
        q0, q1, q2, q3 = 0.25 * s, (m01 + m10) / s, (m02 + m20) / s, (m21 - m12) / s
    elif m11 > m22:
        s = 2.0 * math.sqrt(1.0 + m11 - m00 - m22)
        q0, q1, q2, q3 = (m01 + m10) / s, 0.25 * s, (m12 + m21) / s, (m02 - m20) / s
    else:
        s = 2.0 * math.sqrt(1.0 + m22 - m00 - m11)
        q0, q1, q2, q3 = (m02 + m20) / s, (m12 + m21) / s, 0.25 * s, (m10 - m01) / s
    norm = math.sqrt(q0 * q0 + q1 * q1 + q2 * q2 + q3 * q3)
    if q3 < 0.0:
        norm = -norm
    return (q0 / norm, q1 / norm, q2 / norm, q3 / norm)


@jit
def from_quaternion(x: float, y: float, z: float, w: float) -> tuple:
    """
    Return the rotation (9 floats, row-major) of a quaternion (x, y, z, w), normalised first.

    What the regulator reads from an estimator (Imu.orientation, REP 145: the body frame's
    orientation in the world frame, so y_body = R^T d_world).
    """
    n = math.sqrt(x * x + y * y + z * z + w * w)
    x, y, z, w = x / n, y / n, z / n, w / n
    return (1.0 - 2.0 * (y * y + z * z), 2.0 * (x * y - z * w), 2.0 * (x * z + y * w),
            2.0 * (x * y + z * w), 1.0 - 2.0 * (x * x + z * z), 2.0 * (y * z - x * w),
            2.0 * (x * z - y * w), 2.0 * (y * z + x * w), 1.0 - 2.0 * (x * x + y * y))
