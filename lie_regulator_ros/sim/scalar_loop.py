"""
Single-trajectory continuous closed loop on SO(3) in float arithmetic (the fast path).

The same RKMK4 scheme as :func:`.integrators.so3_rkmk4_step` (RK4 tableau in the algebra,
left-trivialised dexp^-1 truncated after the double commutator, update R exp(theta)) on the
state (R, R_d, Omega, delta), with the law evaluated by the regulator node's float kernel
(:class:`~lie_regulator_ros.control.so3_kernel.SO3Kernel`) in continuous time; only delta
stays a numpy array.  At batch size 1 this is several times faster than the batched numpy
path, which pays numpy's per-call overhead on 3-vectors; both give the same trajectory to
round-off (test/sim/test_scalar_loop.py).
"""

from typing import Callable, Optional, Sequence

import numpy as np

from ..config import Scenario
from ..control.so3_kernel import SO3Kernel
from .scalar_so3 import dexpinv as _dexpinv
from .scalar_so3 import mul as _mul
from .scalar_so3 import rexp as _rexp


def make_field(scenario: Scenario, velocity_of_t: Callable[[float], np.ndarray]) -> Callable:
    """
    Build field(t, R, R_d, Omega, delta) -> (xi_R, xi_Rd, Omega', delta') for a scenario.

    R, R_d: 9 floats; Omega: 3 floats (rigid body; empty for a kinematic plant); delta:
    (m,).  xi_R is the body velocity of R (Omega, or Omega^c for a kinematic plant), xi_Rd
    = R_d^T Omega_d the body velocity of the reference; velocity_of_t(t) is the inertial
    reference velocity (3,) at time t.
    """
    reg = scenario.regulator
    meas = reg.measurements
    rigid = scenario.plant.model == 'rigid_body'
    kernel = SO3Kernel(reg.mode, reg.law, reg.gains.k_p, reg.gains.k_i, reg.gains.k_d,
                       reg.internal_model, meas.y_ref, meas.weights, reg.inertia, coning=False)
    J = scenario.plant.inertia
    j = [float(v) for v in J.ravel()]
    ji = [float(v) for v in np.linalg.inv(J).ravel()]
    y_ring = [tuple(map(float, v)) for v in meas.y_ring]
    law = kernel.law
    cache: dict[float, list] = {}

    def omega_d(t: float) -> list:
        v = cache.get(t)
        if v is None:
            if len(cache) > 4:
                cache.clear()
            v = cache[t] = np.asarray(velocity_of_t(t), dtype=float).tolist()
        return v

    def field(t: float, R: Sequence[float], Rd: Sequence[float], om: Sequence[float],
              delta: np.ndarray) -> tuple:
        r00, r01, r02, r10, r11, r12, r20, r21, r22 = R
        d00, d01, d02, d10, d11, d12, d20, d21, d22 = Rd
        ys = []
        for q0, q1, q2 in y_ring:        # y_i = R^T R_d y°_i
            v0 = d00 * q0 + d01 * q1 + d02 * q2
            v1 = d10 * q0 + d11 * q1 + d12 * q2
            v2 = d20 * q0 + d21 * q1 + d22 * q2
            ys.append((r00 * v0 + r10 * v1 + r20 * v2, r01 * v0 + r11 * v1 + r21 * v2,
                       r02 * v0 + r12 * v1 + r22 * v2))
        command, beta, _, _, _, prod, G = law(R, ys, om if rigid else (0.0, 0.0, 0.0),
                                              delta, None)
        delta_dot = prod[6:] + G @ beta
        u0, u1, u2 = omega_d(t)
        xi_d = (d00 * u0 + d10 * u1 + d20 * u2, d01 * u0 + d11 * u1 + d21 * u2,
                d02 * u0 + d12 * u1 + d22 * u2)
        if not rigid:
            return command, xi_d, (), delta_dot
        o0, o1, o2 = om
        jo0 = j[0] * o0 + j[1] * o1 + j[2] * o2
        jo1 = j[3] * o0 + j[4] * o1 + j[5] * o2
        jo2 = j[6] * o0 + j[7] * o1 + j[8] * o2
        g0 = command[0] - (o1 * jo2 - o2 * jo1)
        g1 = command[1] - (o2 * jo0 - o0 * jo2)
        g2 = command[2] - (o0 * jo1 - o1 * jo0)
        om_dot = (ji[0] * g0 + ji[1] * g1 + ji[2] * g2, ji[3] * g0 + ji[4] * g1 + ji[5] * g2,
                  ji[6] * g0 + ji[7] * g1 + ji[8] * g2)
        return om, xi_d, om_dot, delta_dot

    return field


def rkmk4_scalar_step(field: Callable, t: float, R: tuple, Rd: tuple, om: Sequence[float],
                      delta: np.ndarray, h: float) -> tuple:
    """Advance (R, R_d, Omega, delta) by one RKMK4 step of size h (see module docstring)."""
    hh = 0.5 * h
    a1, b1, k1, l1 = field(t, R, Rd, om, delta)
    ta = (hh * a1[0], hh * a1[1], hh * a1[2])
    tb = (hh * b1[0], hh * b1[1], hh * b1[2])
    a2, b2, k2, l2 = field(t + hh, _mul(R, _rexp(*ta)), _mul(Rd, _rexp(*tb)),
                           [o + hh * q for o, q in zip(om, k1)], delta + hh * l1)
    da2, db2 = _dexpinv(ta, a2), _dexpinv(tb, b2)
    ta = (hh * da2[0], hh * da2[1], hh * da2[2])
    tb = (hh * db2[0], hh * db2[1], hh * db2[2])
    a3, b3, k3, l3 = field(t + hh, _mul(R, _rexp(*ta)), _mul(Rd, _rexp(*tb)),
                           [o + hh * q for o, q in zip(om, k2)], delta + hh * l2)
    da3, db3 = _dexpinv(ta, a3), _dexpinv(tb, b3)
    ta = (h * da3[0], h * da3[1], h * da3[2])
    tb = (h * db3[0], h * db3[1], h * db3[2])
    a4, b4, k4, l4 = field(t + h, _mul(R, _rexp(*ta)), _mul(Rd, _rexp(*tb)),
                           [o + h * q for o, q in zip(om, k3)], delta + h * l3)
    da4, db4 = _dexpinv(ta, a4), _dexpinv(tb, b4)
    hs = h / 6.0
    tha = [hs * (p + 2.0 * (q + r) + s) for p, q, r, s in zip(a1, da2, da3, da4)]
    thb = [hs * (p + 2.0 * (q + r) + s) for p, q, r, s in zip(b1, db2, db3, db4)]
    om_n = [o + hs * (p + 2.0 * (q + r) + s) for o, p, q, r, s in zip(om, k1, k2, k3, k4)]
    delta_n = delta + hs * (l1 + 2.0 * (l2 + l3) + l4)
    return _mul(R, _rexp(*tha)), _mul(Rd, _rexp(*thb)), om_n, delta_n


def run_scalar(scenario: Scenario, n: int, dt: float, X0: np.ndarray, X_d0: np.ndarray,
               rate0: Optional[np.ndarray], delta0: np.ndarray,
               velocity_of_t: Callable[[float], np.ndarray],
               on_record: Callable[[int, np.ndarray, np.ndarray, np.ndarray, np.ndarray], None],
               record_every: int, progress: Optional[Callable[[float], None]]) -> None:
    """
    Integrate n steps of size dt from (X0, X_d0, rate0, delta0).

    on_record(k, X (3, 3), X_d (3, 3), rate (3,) or (0,), delta (m,)) is called at step 0,
    every record_every steps and at the last step; progress(fraction) about 100 times.
    """
    field = make_field(scenario, velocity_of_t)
    R = tuple(np.asarray(X0, dtype=float).ravel().tolist())
    Rd = tuple(np.asarray(X_d0, dtype=float).ravel().tolist())
    om = [] if rate0 is None else [float(v) for v in rate0]
    delta = np.array(delta0, dtype=float)

    def emit(k: int) -> None:
        on_record(k, np.array(R).reshape(3, 3), np.array(Rd).reshape(3, 3), np.array(om),
                  delta.copy())

    emit(0)
    tick = max(1, n // 100)
    for k in range(n):
        R, Rd, om, delta = rkmk4_scalar_step(field, k * dt, R, Rd, om, delta, dt)
        if (k + 1) % record_every == 0 or k + 1 == n:
            emit(k + 1)
        if progress is not None and k % tick == 0:
            progress(k / n)
