"""
Prototype for a proposed package change (issue 7): NOT used by the package or the benchmarks.

A single-trajectory continuous closed loop (the paper's rigid body with the backstepping
law) integrated by the same RKMK4 scheme as ``sim.integrators.so3_rkmk4_step``, but with
every 3-vector and 3x3 matrix as Python floats and the law evaluated by the node's float
kernel (:class:`lie_regulator_ros.control.so3_kernel.SO3Kernel`); only delta (m = 18) stays
a numpy array.  It reproduces ``simulate(scenario, mode='continuous')`` to ~1e-14 and is
about 7x faster at batch size 1, which is what the simulator benchmark needs to beat
solve_ivp by 5x at the dt that the 1e-6 agreement requires.  It uses two private names of
the package (``SO3Kernel._per_dt`` to get [C; C S; S] stacked, ``_ExactExosystemState``).

Run: ``.venv/bin/python bench/prototype_scalar_continuous.py [duration] [dt]``.
"""

import math
import sys
import time
from typing import Callable, Sequence

import numpy as np

import baseline_ivp as bi
import harness
from lie_regulator_ros.config import load_scenario
from lie_regulator_ros.control.so3_kernel import SO3Kernel
from lie_regulator_ros.sim.closed_loop import _ExactExosystemState, simulate


def rexp(t0: float, t1: float, t2: float) -> tuple:
    """Return exp(hat(t)) as 9 floats (row-major), Rodrigues as in SO3Kernel.propagate."""
    th2 = t0 * t0 + t1 * t1 + t2 * t2
    half = 0.5 * math.sqrt(th2)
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


def make(sc) -> Callable[[float, float], dict]:
    """Return run(duration, dt) -> final state dict for the scenario (rigid body only)."""
    reg = sc.regulator
    model, meas = reg.internal_model, reg.measurements
    k = SO3Kernel('backstepping', reg.law, reg.gains.k_p, reg.gains.k_i, reg.gains.k_d, model,
                  meas.y_ref, meas.weights, reg.inertia, coning=False)
    k._per_dt[0.0] = (np.vstack([model.C, model.C @ model.S, model.S]), None)
    CT2 = 2.0 * np.ascontiguousarray(model.C.T)
    exo = sc.exosystem
    w_of_t = _ExactExosystemState(exo.S, exo.w0)
    Ctrue = exo.C
    J = sc.plant.inertia
    Ji = np.linalg.inv(J)
    j = [float(v) for v in J.ravel()]
    ji = [float(v) for v in Ji.ravel()]
    yr = [tuple(map(float, v)) for v in meas.y_ring]
    cache = {}

    def omega_d_inertial(t):
        v = cache.get(t)
        if v is None:
            v = (Ctrue @ w_of_t(t)).tolist()
            if len(cache) > 4:
                cache.clear()
            cache[t] = v
        return v

    def field(t, R, Rd, om, delta):
        r00, r01, r02, r10, r11, r12, r20, r21, r22 = R
        d00, d01, d02, d10, d11, d12, d20, d21, d22 = Rd
        ys = []
        for q0, q1, q2 in yr:
            v0 = d00 * q0 + d01 * q1 + d02 * q2
            v1 = d10 * q0 + d11 * q1 + d12 * q2
            v2 = d20 * q0 + d21 * q1 + d22 * q2
            ys.append((r00 * v0 + r10 * v1 + r20 * v2, r01 * v0 + r11 * v1 + r21 * v2,
                       r02 * v0 + r12 * v1 + r22 * v2))
        torque, beta, _oc, _x, _cost, prod, _G = k.law(R, ys, om, delta, 0.0)
        delta_dot = prod[6:] + CT2 @ beta
        o0, o1, o2 = om
        jo0 = j[0] * o0 + j[1] * o1 + j[2] * o2
        jo1 = j[3] * o0 + j[4] * o1 + j[5] * o2
        jo2 = j[6] * o0 + j[7] * o1 + j[8] * o2
        g0 = torque[0] - (o1 * jo2 - o2 * jo1)
        g1 = torque[1] - (o2 * jo0 - o0 * jo2)
        g2 = torque[2] - (o0 * jo1 - o1 * jo0)
        od = (ji[0] * g0 + ji[1] * g1 + ji[2] * g2, ji[3] * g0 + ji[4] * g1 + ji[5] * g2,
              ji[6] * g0 + ji[7] * g1 + ji[8] * g2)
        u0, u1, u2 = omega_d_inertial(t)
        wd = (d00 * u0 + d10 * u1 + d20 * u2, d01 * u0 + d11 * u1 + d21 * u2,
              d02 * u0 + d12 * u1 + d22 * u2)
        return om, wd, od, delta_dot

    def step(t, R, Rd, om, delta, h):
        hh = 0.5 * h
        a1, b1, k1, l1 = field(t, R, Rd, om, delta)
        ta = tuple(hh * v for v in a1)
        tb = tuple(hh * v for v in b1)
        a2, b2, k2, l2 = field(t + hh, mul(R, rexp(*ta)), mul(Rd, rexp(*tb)),
                               [o + hh * q for o, q in zip(om, k1)], delta + hh * l1)
        da2, db2 = dexpinv(ta, a2), dexpinv(tb, b2)
        ta = tuple(hh * v for v in da2)
        tb = tuple(hh * v for v in db2)
        a3, b3, k3, l3 = field(t + hh, mul(R, rexp(*ta)), mul(Rd, rexp(*tb)),
                               [o + hh * q for o, q in zip(om, k2)], delta + hh * l2)
        da3, db3 = dexpinv(ta, a3), dexpinv(tb, b3)
        ta = tuple(h * v for v in da3)
        tb = tuple(h * v for v in db3)
        a4, b4, k4, l4 = field(t + h, mul(R, rexp(*ta)), mul(Rd, rexp(*tb)),
                               [o + h * q for o, q in zip(om, k3)], delta + h * l3)
        da4, db4 = dexpinv(ta, a4), dexpinv(tb, b4)
        hs = h / 6.0
        tha = [hs * (p + 2.0 * (q + r) + s) for p, q, r, s in zip(a1, da2, da3, da4)]
        thb = [hs * (p + 2.0 * (q + r) + s) for p, q, r, s in zip(b1, db2, db3, db4)]
        om_n = [o + hs * (p + 2.0 * (q + r) + s) for o, p, q, r, s in zip(om, k1, k2, k3, k4)]
        delta_n = delta + hs * (l1 + 2.0 * (l2 + l3) + l4)
        return mul(R, rexp(*tha)), mul(Rd, rexp(*thb)), om_n, delta_n

    def run(duration, dt):
        n = int(round(duration / dt))
        R = tuple(np.asarray(sc.plant.initial_pose, float).ravel().tolist())
        Rd = tuple(np.asarray(sc.exosystem_initial, float).ravel().tolist())
        om = list(map(float, sc.plant.initial_rate))
        delta = np.zeros(model.state_dim)
        for i in range(n):
            R, Rd, om, delta = step(i * dt, R, Rd, om, delta, dt)
        return {'X': np.array(R).reshape(3, 3), 'X_d': np.array(Rd).reshape(3, 3),
                'rate': np.array(om), 'delta': delta}
    return run


def main(argv=None) -> int:
    """Compare the prototype with the package's simulate() (wall time, final state)."""
    argv = sys.argv[1:] if argv is None else argv
    T = float(argv[0]) if argv else 10.0
    dt = float(argv[1]) if len(argv) > 1 else 0.0032
    sc = load_scenario(harness.SCENARIO)
    run = make(sc)
    t0 = time.perf_counter()
    fin = run(T, dt)
    w_proto = time.perf_counter() - t0
    t0 = time.perf_counter()
    tr = simulate(sc, duration=T, dt=dt, mode='continuous')
    w_pkg = time.perf_counter() - t0
    pk = {k: tr.states[k][-1] for k in ('X', 'X_d', 'rate', 'delta')}
    print(f'prototype {w_proto:.2f} s, package {w_pkg:.2f} s, speedup {w_pkg / w_proto:.1f}')
    print('prototype vs package final state', bi.final_state_errors(fin, pk))
    return 0


if __name__ == '__main__':
    sys.exit(main())
