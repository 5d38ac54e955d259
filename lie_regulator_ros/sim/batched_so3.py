"""
Batched continuous closed loop on SO(3) in structure-of-arrays form (the Monte-Carlo path).

The same RKMK4 scheme as :func:`.integrators.so3_rkmk4_step` and :mod:`.kernels` (RK4
tableau in the algebra, dexp^-1 truncated after the double commutator, update R exp(theta))
and the same laws (Proposition 2, Proposition 3 with its law coefficients), on N
trajectories at once.  What makes it fast (about 1 us per trajectory-step):

* the reference is shared: R_d(0) is the same for every trajectory and w(t) is exact, so
  R_d is integrated once, on floats, by the stage sequence of the scalar loop (bitwise the
  same R_d), and enters the batch only through per-stage coefficient matrices;
* structure of arrays: every scalar component is a contiguous (N,) row, R (3, 3, N),
  Omega (3, N), delta (m, N); the law is written component-wise (as the float kernel
  :func:`lie_regulator_ros.control.kernels.law` does) with in-place ufuncs into
  preallocated buffers: no einsum, no (N, 3, 3) temporaries;
* everything linear in R at a given R_d -- sigma = sum_i w_i y°r_i x R^T R_d y°_i, the
  nine entries of M, and tr(R^T R_d X_r^-1) -- is one (13, 9) @ (9, N) BLAS product;
* internal model: [C; C S] delta and delta' = [S | 2 C^T] [delta; beta] are two BLAS
  products per stage (beta is written below delta in one (m + 3, N) buffer);
* Rodrigues' coefficients from one tan(theta / 4) (half-angle formulas) instead of a sin and
  a cos, which are several times slower in numpy.

The batch is split into blocks of at most :data:`MAX_BLOCK` trajectories (bounded buffers
for very large N).  Results agree with the single-trajectory float path to round-off
(test/sim/test_batched_so3.py).
"""

from dataclasses import dataclass
from typing import Callable, Optional, Sequence

import numpy as np

from ..config import Scenario
from ..control.so3 import LAW_COEFFICIENTS
from ..lie.kernels import dexpinv as _dexpinv
from ..lie.kernels import mul as _mul
from ..lie.kernels import exp as _rexp

#: Largest number of trajectories integrated in one set of buffers.
MAX_BLOCK = 16384
# sin(x)/x is evaluated at max(x, _TINY): exactly 1 in floating point below ~1e-8.
_TINY = 1e-300

# OpenBLAS runs a GEMM on several threads above m n k = 4 * 65536 (its default
# GEMM_MULTITHREAD_THRESHOLD); for these thin products on a shared machine that costs up to
# 10x (bench diagnostic OPENBLAS_NUM_THREADS=1), so products are split into column pieces
# below that size (also faster single-threaded: the pieces stay in cache).
_GEMM_SERIAL_MNK = 4 * 65536

_mul_ = np.multiply
_add = np.add
_sub = np.subtract


def _gemm(A: np.ndarray, x: np.ndarray, out: np.ndarray) -> None:
    """Write A @ x into out; A (r, c), x (c, n), out (r, n), in serial-sized column pieces."""
    n = x.shape[-1]
    cols = max(256, _GEMM_SERIAL_MNK // max(1, A.shape[0] * A.shape[1]))
    if cols >= n:
        np.matmul(A, x, out=out)
        return
    for i in range(0, n, cols):
        np.matmul(A, x[:, i:i + cols], out=out[:, i:i + cols])


def _cross(a: np.ndarray, b: np.ndarray, out: np.ndarray, tmp: np.ndarray) -> None:
    """Write a x b into out; a, b, out (3, n) (out not aliasing a or b), tmp (n,)."""
    _mul_(a[1], b[2], out=out[0])
    _mul_(a[2], b[1], out=tmp)
    _sub(out[0], tmp, out=out[0])
    _mul_(a[2], b[0], out=out[1])
    _mul_(a[0], b[2], out=tmp)
    _sub(out[1], tmp, out=out[1])
    _mul_(a[0], b[1], out=out[2])
    _mul_(a[1], b[0], out=tmp)
    _sub(out[2], tmp, out=out[2])


def _rows_times(R: np.ndarray, v: np.ndarray, out: np.ndarray, tmp: np.ndarray) -> None:
    """Write R^T v into out; R (3, 3, n), v (3, n) or (3, 1), out and tmp (3, n)."""
    _mul_(R[0], v[0], out=out)
    _mul_(R[1], v[1], out=tmp)
    _add(out, tmp, out=out)
    _mul_(R[2], v[2], out=tmp)
    _add(out, tmp, out=out)


def _cols_times(R: np.ndarray, v: np.ndarray, out: np.ndarray, tmp: np.ndarray) -> None:
    """Write R v into out; R (3, 3, n), v (3, n), out and tmp (3, n)."""
    _mul_(R[:, 0], v[0], out=out)
    _mul_(R[:, 1], v[1], out=tmp)
    _add(out, tmp, out=out)
    _mul_(R[:, 2], v[2], out=tmp)
    _add(out, tmp, out=out)


def _harmonic_pairs(S: np.ndarray, C: np.ndarray) -> Optional[np.ndarray]:
    """
    Return the frequencies f (n_f, k, 1) if (S, C) has the harmonic layout, else None.

    The layout of :func:`~lie_regulator_ros.control.exosystem.harmonic_exosystem`: the
    first 2 n_f k states are pairs (c, s) ordered by frequency then axis, S = blockdiag
    [[0, -f], [f, 0]], C reads c into its axis; the remaining states (a constant term) have
    S = 0 and any C.  Then S delta and C delta are a few row operations instead of dense
    products (:meth:`_Block.model_linear`).
    """
    k, m = C.shape
    n_pair = int(np.count_nonzero(S)) // 2
    if n_pair == 0 or n_pair % k or 2 * n_pair > m:
        return None
    f = np.array([S[2 * p + 1, 2 * p] for p in range(n_pair)])
    S_exp = np.zeros_like(S)
    C_exp = np.array(C, dtype=float)
    C_exp[:, :2 * n_pair] = 0.0
    for p in range(n_pair):
        S_exp[2 * p + 1, 2 * p], S_exp[2 * p, 2 * p + 1] = f[p], -f[p]
        C_exp[p % k, 2 * p] = 1.0
    if not (np.array_equal(S, S_exp) and np.array_equal(C, C_exp) and np.all(f != 0.0)):
        return None
    return f.reshape(n_pair // k, k, 1)


class _Law:
    """Constants of one scenario's closed loop (controller, plant, internal model)."""

    def __init__(self, scenario: Scenario) -> None:
        """Precompute the law's scalars and the stacked internal-model matrices."""
        reg = scenario.regulator
        meas = reg.measurements
        exo = reg.internal_model
        self.rigid = scenario.plant.model == 'rigid_body'
        self.m = exo.state_dim
        self.c_sigma, self.c_gamma, self.c_beta = LAW_COEFFICIENTS[reg.law]
        self.k_p, self.k_i, self.k_d = reg.gains.k_p, reg.gains.k_i, reg.gains.k_d
        C, S = exo.C, exo.S
        # [C; C S] delta = (Delta, C S delta); [S | 2 C^T] [delta; beta] = delta'
        self.CCS = np.ascontiguousarray(np.vstack([C, C @ S]))
        self.SG = np.ascontiguousarray(np.hstack([S, 2.0 * C.T]))
        self.CCt2 = np.ascontiguousarray(2.0 * C @ C.T)
        self.pairs = _harmonic_pairs(S, C)
        if self.pairs is not None:
            n_pair = self.pairs.size
            self.C_rest = np.ascontiguousarray(C[:, 2 * n_pair:])
            self.G_rest = np.ascontiguousarray(2.0 * C[:, 2 * n_pair:].T)
        self.J = np.ascontiguousarray(reg.inertia, dtype=float)
        self.J_true = np.ascontiguousarray(scenario.plant.inertia, dtype=float)
        self.J_true_inv = np.ascontiguousarray(np.linalg.inv(self.J_true))
        # With the true inertia known, Omega x J Omega cancels in J_true^-1 (Gamma - Omega x
        # J_true Omega): skip both products (equal to round-off).
        self.same_inertia = bool(np.array_equal(self.J, self.J_true))
        self.y_ring = np.asarray(meas.y_ring, dtype=float)
        self.X_r_inv = np.linalg.inv(meas.X_r)
        # Rows of the linear map R -> (sigma, M, tr(R^T B)) before contraction with
        # v_i = R_d y°_i: K[i, x, a] such that row x = sum_{i,c,a} K[i, x, a] v_i[c] R[c, a].
        q = np.asarray(meas.y_ref, dtype=float)
        w = np.asarray(meas.weights, dtype=float)
        nu = q.shape[0]
        K = np.zeros((nu, 12, 3))
        eye = np.eye(3)
        for i in range(nu):
            qx = np.array([[0.0, -q[i, 2], q[i, 1]], [q[i, 2], 0.0, -q[i, 0]],
                           [-q[i, 1], q[i, 0], 0.0]])
            K[i, :3] = w[i] * qx                       # sigma = sum_i w_i q_i x y_i
            for a in range(3):                         # M_ab = sum w_i (y_a q_b - d_ab q.y)
                for b in range(3):
                    K[i, 3 + 3 * a + b] = w[i] * (eye[a] * q[i, b] - eye[a, b] * q[i])
        self.K = K

    def coefficients(self, Rd: tuple) -> np.ndarray:
        """Return the (13, 9) map R (9, N) -> (sigma, M (row-major), tr(R^T R_d X_r^-1))."""
        Rd_m = np.array(Rd).reshape(3, 3)
        V = self.y_ring @ Rd_m.T                       # v_i = R_d y°_i, (nu, 3)
        A = np.empty((13, 3, 3))
        np.einsum('ixa,ic->xca', self.K, V, out=A[:12])
        A[12] = Rd_m @ self.X_r_inv
        return A.reshape(13, 9)


class _Block:
    """Buffers and state of a block of n trajectories; see the module docstring."""

    def __init__(self, law: _Law, R0: np.ndarray, rate0: Optional[np.ndarray],
                 delta0: np.ndarray) -> None:
        """Lay out R0 (n, 3, 3), rate0 (n, 3) or None, delta0 (n, m) as rows."""
        self.law = law
        n = R0.shape[0]
        m = law.m
        self.n = n
        e = np.empty
        # own copies: the buffers are updated in place
        self.R = np.array(np.moveaxis(R0, 0, -1), dtype=float, order='C')     # (3, 3, n)
        self.Z = e((m + 3, n))                        # [delta; beta]; delta is the state
        self.Z[:m] = delta0.T
        self.om = np.array(rate0.T, dtype=float, order='C') if law.rigid else e((0, n))
        # stage inputs
        self.Rs = e((3, 3, n))
        self.Zs = e((m + 3, n))
        self.oms = e((3, n))
        # stage outputs: body velocity of R, Omega', delta'
        self.xi = e((3, n))
        self.kom = e((3, n))
        self.kdl = e((m, n))
        # accumulators of the RK4 combination
        self.th_acc = e((3, n))
        self.om_acc = e((3, n))
        self.dl_acc = e((m, n))
        # law scratch
        self.P6 = e((6, n))
        self.L = e((13, n))
        self.bd = e((3, n))
        self.alpha = e((3, n))
        self.x = e((3, n))
        self.v1 = e((3, n))
        self.v2 = e((3, n))
        self.v3 = e((3, n))
        self.dd = e((3, n))
        self.s1 = e(n)
        # exponential scratch
        self.th = e((3, n))
        self.sq = e((3, n))
        self.E = e((3, 3, n))
        self.c = [e(n) for _ in range(6)]
        self.d2 = e((3, n))
        self.tmp3 = e((3, n))

    # ------------------------------------------------------------------ law
    def field(self, A: np.ndarray, R: np.ndarray, om: np.ndarray, Z: np.ndarray) -> None:
        """
        Evaluate the closed loop at (R, Omega, delta = Z[:m]) with coefficients A (13, 9).

        Writes beta into Z[m:], the body velocity of R into self.xi (Omega itself for the
        rigid body: then self.xi is not written), Omega' into self.kom, delta' into
        self.kdl, Omega~ into self.x and tr(R^T R_d X_r^-1) into self.L[12].
        """
        law = self.law
        m = law.m
        n = self.n
        L = self.L
        _gemm(A, R.reshape(9, n), L)
        sig = L[0:3]
        alpha = self.alpha
        _mul_(sig, 0.5 * law.k_p, out=alpha)
        bd = self.bd
        v1, v2 = self.v1, self.v2
        delta, beta = Z[:m], Z[m:]
        P6 = self.P6
        self.model_linear(delta)
        D = P6[:3]
        _rows_times(R, D, bd, v1)                      # R^T Delta
        hk = 0.5 * law.k_i
        if not law.rigid:
            _add(bd, alpha, out=self.xi)               # Omega^c
            _mul_(sig, hk, out=v2)
            _cols_times(R, v2, beta, v1)               # beta = (k_I/2) R sigma
            self.model_rate(Z)
            return
        x = self.x
        _sub(om, bd, out=x)
        _sub(x, alpha, out=x)                          # Omega~ = Omega - Omega^c
        M = L[3:12].reshape(3, 3, n)
        p = self.v3
        _gemm(law.J, x, p)                     # J Omega~
        _rows_times(M, p, v2, v1)                      # M^T J Omega~
        _mul_(v2, law.c_beta * law.k_p, out=v2)
        _add(v2, sig, out=v2)
        _mul_(v2, hk, out=v2)
        _cols_times(R, v2, beta, v1)                   # beta
        dd = self.dd
        _gemm(law.CCt2, beta, dd)
        _add(dd, P6[3:], out=dd)                       # Delta' = C S delta + 2 C C^T beta
        self.model_rate(Z)                             # delta'
        # u = R^T Delta' - Omega x R^T Delta + c_gamma k_p M (Omega~ + alpha)
        u = self.v3
        _rows_times(R, dd, u, v1)
        _cross(om, bd, v2, self.s1)
        _sub(u, v2, out=u)
        _add(x, alpha, out=v2)
        _cols_times(M, v2, dd, v1)
        _mul_(dd, law.c_gamma * law.k_p, out=dd)
        _add(u, dd, out=u)
        # Gamma = Omega x J Omega + J u + c_sigma sigma - k_D Omega~;
        # Omega' = J_true^-1 (Gamma - Omega x J_true Omega)
        kom = self.kom
        _mul_(sig, law.c_sigma, out=v2)
        _mul_(x, law.k_d, out=v1)
        _sub(v2, v1, out=v2)                           # c_sigma sigma - k_D Omega~
        if law.same_inertia:
            _gemm(law.J_true_inv, v2, v1)
            _add(u, v1, out=kom)
            return
        _gemm(law.J, u, v1)
        _add(v2, v1, out=v2)
        _gemm(law.J, om, v1)
        _cross(om, v1, dd, self.s1)
        _add(v2, dd, out=v2)                           # Gamma
        _gemm(law.J_true, om, v1)
        _cross(om, v1, dd, self.s1)
        _sub(v2, dd, out=v2)
        _gemm(law.J_true_inv, v2, kom)

    def model_linear(self, delta: np.ndarray) -> None:
        """Write C delta, C S delta into self.P6 (6, n) (and S delta into self.kdl)."""
        law = self.law
        P6 = self.P6
        if law.pairs is None:
            _gemm(law.CCS, delta, P6)
            return
        f = law.pairs
        n_f, k = f.shape[:2]
        n_pair = n_f * k
        dv = delta[:2 * n_pair].reshape(n_f, k, 2, self.n)
        kv = self.kdl[:2 * n_pair].reshape(n_f, k, 2, self.n)
        _mul_(dv[:, :, 1], f, out=kv[:, :, 0])
        np.negative(kv[:, :, 0], out=kv[:, :, 0])      # (S delta)_c = -f s
        _mul_(dv[:, :, 0], f, out=kv[:, :, 1])         # (S delta)_s = f c
        np.add.reduce(dv[:, :, 0], axis=0, out=P6[:3])
        np.add.reduce(kv[:, :, 0], axis=0, out=P6[3:])
        if law.C_rest.shape[1]:
            _gemm(law.C_rest, delta[2 * n_pair:], self.v1)
            _add(P6[:3], self.v1, out=P6[:3])

    def model_rate(self, Z: np.ndarray) -> None:
        """Write delta' = S delta + 2 C^T beta into self.kdl; Z = [delta; beta] (m + 3, n)."""
        law = self.law
        if law.pairs is None:
            _gemm(law.SG, Z, self.kdl)
            return
        f = law.pairs
        n_f, k = f.shape[:2]
        n_pair = n_f * k
        beta = Z[law.m:]
        kv = self.kdl[:2 * n_pair].reshape(n_f, k, 2, self.n)
        _mul_(beta, 2.0, out=self.v1)
        _add(kv[:, :, 0], self.v1, out=kv[:, :, 0])
        if law.C_rest.shape[1]:
            _gemm(law.G_rest, beta, self.kdl[2 * n_pair:])

    # ------------------------------------------------------------------ group
    def _exp_right(self, th: np.ndarray, out: np.ndarray) -> None:
        """Write R exp(hat(th)) into out (3, 3, n); th (3, n)."""
        sq = self.sq
        c0, c1, c2, c3, c4, c5 = self.c
        _mul_(th, th, out=sq)
        _add(sq[0], sq[1], out=c0)
        _add(c0, sq[2], out=c0)                        # theta^2
        _mul_(c0, 0.25, out=c0)
        np.sqrt(c0, out=c0)
        np.maximum(c0, _TINY, out=c0)                  # h = theta / 2 (>= _TINY)
        _mul_(c0, 0.5, out=c1)
        np.tan(c1, out=c1)                             # t = tan(h / 2)
        _mul_(c1, c1, out=c2)                          # t^2
        _add(c2, 1.0, out=c3)                          # 1 + t^2
        # q = sin(h) / h = 2 t / ((1 + t^2) h); a = sin(theta) / theta = q cos h,
        # cos h = (1 - t^2) / (1 + t^2); b = (1 - cos theta) / theta^2 = q^2 / 2
        _mul_(c3, c0, out=c4)
        np.divide(c1, c4, out=c4)
        _mul_(c4, 2.0, out=c4)                         # q
        _sub(1.0, c2, out=c5)
        np.divide(c5, c3, out=c5)
        _mul_(c5, c4, out=c5)                          # a
        _mul_(c4, c4, out=c4)
        _mul_(c4, 0.5, out=c4)                         # b
        a, b = c5, c4
        E = self.E
        _add(sq[1], sq[2], out=c0)
        _mul_(c0, b, out=c0)
        _sub(1.0, c0, out=E[0, 0])
        _add(sq[0], sq[2], out=c0)
        _mul_(c0, b, out=c0)
        _sub(1.0, c0, out=E[1, 1])
        _add(sq[0], sq[1], out=c0)
        _mul_(c0, b, out=c0)
        _sub(1.0, c0, out=E[2, 2])
        for i, j, k, sgn in ((0, 1, 2, 1), (0, 2, 1, -1), (1, 2, 0, 1)):
            # E_ij = b t_i t_j - sgn a t_k, E_ji = b t_i t_j + sgn a t_k
            _mul_(th[i], th[j], out=c0)
            _mul_(c0, b, out=c0)
            _mul_(th[k], a, out=c1)
            if sgn > 0:
                _sub(c0, c1, out=E[i, j])
                _add(c0, c1, out=E[j, i])
            else:
                _add(c0, c1, out=E[i, j])
                _sub(c0, c1, out=E[j, i])
        R = self.R
        v1 = self.v1
        for r in range(3):                             # row r of R E
            o = out[r]
            _mul_(E[0], R[r, 0], out=o)
            _mul_(E[1], R[r, 1], out=v1)
            _add(o, v1, out=o)
            _mul_(E[2], R[r, 2], out=v1)
            _add(o, v1, out=o)

    def _dexpinv(self, th: np.ndarray, xi: np.ndarray, out: np.ndarray) -> None:
        """Write xi + 1/2 th x xi + 1/12 th x (th x xi) into out; (3, n)."""
        v1 = self.v1
        _cross(th, xi, v1, self.s1)
        _cross(th, v1, out, self.s1)
        _mul_(out, 1.0 / 12.0, out=out)
        _mul_(v1, 0.5, out=v1)
        _add(out, v1, out=out)
        _add(out, xi, out=out)

    # ------------------------------------------------------------------ step
    def stage1(self, A: np.ndarray) -> None:
        """Evaluate the field at the current state (also gives the metrics of this state)."""
        self.field(A, self.R, self.om, self.Z)

    def finish_step(self, As: tuple, h: float) -> None:
        """Complete the RKMK4 step after :meth:`stage1`; As: coefficients of stages 2-4."""
        m = self.law.m
        rigid = self.law.rigid
        hh = 0.5 * h
        hs = h / 6.0
        th, d, tmp = self.th, self.d2, self.tmp3
        om, oms = self.om, self.oms
        dl, dls = self.Z[:m], self.Zs[:m]
        th_acc, om_acc, dl_acc = self.th_acc, self.om_acc, self.dl_acc
        kom, kdl = self.kom, self.kdl
        xi1 = om if rigid else self.xi
        _mul_(xi1, hs, out=th_acc)
        _mul_(kdl, hs, out=dl_acc)
        if rigid:
            _mul_(kom, hs, out=om_acc)
        _mul_(xi1, hh, out=th)
        for A, c, w, c_next in ((As[0], hh, 2.0 * hs, hh), (As[1], hh, 2.0 * hs, h),
                                (As[2], h, hs, None)):
            # stage input: R exp(c d_prev), Omega + c Omega'_prev, delta + c delta'_prev
            self._exp_right(th, self.Rs)
            _mul_(kdl, c, out=dls)
            _add(dls, dl, out=dls)
            if rigid:
                _mul_(kom, c, out=oms)
                _add(oms, om, out=oms)
            self.field(A, self.Rs, oms, self.Zs)
            self._dexpinv(th, oms if rigid else self.xi, d)
            _mul_(d, w, out=tmp)
            _add(th_acc, tmp, out=th_acc)
            _mul_(kdl, w, out=dls)                     # dls is free after the field
            _add(dl_acc, dls, out=dl_acc)
            if rigid:
                _mul_(kom, w, out=tmp)
                _add(om_acc, tmp, out=om_acc)
            if c_next is not None:
                _mul_(d, c_next, out=th)
        self._exp_right(th_acc, self.Rs)
        self.R, self.Rs = self.Rs, self.R
        _add(dl, dl_acc, out=dl)
        if rigid:
            _add(om, om_acc, out=om)


def _reference_step(Rd: tuple, t: float, h: float,
                    velocity: Callable[[float], Sequence[float]]) -> tuple:
    """
    Return the stage attitudes (R_d2, R_d3, R_d4) and R_d(t + h), 9 floats each.

    Exactly the R_d part of :func:`.kernels.rkmk4_step` (same float operations,
    so the same R_d bit for bit); velocity(t) is the inertial reference velocity (3 floats).
    """
    def xi_d(tt: float, R: tuple) -> tuple:
        u0, u1, u2 = velocity(tt)
        return (R[0] * u0 + R[3] * u1 + R[6] * u2, R[1] * u0 + R[4] * u1 + R[7] * u2,
                R[2] * u0 + R[5] * u1 + R[8] * u2)

    hh = 0.5 * h
    b1 = xi_d(t, Rd)
    tb = (hh * b1[0], hh * b1[1], hh * b1[2])
    Rd2 = _mul(Rd, _rexp(*tb))
    db2 = _dexpinv(tb, xi_d(t + hh, Rd2))
    tb = (hh * db2[0], hh * db2[1], hh * db2[2])
    Rd3 = _mul(Rd, _rexp(*tb))
    db3 = _dexpinv(tb, xi_d(t + hh, Rd3))
    tb = (h * db3[0], h * db3[1], h * db3[2])
    Rd4 = _mul(Rd, _rexp(*tb))
    db4 = _dexpinv(tb, xi_d(t + h, Rd4))
    hs = h / 6.0
    thb = [hs * (p + 2.0 * (q + r) + s) for p, q, r, s in zip(b1, db2, db3, db4)]
    return (Rd2, Rd3, Rd4), _mul(Rd, _rexp(*thb))


@dataclass
class BatchRun:
    """
    Recorded samples of :func:`run_batch` at times t (T,).

    With full_state: X (T, N, 3, 3), X_d (T, 3, 3) (the same for every trajectory),
    rate (T, N, 3) (rigid body; (T, N, 0) otherwise), delta (T, N, m); metrics is then
    empty.  Without: metrics 'attitude_error', 'rate_error', 'internal_model_error', each
    (T, N) or None where not defined, and the states are None.
    """

    t: np.ndarray
    X: Optional[np.ndarray]
    X_d: Optional[np.ndarray]
    rate: Optional[np.ndarray]
    delta: Optional[np.ndarray]
    metrics: dict[str, Optional[np.ndarray]]


def run_batch(scenario: Scenario, n_steps: int, dt: float, X0: np.ndarray,
              X_d0: np.ndarray, rate0: Optional[np.ndarray], delta0: np.ndarray,
              w_of_t: Callable[[float], np.ndarray], record_every: int, full_state: bool,
              internal_model_metric: bool,
              progress: Optional[Callable[[float], None]] = None,
              max_block: int = MAX_BLOCK) -> BatchRun:
    """
    Integrate N trajectories n_steps steps of size dt on SO(3) (continuous mode).

    X0 (N, 3, 3) plant attitudes; X_d0 (3, 3) the common reference attitude; rate0 (N, 3)
    (rigid body) or None; delta0 (N, m); w_of_t(t) the exact exosystem state (m_true,).
    Samples are kept at step 0, every record_every steps and at the last step; the metrics
    (when not full_state) are those of :mod:`.closed_loop`, internal_model_error only if
    internal_model_metric.  progress(fraction) is called about 100 times.
    """
    law = _Law(scenario)
    exo = scenario.exosystem
    h = float(dt)
    N = X0.shape[0]
    if law.rigid and rate0 is None:
        raise ValueError('rate0: required for a rigid_body plant')
    n_blocks = max(1, -(-N // max_block))
    size = -(-N // n_blocks) if N else 0
    slices = [slice(i, min(i + size, N)) for i in range(0, N, size)] if N else []
    blocks = [_Block(law, X0[sl], None if rate0 is None else rate0[sl], delta0[sl])
              for sl in slices]
    rec_steps = [k for k in range(n_steps + 1) if k % record_every == 0 or k == n_steps]
    T = len(rec_steps)
    m = law.m
    X = X_d = rate = delta = None
    metrics: dict[str, Optional[np.ndarray]] = {}
    if full_state:
        X = np.empty((T, N, 3, 3))
        X_d = np.empty((T, 3, 3))
        rate = np.empty((T, N, 3 if law.rigid else 0))
        delta = np.empty((T, N, m))
    else:
        metrics = {'attitude_error': np.empty((T, N)),
                   'rate_error': np.empty((T, N)) if law.rigid else None,
                   'internal_model_error': (np.empty((T, N)) if internal_model_metric
                                            else None)}
    cache: dict[float, list] = {}

    def velocity(t: float) -> list:
        v = cache.get(t)
        if v is None:
            if len(cache) > 4:
                cache.clear()
            v = cache[t] = np.asarray(exo.velocity(w_of_t(t)), dtype=float).tolist()
        return v

    def record(i: int, k: int, Rd: tuple) -> None:
        if full_state:
            X_d[i] = np.reshape(Rd, (3, 3))
            for sl, b in zip(slices, blocks):
                X[i, sl] = np.moveaxis(b.R, -1, 0)
                rate[i, sl] = b.om.T
                delta[i, sl] = b.Z[:m].T
            return
        w_k = w_of_t(k * h)
        for sl, b in zip(slices, blocks):
            _sub(3.0, b.L[12], out=metrics['attitude_error'][i, sl])
            if law.rigid:
                out = metrics['rate_error'][i, sl]
                np.einsum('ij,ij->j', b.x, b.x, out=out)
                np.sqrt(out, out=out)
            if internal_model_metric:
                diff = b.dl_acc                         # free until finish_step
                _sub(b.Z[:m], w_k[:, None], out=diff)
                out = metrics['internal_model_error'][i, sl]
                np.einsum('ij,ij->j', diff, diff, out=out)
                np.sqrt(out, out=out)

    Rd = tuple(np.asarray(X_d0, dtype=float).ravel().tolist())
    tick = max(1, n_steps // 100)
    i_rec = 0
    for k in range(n_steps + 1):
        recording = i_rec < T and rec_steps[i_rec] == k
        if k < n_steps or (recording and not full_state):
            A1 = law.coefficients(Rd)
            for b in blocks:
                b.stage1(A1)
        if recording:
            record(i_rec, k, Rd)
            i_rec += 1
        if k == n_steps:
            break
        stages, Rd_next = _reference_step(Rd, k * h, h, velocity)
        As = tuple(law.coefficients(r) for r in stages)
        for b in blocks:
            b.finish_step(As, h)
        Rd = Rd_next
        if progress is not None and k % tick == 0:
            progress(k / n_steps)
    t = np.asarray([k * h for k in rec_steps])
    return BatchRun(t, X, X_d, rate, delta, metrics)
