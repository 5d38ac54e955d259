"""
SO(3) on Python floats: the single-vehicle hot path of the plant and reference steps.

A rotation is 9 floats (row-major), a vector 3 floats.  numpy pays ~1 us per call on
3-vectors, so the per-sample steps that run once per control period (the plant node, the
exosystem node, the sampled simulator) are written on floats here; the batched numpy
kernels of :mod:`.integrators` and :mod:`.plants` stay the reference, and both agree to
round-off (test/sim/test_scalar_so3.py).

The compiled module ``_scalar_so3_native`` (sim/_scalar_so3_native.c, built by setup.py
when a C compiler is available) does the same steps again ~10x faster; :data:`NATIVE` is
that module, or None when it is not built or ``LIE_REGULATOR_NATIVE=0`` is set, and then
the float code below runs.
"""

import math
import os
from types import ModuleType
from typing import Optional, Sequence


def _load_native() -> Optional[ModuleType]:
    """Return the compiled module, or None (not built, or disabled by the environment)."""
    if os.environ.get('LIE_REGULATOR_NATIVE', '1') == '0':
        return None
    try:
        from . import _scalar_so3_native
    except ImportError:
        return None
    return _scalar_so3_native


#: The compiled plant/reference steps, or None (pure-Python float path).
NATIVE: Optional[ModuleType] = _load_native()
_SQRT3_12 = math.sqrt(3.0) / 12.0


def rexp(t0: float, t1: float, t2: float) -> tuple:
    """Return exp(hat(t)) as 9 floats (row-major), Rodrigues without cancellation."""
    half = 0.5 * math.sqrt(t0 * t0 + t1 * t1 + t2 * t2)
    q = math.sin(half) / half if half > 1e-8 else 1.0 - half * half / 6.0
    a = q * math.cos(half)
    b = 0.5 * q * q
    return (1.0 - b * (t1 * t1 + t2 * t2), b * t0 * t1 - a * t2, b * t0 * t2 + a * t1,
            b * t0 * t1 + a * t2, 1.0 - b * (t0 * t0 + t2 * t2), b * t1 * t2 - a * t0,
            b * t0 * t2 - a * t1, b * t1 * t2 + a * t0, 1.0 - b * (t0 * t0 + t1 * t1))


def mul(r: Sequence[float], e: Sequence[float]) -> tuple:
    """Return the product of two 3x3 matrices given as 9 floats (row-major)."""
    r00, r01, r02, r10, r11, r12, r20, r21, r22 = r
    e00, e01, e02, e10, e11, e12, e20, e21, e22 = e
    return (r00 * e00 + r01 * e10 + r02 * e20, r00 * e01 + r01 * e11 + r02 * e21,
            r00 * e02 + r01 * e12 + r02 * e22,
            r10 * e00 + r11 * e10 + r12 * e20, r10 * e01 + r11 * e11 + r12 * e21,
            r10 * e02 + r11 * e12 + r12 * e22,
            r20 * e00 + r21 * e10 + r22 * e20, r20 * e01 + r21 * e11 + r22 * e21,
            r20 * e02 + r21 * e12 + r22 * e22)


def dexpinv(th: Sequence[float], xi: Sequence[float]) -> tuple:
    """Return xi + 1/2 th x xi + 1/12 th x (th x xi) (left-trivialised dexp^-1)."""
    a0, a1, a2 = th
    x0, x1, x2 = xi
    c0, c1, c2 = a1 * x2 - a2 * x1, a2 * x0 - a0 * x2, a0 * x1 - a1 * x0
    d0, d1, d2 = a1 * c2 - a2 * c1, a2 * c0 - a0 * c2, a0 * c1 - a1 * c0
    return (x0 + 0.5 * c0 + d0 / 12.0, x1 + 0.5 * c1 + d1 / 12.0, x2 + 0.5 * c2 + d2 / 12.0)


def transpose_apply(r: Sequence[float], v: Sequence[float]) -> tuple:
    """Return R^T v for R as 9 floats (row-major) and v 3 floats."""
    r00, r01, r02, r10, r11, r12, r20, r21, r22 = r
    v0, v1, v2 = v
    return (r00 * v0 + r10 * v1 + r20 * v2, r01 * v0 + r11 * v1 + r21 * v2,
            r02 * v0 + r12 * v1 + r22 * v2)


class RigidBodyStepper:
    """
    Rigid body R' = R hat(Omega), J Omega' = -Omega x J Omega + Gamma on floats.

    The scheme of :func:`.plants.step_rigid_body` (RKMK4, torque held over the step,
    ``substeps`` equal steps): the rotation's velocity is Omega itself, so each stage needs
    only the Euler equation and one dexp^-1 correction.
    """

    def __init__(self, inertia: Sequence[Sequence[float]], inertia_inv: Sequence[Sequence[float]],
                 substeps: int) -> None:
        """Store J and J^-1 (3x3 nested sequences) as floats."""
        self.j = [float(v) for row in inertia for v in row]
        self.ji = [float(v) for row in inertia_inv for v in row]
        self.substeps = int(substeps)

    def _omega_dot(self, o: Sequence[float], g: Sequence[float]) -> tuple:
        # (Gamma - Omega x J^T Omega) J^-T, the order of the numpy reference
        j, ji = self.j, self.ji
        o0, o1, o2 = o
        jo0 = o0 * j[0] + o1 * j[3] + o2 * j[6]
        jo1 = o0 * j[1] + o1 * j[4] + o2 * j[7]
        jo2 = o0 * j[2] + o1 * j[5] + o2 * j[8]
        x0 = g[0] - (o1 * jo2 - o2 * jo1)
        x1 = g[1] - (o2 * jo0 - o0 * jo2)
        x2 = g[2] - (o0 * jo1 - o1 * jo0)
        return (x0 * ji[0] + x1 * ji[3] + x2 * ji[6], x0 * ji[1] + x1 * ji[4] + x2 * ji[7],
                x0 * ji[2] + x1 * ji[5] + x2 * ji[8])

    def step(self, R: Sequence[float], omega: Sequence[float], torque: Sequence[float],
             dt: float) -> tuple[tuple, tuple]:
        """Advance (R 9 floats, Omega 3 floats) over dt with `torque` held; same shapes."""
        h = dt / self.substeps
        hh, hs = 0.5 * h, h / 6.0
        f = self._omega_dot
        for _ in range(self.substeps):
            o = omega
            k1 = f(o, torque)
            th = (hh * o[0], hh * o[1], hh * o[2])
            w2 = (o[0] + hh * k1[0], o[1] + hh * k1[1], o[2] + hh * k1[2])
            k2 = f(w2, torque)
            d2 = dexpinv(th, w2)
            th = (hh * d2[0], hh * d2[1], hh * d2[2])
            w3 = (o[0] + hh * k2[0], o[1] + hh * k2[1], o[2] + hh * k2[2])
            k3 = f(w3, torque)
            d3 = dexpinv(th, w3)
            th = (h * d3[0], h * d3[1], h * d3[2])
            w4 = (o[0] + h * k3[0], o[1] + h * k3[1], o[2] + h * k3[2])
            k4 = f(w4, torque)
            d4 = dexpinv(th, w4)
            R = mul(R, rexp(*(hs * (p + 2.0 * (q + r) + s)
                              for p, q, r, s in zip(o, d2, d3, d4))))
            omega = tuple(v + hs * (p + 2.0 * (q + r) + s)
                          for v, p, q, r, s in zip(o, k1, k2, k3, k4))
        return R, omega


def magnus4_left_step(X: Sequence[float], a1: Sequence[float], a2: Sequence[float],
                      h: float) -> tuple:
    """
    Return exp(Omega) X for X' = hat(a(t)) X over one step h (4th-order Magnus).

    a1, a2: the velocity at the two Gauss nodes; Omega = h/2 (a1 + a2) + sqrt(3)/12 h^2
    (a2 x a1), the vector form of h/2 (A1 + A2) + sqrt(3)/12 h^2 [A2, A1].
    """
    p0, p1, p2 = a1
    q0, q1, q2 = a2
    c = _SQRT3_12 * h * h
    hh = 0.5 * h
    return mul(rexp(hh * (p0 + q0) + c * (q1 * p2 - q2 * p1),
                    hh * (p1 + q1) + c * (q2 * p0 - q0 * p2),
                    hh * (p2 + q2) + c * (q0 * p1 - q1 * p0)), X)
