"""
Fast single-trajectory kernel of the SO(3) sampled regulator (the node's hot path).

Computes exactly what :meth:`SampledRegulator.step` computes with the batched numpy laws of
:mod:`.so3` (Propositions 2 and 3, coning/ZOH attitude propagation, exact ZOH internal-model
update) but on Python floats for the 3-vectors and with one stacked numpy product for the
internal model, which makes one step ~10x cheaper than the general path.  Equality with the
reference laws is tested to 1e-12 (test/control/test_so3_kernel.py).

The compiled extension ``_so3_native`` (``_so3_native.c``, built by setup.py when a compiler
is available) computes a whole regulator step from the same constants; this module is its
reference and its fallback.  :data:`BACKEND` says which one SampledRegulator uses:
'native' when the extension imports, 'python' when it is not built or when the environment
variable ``LIE_REGULATOR_NATIVE=0`` disables it (read at import).
"""

import math
import os
from typing import Callable, Optional

import numpy as np

from .exosystem import Exosystem
from .so3 import LAW_COEFFICIENTS

#: Environment variable that disables the compiled kernel when set to '0'.
NATIVE_ENV = 'LIE_REGULATOR_NATIVE'


def _load_native() -> tuple[Optional[object], str]:
    """Import the compiled kernel unless disabled; return (module or None, why not)."""
    if os.environ.get(NATIVE_ENV, '').strip() == '0':
        return None, f'disabled by {NATIVE_ENV}=0'
    try:
        from . import _so3_native
    except ImportError as exc:     # not built (no compiler at install time): Python kernel
        return None, f'not built ({exc})'
    return _so3_native, ''


#: The compiled module, or None (then NATIVE_UNAVAILABLE says why).
native_module, NATIVE_UNAVAILABLE = _load_native()
#: Kernel backend of SampledRegulator's SO(3) step: 'native' or 'python'.
BACKEND = 'python' if native_module is None else 'native'


class SO3Kernel:
    """
    Precomputed constants of one SO(3) regulator configuration.

    mode is 'backstepping' or 'kinematic'; the remaining arguments come from a
    RegulatorConfig (see :class:`.regulator.SampledRegulator`, which builds this kernel).
    """

    def __init__(self, mode: str, law: str, k_p: float, k_i: float, k_d: float,
                 internal_model: Exosystem, y_ref: np.ndarray, weights: np.ndarray,
                 inertia: np.ndarray, coning: bool) -> None:
        """Store the constants as floats and precompute C S and 2 C C^T."""
        self.backstepping = mode == 'backstepping'
        self.c_sigma, self.c_gamma, self.c_beta = LAW_COEFFICIENTS[law]
        self.k_p, self.k_i, self.k_d = float(k_p), float(k_i), float(k_d)
        self.exo = internal_model
        self.refs = [(float(w), *map(float, r)) for w, r in zip(weights, y_ref)]
        self.J = [float(v) for v in np.asarray(inertia, dtype=float).ravel()]
        self.coning = coning
        C, S = internal_model.C, internal_model.S
        self._CS_CCt2 = (C @ S, 2.0 * C @ C.T)
        self._cc = [float(v) for v in self._CS_CCt2[1].ravel()]
        self._per_dt: dict[Optional[float], tuple[np.ndarray, np.ndarray]] = {}

    def _matrices(self, dt: Optional[float]) -> tuple[np.ndarray, np.ndarray]:
        """
        Return (stacked, G) such that stacked @ delta = [C delta; C S delta; A delta].

        For a control period dt: A = Phi = expm(S dt), G = 2 Psi C^T, so A delta + G beta is
        the exact ZOH update delta+.  For dt None (continuous time): A = S, G = 2 C^T, so
        A delta + G beta is delta' of eq. (delta_TH).  Cached per dt.
        """
        mats = self._per_dt.get(dt)
        if mats is None:
            exo = self.exo
            if dt is None:
                A, G = exo.S, 2.0 * exo.C.T
            else:
                A, G = exo.transition(dt), 2.0 * exo.zoh_input_matrix(dt) @ exo.C.T
            mats = (np.vstack([exo.C, self._CS_CCt2[0], A]), np.ascontiguousarray(G))
            self._per_dt[dt] = mats
        return mats

    def native_step(self, linear_prediction: bool, limit: Optional[list], anti_windup: bool,
                    state_type: type, info_type: type) -> Optional[Callable]:
        """
        Return the compiled step(state, y, rate, dt) of this configuration, or None.

        None when the extension is unavailable (see :data:`BACKEND`).  The compiled step
        returns (command, state_type instance, info_type instance) like
        SampledRegulator._kernel_step, or None where the Python kernel must take the step
        (inputs other than float64 arrays of the expected shapes, non-float dt, non-finite
        law output); limit: 3 per-axis bounds or None.
        """
        if native_module is None:
            return None
        kernel = native_module.Kernel(
            backstepping=self.backstepping, coning=self.coning,
            coefficients=(self.c_sigma, self.c_gamma, self.c_beta),
            gains=(self.k_p, self.k_i, self.k_d), refs=self.refs, inertia=self.J,
            cc=self._cc, state_dim=self.exo.state_dim, matrices=self._matrices,
            linear_prediction=linear_prediction, limit=limit, anti_windup=anti_windup,
            state_type=state_type, info_type=info_type)
        return kernel.step

    def propagate(self, R: list, last_rate: Optional[list], rate: list, dt: float) -> list:
        """R (9 floats, row-major) times exp of the rotation increment since the last rate."""
        if last_rate is None:
            return R
        a0, a1, a2 = last_rate
        b0, b1, b2 = rate
        if self.coning:
            h, c = 0.5 * dt, dt * dt / 12.0
            t0 = h * (a0 + b0) + c * (a1 * b2 - a2 * b1)
            t1 = h * (a1 + b1) + c * (a2 * b0 - a0 * b2)
            t2 = h * (a2 + b2) + c * (a0 * b1 - a1 * b0)
        else:
            t0, t1, t2 = dt * b0, dt * b1, dt * b2
        th2 = t0 * t0 + t1 * t1 + t2 * t2
        half = 0.5 * math.sqrt(th2)
        if half == math.inf:
            # An infinite rate: math.sin would raise; a NaN attitude makes the law non-finite,
            # so the step holds like the numpy reference path (which propagates NaN).
            return [math.nan] * 9
        q = math.sin(half) / half if half > 1e-8 else 1.0 - half * half / 6.0
        a = q * math.cos(half)            # sin(theta) / theta
        b = 0.5 * q * q                   # (1 - cos theta) / theta^2
        e00 = 1.0 - b * (t1 * t1 + t2 * t2)
        e11 = 1.0 - b * (t0 * t0 + t2 * t2)
        e22 = 1.0 - b * (t0 * t0 + t1 * t1)
        e01, e10 = b * t0 * t1 - a * t2, b * t0 * t1 + a * t2
        e02, e20 = b * t0 * t2 + a * t1, b * t0 * t2 - a * t1
        e12, e21 = b * t1 * t2 - a * t0, b * t1 * t2 + a * t0
        r00, r01, r02, r10, r11, r12, r20, r21, r22 = R
        return [r00 * e00 + r01 * e10 + r02 * e20, r00 * e01 + r01 * e11 + r02 * e21,
                r00 * e02 + r01 * e12 + r02 * e22,
                r10 * e00 + r11 * e10 + r12 * e20, r10 * e01 + r11 * e11 + r12 * e21,
                r10 * e02 + r11 * e12 + r12 * e22,
                r20 * e00 + r21 * e10 + r22 * e20, r20 * e01 + r21 * e11 + r22 * e21,
                r20 * e02 + r21 * e12 + r22 * e22]

    def law(self, R: list, y: list, rate: list, delta: np.ndarray,
            dt: Optional[float]) -> tuple:
        """
        Evaluate the law at (R, y, rate, delta).

        R: 9 floats; y: list of (3,) float lists; rate: 3 floats; dt: control period, or None
        in continuous time.  Returns (command list, beta list, omega_c list, rate_error list
        or None, cost, stacked product, G); prod[6:] + G @ beta is delta+ (sampled) or
        delta' (continuous), see :meth:`_matrices`.
        """
        stacked, G = self._matrices(dt)
        prod = stacked @ delta
        D0, D1, D2, cs0, cs1, cs2 = prod[:6].tolist()
        r00, r01, r02, r10, r11, r12, r20, r21, r22 = R
        s0 = s1 = s2 = 0.0
        m00 = m01 = m02 = m10 = m11 = m12 = m20 = m21 = m22 = 0.0
        cost = 0.0
        backstepping = self.backstepping
        for (w, q0, q1, q2), (y0, y1, y2) in zip(self.refs, y):
            s0 += w * (q1 * y2 - q2 * y1)
            s1 += w * (q2 * y0 - q0 * y2)
            s2 += w * (q0 * y1 - q1 * y0)
            e0, e1, e2 = q0 - y0, q1 - y1, q2 - y2
            cost += w * (e0 * e0 + e1 * e1 + e2 * e2)
            if backstepping:
                d = w * (q0 * y0 + q1 * y1 + q2 * y2)
                wy0, wy1, wy2 = w * y0, w * y1, w * y2
                m00 += wy0 * q0 - d
                m01 += wy0 * q1
                m02 += wy0 * q2
                m10 += wy1 * q0
                m11 += wy1 * q1 - d
                m12 += wy1 * q2
                m20 += wy2 * q0
                m21 += wy2 * q1
                m22 += wy2 * q2 - d
        kp = self.k_p
        a0, a1, a2 = 0.5 * kp * s0, 0.5 * kp * s1, 0.5 * kp * s2
        # R^T Delta
        bd0 = r00 * D0 + r10 * D1 + r20 * D2
        bd1 = r01 * D0 + r11 * D1 + r21 * D2
        bd2 = r02 * D0 + r12 * D1 + r22 * D2
        oc0, oc1, oc2 = bd0 + a0, bd1 + a1, bd2 + a2
        hk = 0.5 * self.k_i
        if not self.backstepping:
            beta = [hk * (r00 * s0 + r01 * s1 + r02 * s2), hk * (r10 * s0 + r11 * s1 + r12 * s2),
                    hk * (r20 * s0 + r21 * s1 + r22 * s2)]
            return [oc0, oc1, oc2], beta, [oc0, oc1, oc2], None, 0.5 * cost, prod, G
        j00, j01, j02, j10, j11, j12, j20, j21, j22 = self.J
        o0, o1, o2 = rate
        x0, x1, x2 = o0 - oc0, o1 - oc1, o2 - oc2
        jx0 = j00 * x0 + j01 * x1 + j02 * x2
        jx1 = j10 * x0 + j11 * x1 + j12 * x2
        jx2 = j20 * x0 + j21 * x1 + j22 * x2
        cb = self.c_beta * kp
        v0 = s0 + cb * (m00 * jx0 + m10 * jx1 + m20 * jx2)
        v1 = s1 + cb * (m01 * jx0 + m11 * jx1 + m21 * jx2)
        v2 = s2 + cb * (m02 * jx0 + m12 * jx1 + m22 * jx2)
        be0 = hk * (r00 * v0 + r01 * v1 + r02 * v2)
        be1 = hk * (r10 * v0 + r11 * v1 + r12 * v2)
        be2 = hk * (r20 * v0 + r21 * v1 + r22 * v2)
        c00, c01, c02, c10, c11, c12, c20, c21, c22 = self._cc
        dd0 = cs0 + c00 * be0 + c01 * be1 + c02 * be2
        dd1 = cs1 + c10 * be0 + c11 * be1 + c12 * be2
        dd2 = cs2 + c20 * be0 + c21 * be1 + c22 * be2
        # R^T Delta' - Omega x R^T Delta + c_gamma k_p M (Omega~ + alpha)
        cg = self.c_gamma * kp
        p0, p1, p2 = x0 + a0, x1 + a1, x2 + a2
        u0 = (r00 * dd0 + r10 * dd1 + r20 * dd2 - (o1 * bd2 - o2 * bd1)
              + cg * (m00 * p0 + m01 * p1 + m02 * p2))
        u1 = (r01 * dd0 + r11 * dd1 + r21 * dd2 - (o2 * bd0 - o0 * bd2)
              + cg * (m10 * p0 + m11 * p1 + m12 * p2))
        u2 = (r02 * dd0 + r12 * dd1 + r22 * dd2 - (o0 * bd1 - o1 * bd0)
              + cg * (m20 * p0 + m21 * p1 + m22 * p2))
        jo0 = j00 * o0 + j01 * o1 + j02 * o2
        jo1 = j10 * o0 + j11 * o1 + j12 * o2
        jo2 = j20 * o0 + j21 * o1 + j22 * o2
        cs, kd = self.c_sigma, self.k_d
        torque = [o1 * jo2 - o2 * jo1 + j00 * u0 + j01 * u1 + j02 * u2 + cs * s0 - kd * x0,
                  o2 * jo0 - o0 * jo2 + j10 * u0 + j11 * u1 + j12 * u2 + cs * s1 - kd * x1,
                  o0 * jo1 - o1 * jo0 + j20 * u0 + j21 * u1 + j22 * u2 + cs * s2 - kd * x2]
        return (torque, [be0, be1, be2], [oc0, oc1, oc2], [x0, x1, x2], 0.5 * cost, prod, G)
