"""
Tests of lie_regulator_ros.sim.integrators: order, structure preservation, equivalences.

The SO(3) and SL(3) helpers below are local and independent of the module under test
(exponentials by scipy.linalg.expm), so that the Rodrigues kernels are checked against them.
"""

import functools
import time
import types

from hypothesis import given, settings
from hypothesis import strategies as st
from lie_regulator_ros.sim import integrators as itg
import numpy as np
import pytest
from scipy.integrate import solve_ivp
import scipy.linalg as sla
from scipy.spatial.transform import Rotation

# ----------------------------------------------------------------------------- local groups


def so3_hat(v: np.ndarray) -> np.ndarray:
    """Return hat(v), (..., 3) -> (..., 3, 3)."""
    v = np.asarray(v, dtype=np.float64)
    z = np.zeros(v.shape[:-1])
    return np.stack([z, -v[..., 2], v[..., 1], v[..., 2], z, -v[..., 0],
                     -v[..., 1], v[..., 0], z], axis=-1).reshape(v.shape[:-1] + (3, 3))


def so3_vee(m: np.ndarray) -> np.ndarray:
    """Return vee of the antisymmetric part, (..., 3, 3) -> (..., 3)."""
    return 0.5 * np.stack([m[..., 2, 1] - m[..., 1, 2], m[..., 0, 2] - m[..., 2, 0],
                           m[..., 1, 0] - m[..., 0, 1]], axis=-1)


def so3_exp(v: np.ndarray) -> np.ndarray:
    """Return expm(hat(v)) by scipy, (..., 3) -> (..., 3, 3)."""
    return sla.expm(so3_hat(v))


# name 'SO3' selects the cross-product commutator, the other one the matrix commutator.
SO3 = types.SimpleNamespace(name='SO3', hat=so3_hat, vee=so3_vee, exp=so3_exp)
SO3_MATRIX = types.SimpleNamespace(name='so3-as-matrices', hat=so3_hat, vee=so3_vee,
                                   exp=so3_exp)

# sl(3): traceless 3x3, basis of 8 elementary matrices (orthonormal for tr(A^T B)).
_SL3_BASIS = np.zeros((8, 3, 3))
for _i, (_r, _c) in enumerate([(0, 1), (0, 2), (1, 0), (1, 2), (2, 0), (2, 1)]):
    _SL3_BASIS[_i, _r, _c] = 1.0
_SL3_BASIS[6] = np.diag([1.0, -1.0, 0.0]) / np.sqrt(2.0)
_SL3_BASIS[7] = np.diag([1.0, 1.0, -2.0]) / np.sqrt(6.0)


def sl3_hat(v: np.ndarray) -> np.ndarray:
    """Return sum_i v_i E_i, (..., 8) -> (..., 3, 3)."""
    return np.einsum('...i,ijk->...jk', v, _SL3_BASIS)


def sl3_vee(m: np.ndarray) -> np.ndarray:
    """Return the coordinates of the traceless part, (..., 3, 3) -> (..., 8)."""
    return np.einsum('...jk,ijk->...i', m, _SL3_BASIS)


SL3 = types.SimpleNamespace(name='SL3', hat=sl3_hat, vee=sl3_vee,
                            exp=lambda v: sla.expm(sl3_hat(v)))

DTS = np.array([0.1, 0.05, 0.025, 0.0125])
METHODS = ['rkmk4', 'cf4']
RNG = np.random.default_rng(20240611)


def slope(dts: np.ndarray, errs: list) -> float:
    """Least-squares slope of log(err) against log(dt)."""
    return float(np.polyfit(np.log(dts), np.log(np.asarray(errs)), 1)[0])


def orth_err(r: np.ndarray) -> float:
    """Return max |R^T R - I| over a batch (..., 3, 3)."""
    return float(np.abs(np.swapaxes(r, -1, -2) @ r - np.eye(3)).max())


def generic_step(method: str, groups: tuple):
    """Bind ``groups`` to a generic step so that it fits :func:`itg.integrate`."""
    return functools.partial(itg.GENERIC_STEPS[method], groups=groups)


# ----------------------------------------------------------------------------- kernels


def test_so3_exp_matches_scipy_including_tiny_and_large_angles():
    """so3_exp equals Rotation.from_rotvec for angles 0 .. pi (and beyond), both kernels."""
    axes = RNG.normal(size=(12, 3))
    axes /= np.linalg.norm(axes, axis=-1, keepdims=True)
    angles = np.array([0.0, 1e-300, 1e-20, 1e-9, 1e-6, 1e-3, 0.3, 1.0, 2.5,
                       np.pi - 1e-9, np.pi, 7.0])
    v = axes * angles[:, None]
    ref = Rotation.from_rotvec(v).as_matrix()
    small = itg.so3_exp(v)                                  # matrix kernel
    big = itg.so3_exp(np.broadcast_to(v, (40,) + v.shape))  # 480 vectors: flat kernel
    assert small.shape == (12, 3, 3) and big.shape == (40, 12, 3, 3)
    assert np.abs(small - ref).max() < 2e-15
    assert np.abs(big - ref).max() < 2e-15
    assert orth_err(small) < 2e-15 and orth_err(big) < 2e-15
    np.testing.assert_array_equal(itg.so3_exp(np.zeros(3)), np.eye(3))
    # near 0 the antisymmetric part carries the angle to full relative precision
    v = np.array([3e-9, -1e-9, 2e-9])
    np.testing.assert_allclose(so3_vee(itg.so3_exp(v)), v, rtol=1e-15)


def test_commutator_cross_product_equals_matrix_commutator():
    """For SO(3) the bracket is the cross product; both code paths agree."""
    u, v = RNG.normal(size=(2, 5, 3))
    np.testing.assert_allclose(itg.commutator(SO3, u, v), np.cross(u, v), atol=1e-14)
    np.testing.assert_allclose(itg.commutator(SO3_MATRIX, u, v), np.cross(u, v), atol=1e-14)


def test_dexpinv_truncation_error_is_fourth_order():
    """
    d/ds exp(u + s a) exp(u)^-1 at s = 0 is hat(v) when a = dexp^-1_u(v), up to O(|u|^4).

    The derivative is taken by central differences of scipy's expm, independent of the
    series; the residual must shrink by ~2^4 = 16 each time u is halved.
    """
    u0 = np.array([0.4, -0.3, 0.5])
    v = np.array([0.2, 0.7, -0.1])
    res = []
    for scale in (1.0, 0.5, 0.25):
        u = scale * u0
        r = 0.0
        for group in (SO3, SO3_MATRIX):
            a = itg.dexpinv(group, u, v)
            eps = 1e-4
            d = (so3_exp(u + eps * a) - so3_exp(u - eps * a)) / (2 * eps) @ so3_exp(u).T
            r = max(r, np.abs(so3_vee(d) - v).max())
        res.append(r)
    ratios = np.array(res[:-1]) / np.array(res[1:])
    assert np.all((ratios > 12) & (ratios < 20)), ratios
    assert res[0] < 1e-2


# ----------------------------------------------------------------------------- order tests


A_VEC = np.array([0.3, -0.7, 1.1])
B_VEC = np.array([-0.9, 0.4, 0.6])


def omega_ab(t: float) -> np.ndarray:
    """Body velocity of R(t) = exp(t a) exp(t b): Omega(t) = exp(-t b) a + b."""
    return so3_exp(-t * B_VEC) @ A_VEC + B_VEC


def test_known_solution_body_velocity_derivation():
    """Double-check Omega(t) of R(t) = exp(ta) exp(tb) by central differences."""
    for t in (0.0, 0.37, 1.0):
        eps = 1e-6
        r = so3_exp(t * A_VEC) @ so3_exp(t * B_VEC)
        rp = so3_exp((t + eps) * A_VEC) @ so3_exp((t + eps) * B_VEC)
        rm = so3_exp((t - eps) * A_VEC) @ so3_exp((t - eps) * B_VEC)
        body = so3_vee(r.T @ (rp - rm) / (2 * eps))
        np.testing.assert_allclose(body, omega_ab(t), atol=1e-9)


@pytest.mark.parametrize('method', METHODS)
@pytest.mark.parametrize('path', ['fast', 'generic-so3', 'generic-matrix'])
def test_order_four_on_known_so3_solution(method: str, path: str):
    """Global error at t = 1 of R' = R Omega(t)_x scales like dt^4."""
    r_exact = so3_exp(A_VEC) @ so3_exp(B_VEC)
    errs = []
    for dt in DTS:
        n = int(round(1.0 / dt))
        if path == 'fast':
            def field(t, r, z):
                return omega_ab(t)[None, :], z
            r, _ = itg.integrate(itg.SO3_STEPS[method], field, 0.0, np.eye(3)[None],
                                 np.zeros(0), dt, n)
            r = r[0]
        else:
            group = SO3 if path == 'generic-so3' else SO3_MATRIX

            def field(t, xs, z):
                return (omega_ab(t),), z
            (r,), _ = itg.integrate(generic_step(method, (group,)), field, 0.0,
                                    (np.eye(3),), np.zeros(0), dt, n)
        assert orth_err(r) < 1e-14
        errs.append(np.linalg.norm(r - r_exact))
    s = slope(DTS, errs)
    assert 3.7 <= s <= 4.3, (s, errs)
    assert errs[-1] < 1e-9


@pytest.mark.parametrize('method', METHODS)
def test_order_four_on_known_sl3_solution(method: str):
    """Generic path on SL(3): X(t) = expm(tA) expm(tB), xi(t) = vee(e^{-tB} A e^{tB}) + b."""
    a = np.array([0.3, -0.5, 0.2, 0.4, -0.6, 0.1, 0.5, -0.3])
    b = np.array([-0.2, 0.3, 0.6, -0.1, 0.2, 0.4, -0.4, 0.2])
    ma, mb = sl3_hat(a), sl3_hat(b)

    def field(t, xs, z):
        return (sl3_vee(sla.expm(-t * mb) @ ma @ sla.expm(t * mb)) + b,), z

    x_exact = sla.expm(ma) @ sla.expm(mb)
    errs = []
    for dt in DTS:
        (x,), _ = itg.integrate(generic_step(method, (SL3,)), field, 0.0, (np.eye(3),),
                                np.zeros(0), dt, int(round(1.0 / dt)))
        assert abs(np.linalg.det(x) - 1.0) < 1e-13
        errs.append(np.linalg.norm(x - x_exact))
    s = slope(DTS, errs)
    assert 3.7 <= s <= 4.3, (s, errs)


# axisymmetric torque-free rigid body: closed-form solution of the coupled problem
I1, I3 = 1.3, 0.6
J_AXI = np.diag([I1, I1, I3])
R0_AXI = Rotation.from_rotvec([0.4, -0.2, 0.9]).as_matrix()
W0_AXI = np.array([0.8, -0.5, 1.7])


def axisymmetric_solution(t: float):
    """
    Return (R(t), Omega(t)) of the torque-free axisymmetric body J = diag(I1, I1, I3).

    With m = R0 J Omega0 (spatial momentum) and nu = (1/I3 - 1/I1) I3 Omega0_3,
    R(t) = exp(t m / I1) R0 exp(t nu e3) and Omega(t) = J^-1 R(t)^T m, since then
    R^T R' = hat(R^T m / I1 + nu e3) = hat(J^-1 R^T m).
    """
    m = R0_AXI @ J_AXI @ W0_AXI
    nu = (1.0 / I3 - 1.0 / I1) * I3 * W0_AXI[2]
    r = so3_exp(t * m / I1) @ R0_AXI @ so3_exp(t * nu * np.array([0.0, 0.0, 1.0]))
    return r, np.linalg.solve(J_AXI, r.T @ m)


def torque_free_fast_field(j: np.ndarray):
    """SO(3)^1 x R^3 field of the torque-free body with inertia j."""
    j_inv = np.linalg.inv(j)

    def field(t, r, w):
        return w[..., None, :], (-np.cross(w, w @ j)) @ j_inv
    return field


@pytest.mark.parametrize('method', METHODS)
@pytest.mark.parametrize('path', ['fast', 'generic'])
def test_order_four_coupled_rigid_body_closed_form(method: str, path: str):
    """Coupled group + vector problem with a known solution: error at t = 2 ~ dt^4."""
    t_end = 2.0
    r_ex, w_ex = axisymmetric_solution(t_end)
    fast = torque_free_fast_field(J_AXI)
    errs = []
    for dt in DTS:
        n = int(round(t_end / dt))
        if path == 'fast':
            r, w = itg.integrate(itg.SO3_STEPS[method], fast, 0.0, R0_AXI[None], W0_AXI, dt,
                                 n)
            r = r[0]
        else:
            def field(t, xs, w):
                om, wdot = fast(t, xs[0][None], w)
                return (om[0],), wdot
            (r,), w = itg.integrate(generic_step(method, (SO3,)), field, 0.0, (R0_AXI,),
                                    W0_AXI, dt, n)
        errs.append(max(np.abs(r - r_ex).max(), np.abs(w - w_ex).max()))
    s = slope(DTS, errs)
    assert 3.7 <= s <= 4.3, (s, errs)
    assert errs[-1] < 1e-8


J_ASYM = np.array([[1.2, 0.1, -0.05], [0.1, 2.0, 0.2], [-0.05, 0.2, 2.9]])
R0_ASYM = Rotation.from_rotvec([0.2, 0.5, -0.4]).as_matrix()
W0_ASYM = np.array([0.7, -1.3, 0.9])


@functools.lru_cache(maxsize=None)
def quaternion_reference(t_end: float):
    """
    Torque-free body by DOP853 (rtol 1e-12) on the quaternion formulation.

    q' = q (x) (Omega, 0) / 2 (scalar-last Hamilton product), J Omega' = -Omega ^ J Omega.
    Returns (R(t_end), Omega(t_end)).
    """
    j_inv = np.linalg.inv(J_ASYM)

    def rhs(t, y):
        v, s, w = y[:3], y[3], y[4:]
        qdot = 0.5 * np.concatenate([s * w + np.cross(v, w), [-v @ w]])
        return np.concatenate([qdot, j_inv @ -np.cross(w, J_ASYM @ w)])

    y0 = np.concatenate([Rotation.from_matrix(R0_ASYM).as_quat(), W0_ASYM])
    sol = solve_ivp(rhs, (0.0, t_end), y0, method='DOP853', rtol=1e-12, atol=1e-12)
    q = sol.y[:4, -1]
    return Rotation.from_quat(q / np.linalg.norm(q)).as_matrix(), sol.y[4:, -1]


@pytest.mark.parametrize('method', METHODS)
def test_rigid_body_against_solve_ivp_quaternion(method: str):
    """Asymmetric (non-diagonal) J: agreement with an independent DOP853 solution, order 4."""
    t_end = 2.0
    r_ref, w_ref = quaternion_reference(t_end)
    field = torque_free_fast_field(J_ASYM)
    errs = []
    for dt in DTS:
        r, w = itg.integrate(itg.SO3_STEPS[method], field, 0.0, R0_ASYM[None], W0_ASYM, dt,
                             int(round(t_end / dt)))
        errs.append(max(np.abs(r[0] - r_ref).max(), np.abs(w - w_ref).max()))
    s = slope(DTS, errs)
    assert 3.7 <= s <= 4.3, (s, errs)
    assert errs[-1] < 1e-7


@pytest.mark.parametrize('method', METHODS)
def test_torque_free_energy_and_momentum_conservation(method: str):
    """10^4 steps (100 s) at dt = 1e-2: energy and spatial momentum drift stay tiny."""
    field = torque_free_fast_field(J_ASYM)
    r, w = itg.integrate(itg.SO3_STEPS[method], field, 0.0, R0_ASYM[None], W0_ASYM, 1e-2,
                         10_000)
    e0 = 0.5 * W0_ASYM @ J_ASYM @ W0_ASYM
    m0 = R0_ASYM @ J_ASYM @ W0_ASYM
    assert abs(0.5 * w @ J_ASYM @ w - e0) / e0 < 1e-8
    assert np.abs(r[0] @ J_ASYM @ w - m0).max() / np.linalg.norm(m0) < 1e-8
    assert orth_err(r) < 1e-13


# ----------------------------------------------------------------------------- structure


def _long_run(n_steps: int, batch: int, dt: float = 1e-2):
    rng = np.random.default_rng(7)
    field = torque_free_fast_field(np.diag([1.0, 2.0, 3.5]))
    r = Rotation.from_rotvec(rng.normal(size=(batch, 3))).as_matrix()[:, None]
    w = 2.0 * rng.normal(size=(batch, 3))
    step = itg.so3_rkmk4_step
    for i in range(n_steps):                 # sequential steps of the real integrator
        r, w = step(field, i * dt, r, w, dt)
    return r


def test_orthogonality_preserved_without_reorthonormalisation():
    """10^4 sequential RKMK4 steps on 8 bodies: |R^T R - I| stays at round-off."""
    r = _long_run(10_000, 8)
    assert orth_err(r) < 1e-12
    assert np.abs(np.linalg.det(r) - 1.0).max() < 1e-12


@pytest.mark.slow
def test_orthogonality_after_many_steps():
    """
    10^5 sequential RKMK4 steps of the batched integrator (dt = 1e-2): |R^T R - I| < 1e-12.

    The 10^6-step requirement is tested on the simulator's single-trajectory integrator
    (test_scalar_orthogonality.py), which is ~2x cheaper per step.
    """
    start = time.perf_counter()
    r = _long_run(100_000, 1)
    assert orth_err(r) < 1e-12, orth_err(r)
    assert np.abs(np.linalg.det(r) - 1.0).max() < 1e-12
    print(f'10^5 steps in {time.perf_counter() - start:.1f} s, |RtR - I| = {orth_err(r):.2e}')


def test_orthogonality_flat_kernel_large_batch():
    """Large batches use the flat kernels; 2000 steps on 512 bodies stay orthogonal."""
    r = _long_run(2000, 512, dt=5e-2)
    assert orth_err(r) < 1e-13


@settings(max_examples=40, deadline=None)
@given(st.lists(st.floats(-20.0, 20.0), min_size=6, max_size=6),
       st.floats(1e-6, 2.0), st.sampled_from(METHODS))
def test_one_step_stays_in_so3_for_any_velocity(vals, dt, method):
    """Even huge |Omega| dt (tens of radians per step) keeps R exactly in SO(3)."""
    w = np.array(vals[:3])
    r0 = so3_exp(np.array(vals[3:]) * 0.1)[None]
    field = torque_free_fast_field(J_ASYM)
    r, w1 = itg.SO3_STEPS[method](field, 0.0, r0, w, dt)
    assert orth_err(r) < 1e-13
    assert abs(np.linalg.det(r[0]) - 1.0) < 1e-13
    assert np.all(np.isfinite(w1))


@pytest.mark.parametrize('method', METHODS)
def test_constant_velocity_is_exact(method: str):
    """For a constant body velocity one step is X exp(dt xi) to round-off, any dt."""
    xi = np.array([1.1, -2.3, 0.7])
    x0 = so3_exp(np.array([0.3, 0.2, -0.1]))
    for dt in (0.01, 0.5, 3.0):
        (x,), _ = itg.GENERIC_STEPS[method](lambda t, xs, z: ((xi,), z), 0.0, (x0,),
                                            np.zeros(0), dt, (SO3,))
        np.testing.assert_allclose(x, x0 @ so3_exp(dt * xi), atol=5e-15)
        r, _ = itg.SO3_STEPS[method](lambda t, r, z: (xi[None], z), 0.0, x0[None],
                                     np.zeros(0), dt)
        np.testing.assert_allclose(r[0], x0 @ so3_exp(dt * xi), atol=5e-15)


def test_no_group_factor_is_classical_rk4():
    """With groups=() RKMK4 and CF4 reduce to classical RK4 on z (hand-written here)."""
    a = np.array([[0.0, 1.0], [-4.0, -0.3]])

    def f(t, z):
        return z @ a.T + np.array([0.0, np.sin(t)])

    z0 = np.array([1.0, -0.5])
    for method in METHODS:
        z, t, h = z0, 0.0, 0.1
        _, z_step = itg.GENERIC_STEPS[method](lambda t, xs, z: ((), f(t, z)), t, (), z, h, ())
        k1 = f(t, z)
        k2 = f(t + h / 2, z + h / 2 * k1)
        k3 = f(t + h / 2, z + h / 2 * k2)
        k4 = f(t + h, z + h * k3)
        np.testing.assert_allclose(z_step, z + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4), rtol=1e-15,
                                   atol=1e-16)


# ----------------------------------------------------------------------------- equivalences


S_EXO = np.array([[0.0, 1.3], [-1.3, 0.0]])
C_EXO = np.array([[0.5, 0.0], [0.0, 0.4], [0.3, -0.2]])
J_CL = np.diag([0.8, 1.1, 1.6])


def _closed_loop_pieces(t, r, rd, z):
    """Return the pieces of a coupled R, R_d, (Omega, w) system; R_d' = hat(C w) R_d."""
    w, ex = z[..., :3], z[..., 3:]
    err = so3_vee(np.swapaxes(rd, -1, -2) @ r)
    torque = -2.0 * err - 1.5 * w + np.sin(t)
    omega_d = ex @ C_EXO.T                                   # spatial velocity of R_d
    xi_d = (np.swapaxes(rd, -1, -2) @ omega_d[..., None])[..., 0]   # Ad_{R_d^-1} omega_d
    wdot = np.linalg.solve(J_CL, (torque - np.cross(w, w @ J_CL))[..., None])[..., 0]
    return w, xi_d, np.concatenate([wdot, ex @ S_EXO.T], axis=-1)


def fast_closed_loop(t, r, z):
    """Return the fast-path form of the test system: r (..., 2, 3, 3) stacks (R, R_d)."""
    w, xi_d, zdot = _closed_loop_pieces(t, r[..., 0, :, :], r[..., 1, :, :], z)
    return np.stack([w, xi_d], axis=-2), zdot


def generic_closed_loop(t, xs, z):
    """Return the generic-path form of the test system: xs = (R, R_d)."""
    w, xi_d, zdot = _closed_loop_pieces(t, xs[0], xs[1], z)
    return (w, xi_d), zdot


def _random_closed_loop_state(batch):
    r = so3_exp(RNG.normal(size=batch + (2, 3)))
    z = RNG.normal(size=batch + (5,))
    return r, z


@pytest.mark.parametrize('method', METHODS)
@pytest.mark.parametrize('batch', [(), (3,), (200,)])
def test_fast_path_equals_generic_path(method: str, batch: tuple):
    """
    SO(3)^2 x R^5 fast path == generic path with two SO(3) factors.

    The (200,) batch stacks 400 rotations, so it runs the flat kernels.
    """
    r, z = _random_closed_loop_state(batch)
    step_fast = itg.SO3_STEPS[method]
    step_gen = itg.GENERIC_STEPS[method]
    for group in (SO3, SO3_MATRIX):
        rf, zf = r, z
        xs, zg = (r[..., 0, :, :], r[..., 1, :, :]), z
        for i in range(3):
            rf, zf = step_fast(fast_closed_loop, 0.1 * i, rf, zf, 0.1)
            xs, zg = step_gen(generic_closed_loop, 0.1 * i, xs, zg, 0.1, (group, group))
        np.testing.assert_allclose(rf[..., 0, :, :], xs[0], atol=1e-13)
        np.testing.assert_allclose(rf[..., 1, :, :], xs[1], atol=1e-13)
        np.testing.assert_allclose(zf, zg, atol=1e-13)


@pytest.mark.parametrize('method', METHODS)
def test_batched_equals_per_sample(method: str):
    """A (4, 2) batch (matrix kernel) and a (400, 1) batch (flat kernel) equal per-sample runs."""
    for batch in ((4, 2), (400, 1)):
        r, z = _random_closed_loop_state(batch)
        rb, zb = itg.integrate(itg.SO3_STEPS[method], fast_closed_loop, 0.0, r, z, 0.05, 10)
        for idx in [(0, 0), (3, 1), (1, 0)] if batch == (4, 2) else [(0, 0), (399, 0)]:
            ri, zi = itg.integrate(itg.SO3_STEPS[method], fast_closed_loop, 0.0, r[idx],
                                   z[idx], 0.05, 10)
            np.testing.assert_allclose(rb[idx], ri, atol=1e-14)
            np.testing.assert_allclose(zb[idx], zi, atol=1e-14)


def test_right_invariant_reference_via_adjoint():
    """
    R_d' = hat(omega_d) R_d passed as xi = Ad_{R_d^-1} omega_d = R_d^T omega_d.

    For constant omega_d, R_d(t) = exp(t omega_d) R_d0 and xi = R_d0^T omega_d is constant
    along it, so the integrator must reproduce it to round-off even with large steps.
    """
    omega_d = np.array([0.4, -1.0, 0.8])
    rd0 = so3_exp(np.array([0.5, 0.1, -0.3]))

    def field(t, r, z):
        return (np.swapaxes(r[..., 0, :, :], -1, -2) @ omega_d)[..., None, :], z

    for method in METHODS:
        for dt in (0.01, 0.25, 1.0):
            r, _ = itg.integrate(itg.SO3_STEPS[method], field, 0.0, rd0[None], np.zeros(0),
                                 dt, int(round(2.0 / dt)))
            np.testing.assert_allclose(r[0], so3_exp(2.0 * omega_d) @ rd0, atol=1e-13)


def test_with_lie_core_group_if_available():
    """The lie core's SO(3) MatrixLieGroup plugs into the generic steps (same result)."""
    so3 = pytest.importorskip('lie_regulator_ros.lie.so3')
    group = so3.GROUP
    r, z = _random_closed_loop_state((3,))
    xs = (r[..., 0, :, :], r[..., 1, :, :])
    for method in METHODS:
        xs_l, z_l = itg.GENERIC_STEPS[method](generic_closed_loop, 0.0, xs, z, 0.1,
                                              (group, group))
        rf, zf = itg.SO3_STEPS[method](fast_closed_loop, 0.0, r, z, 0.1)
        np.testing.assert_allclose(xs_l[0], rf[..., 0, :, :], atol=1e-13)
        np.testing.assert_allclose(xs_l[1], rf[..., 1, :, :], atol=1e-13)
        np.testing.assert_allclose(z_l, zf, atol=1e-13)


# ----------------------------------------------------------------------------- driver


def test_integrate_driver_times_and_validation():
    """The driver passes t0 + i dt to the step and validates n_steps and dt."""
    seen = []

    def step(field, t, x, z, dt):
        seen.append(t)
        return x, z + dt

    x, z = itg.integrate(step, None, 1.0, 'X', np.zeros(1), 0.1, 4)
    assert x == 'X' and z[0] == pytest.approx(0.4)
    assert seen == [1.0, 1.1, 1.2, 1.0 + 3 * 0.1]
    assert itg.integrate(step, None, 0.0, 'X', np.zeros(1), 0.1, 0)[1][0] == 0.0
    with pytest.raises(ValueError, match='n_steps'):
        itg.integrate(step, None, 0.0, 'X', np.zeros(1), 0.1, -1)
    with pytest.raises(ValueError, match='n_steps'):
        itg.integrate(step, None, 0.0, 'X', np.zeros(1), 0.1, 2.5)
    with pytest.raises(ValueError, match='dt'):
        itg.integrate(step, None, 0.0, 'X', np.zeros(1), float('nan'), 2)


def test_default_method_and_registries():
    """The default method exists in both registries."""
    assert itg.DEFAULT_METHOD == 'rkmk4'
    assert set(itg.GENERIC_STEPS) == set(itg.SO3_STEPS) == {'rkmk4', 'cf4'}
