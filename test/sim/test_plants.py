"""Tests of lie_regulator_ros.sim.plants: rigid body, kinematic plant, zero-order hold."""

import dataclasses
import types

from lie_regulator_ros.sim import integrators as itg
from lie_regulator_ros.sim import plants
import numpy as np
import pytest
from scipy.integrate import solve_ivp
import scipy.linalg as sla
from scipy.spatial.transform import Rotation

RNG = np.random.default_rng(314)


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


SO3 = types.SimpleNamespace(name='SO3', hat=so3_hat, vee=so3_vee,
                            exp=lambda v: sla.expm(so3_hat(v)))
# a non-compact group for the kinematic plant: the affine group of the line, 2x2 matrices
# [[e^a, b], [0, 1]], algebra coordinates (a, b).
AFF1 = types.SimpleNamespace(
    name='Aff1',
    hat=lambda v: np.stack([np.stack([v[..., 0], v[..., 1]], -1),
                            np.zeros(v.shape[:-1] + (2,))], -2),
    vee=lambda m: np.stack([m[..., 0, 0], m[..., 0, 1]], -1),
    exp=lambda v: sla.expm(AFF1.hat(np.asarray(v, dtype=np.float64))))

J_FULL = np.array([[1.2, 0.1, -0.05], [0.1, 2.0, 0.2], [-0.05, 0.2, 2.9]])


def orth_err(r: np.ndarray) -> float:
    """Return max |R^T R - I| over a batch (..., 3, 3)."""
    return float(np.abs(np.swapaxes(r, -1, -2) @ r - np.eye(3)).max())


def random_rotations(n: int) -> np.ndarray:
    """Return n random rotation matrices (n, 3, 3)."""
    return Rotation.from_rotvec(RNG.normal(size=(n, 3))).as_matrix()


# ----------------------------------------------------------------------------- RigidBody


def test_rigid_body_accepts_diagonal_and_full_inertia():
    """Diagonal entries or a full SPD matrix; J_inv precomputed, arrays read-only."""
    b = plants.RigidBody([1.0, 2.0, 3.0])
    np.testing.assert_array_equal(b.J, np.diag([1.0, 2.0, 3.0]))
    np.testing.assert_allclose(b.J_inv, np.diag([1.0, 0.5, 1.0 / 3.0]), rtol=1e-15)
    f = plants.RigidBody(J_FULL)
    np.testing.assert_allclose(f.J @ f.J_inv, np.eye(3), atol=1e-15)
    np.testing.assert_array_equal(f.J_inv, f.J_inv.T)
    assert f.J.shape == (3, 3) and f.J.dtype == np.float64
    with pytest.raises(ValueError):
        f.J[0, 0] = 5.0
    with pytest.raises(dataclasses.FrozenInstanceError):
        f.J = np.eye(3)
    assert 'RigidBody(J=' in repr(b)


@pytest.mark.parametrize('bad, match', [
    (np.eye(2), r'inertia J: expected shape \(3, 3\) or \(3,\)'),
    ([1.0, 2.0], r'inertia J: expected shape'),
    ('abc', 'inertia J: cannot convert'),
    ([1.0, np.nan, 2.0], 'inertia J: contains NaN/Inf'),
    (np.array([[1.0, 0.5, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]),
     'inertia J: must be symmetric'),
    ([1.0, -1.0, 2.0], r'inertia J: must be symmetric positive definite, eigenvalues \[-1'),
    ([1.0, 0.0, 2.0], r'must be symmetric positive definite, eigenvalues \[0'),
    (np.array([[1.0, 2.0, 0.0], [2.0, 1.0, 0.0], [0.0, 0.0, 1.0]]),
     r'positive definite, eigenvalues \[-1'),
])
def test_rigid_body_rejects_bad_inertia(bad, match):
    """Bad J raises ValueError naming the inertia and what is wrong."""
    with pytest.raises(ValueError, match=match):
        plants.RigidBody(bad)


# ----------------------------------------------------------------------------- field


def test_rigid_body_field_formula_and_batching():
    """(Omega, J^-1 (-Omega ^ J Omega + Gamma)), batched, torque broadcast."""
    body = plants.RigidBody(J_FULL)
    r = random_rotations(6).reshape(2, 3, 3, 3)
    w = RNG.normal(size=(2, 3, 3))
    g = RNG.normal(size=3)
    om, wdot = plants.rigid_body_field(r, w, g, body.J, body.J_inv)
    assert om.shape == wdot.shape == (2, 3, 3)
    np.testing.assert_array_equal(om, w)
    for i in range(2):
        for k in range(3):
            ref = np.linalg.solve(J_FULL, -np.cross(w[i, k], J_FULL @ w[i, k]) + g)
            np.testing.assert_allclose(wdot[i, k], ref, atol=1e-14)


def test_energy_and_momentum_helpers():
    """Energy 1/2 w^T J w, spatial momentum R J w, batched."""
    body = plants.RigidBody(J_FULL)
    r = random_rotations(4)
    w = RNG.normal(size=(4, 3))
    np.testing.assert_allclose(plants.rigid_body_energy(w, body),
                               0.5 * np.einsum('ni,ij,nj->n', w, J_FULL, w), rtol=1e-14)
    np.testing.assert_allclose(plants.rigid_body_momentum(r, w, body),
                               np.einsum('nij,jk,nk->ni', r, J_FULL, w), atol=1e-14)


# ----------------------------------------------------------------------------- step_rigid_body


def test_step_rigid_body_conserves_energy_and_momentum_torque_free():
    """3000 sampled steps of 1e-2 s, torque-free: energy and R J Omega conserved."""
    body = plants.RigidBody(J_FULL)
    r = random_rotations(5)
    w = 1.5 * RNG.normal(size=(5, 3))
    e0 = plants.rigid_body_energy(w, body)
    m0 = plants.rigid_body_momentum(r, w, body)
    for _ in range(3000):
        r, w = plants.step_rigid_body(r, w, np.zeros(3), 1e-2, body)
    assert np.abs(plants.rigid_body_energy(w, body) / e0 - 1.0).max() < 1e-8
    assert np.abs(plants.rigid_body_momentum(r, w, body) - m0).max() < 1e-8 * np.abs(m0).max()
    assert orth_err(r) < 1e-13


def test_step_rigid_body_axisymmetric_closed_form():
    """Torque-free J = diag(I1, I1, I3): R(t) = exp(t m/I1) R0 exp(t nu e3) (see integrators)."""
    i1, i3 = 1.3, 0.6
    body = plants.RigidBody([i1, i1, i3])
    r0 = Rotation.from_rotvec([0.4, -0.2, 0.9]).as_matrix()
    w0 = np.array([0.8, -0.5, 1.7])
    m = r0 @ body.J @ w0
    nu = (1.0 / i3 - 1.0 / i1) * i3 * w0[2]
    r, w = r0, w0
    for _ in range(100):
        r, w = plants.step_rigid_body(r, w, np.zeros(3), 0.05, body, substeps=2)
    r_ex = SO3.exp(5.0 * m / i1) @ r0 @ SO3.exp(5.0 * nu * np.array([0.0, 0.0, 1.0]))
    np.testing.assert_allclose(r, r_ex, atol=1e-8)
    np.testing.assert_allclose(w, body.J_inv @ r_ex.T @ m, atol=1e-8)


@pytest.mark.parametrize('method', ['rkmk4', 'cf4'])
def test_zero_order_hold_equals_integrating_constant_torque(method: str):
    """step_rigid_body(.., substeps=n) == n integrator steps of dt/n with the torque held."""
    body = plants.RigidBody(J_FULL)
    r = random_rotations(3)
    w = RNG.normal(size=(3, 3))
    g = RNG.normal(size=(3, 3))

    def field(t, rr, ww):
        return ww[..., None, :], (g - np.cross(ww, ww @ body.J)) @ body.J_inv

    rz, wz = plants.step_rigid_body(r, w, g, 0.2, body, substeps=4, method=method)
    ri, wi = itg.integrate(itg.SO3_STEPS[method], field, 0.0, r[:, None], w, 0.05, 4)
    np.testing.assert_allclose(rz, ri[:, 0], atol=1e-15)
    np.testing.assert_allclose(wz, wi, atol=1e-15)


def test_zero_order_hold_matches_solve_ivp_and_converges_with_substeps():
    """Piecewise-constant torque over 4 samples vs DOP853 per sample; error ~ substeps^-4."""
    body = plants.RigidBody(J_FULL)
    r0 = Rotation.from_rotvec([0.3, -0.8, 0.2]).as_matrix()
    w0 = np.array([1.0, 0.4, -0.7])
    torques = RNG.normal(size=(4, 3))
    dt = 0.25

    def rhs(t, y, g):
        rr, ww = y[:9].reshape(3, 3), y[9:]
        return np.concatenate([(rr @ so3_hat(ww)).ravel(),
                               body.J_inv @ (g - np.cross(ww, body.J @ ww))])

    y = np.concatenate([r0.ravel(), w0])
    for g in torques:
        y = solve_ivp(rhs, (0.0, dt), y, args=(g,), method='DOP853', rtol=1e-12,
                      atol=1e-12).y[:, -1]
    errs = []
    for n in (1, 2, 4, 8):
        r, w = r0, w0
        for g in torques:
            r, w = plants.step_rigid_body(r, w, g, dt, body, substeps=n)
        errs.append(max(np.abs(r.ravel() - y[:9]).max(), np.abs(w - y[9:]).max()))
    s = -np.polyfit(np.log([1, 2, 4, 8]), np.log(errs), 1)[0]
    assert 3.7 <= s <= 4.3, (s, errs)
    assert errs[-1] < 2e-8


def test_step_rigid_body_batched_and_broadcast():
    """Batch (2, 3) of R, one shared omega (3,) and torque (3,): equals per-sample."""
    body = plants.RigidBody([1.0, 2.0, 3.0])
    r = random_rotations(6).reshape(2, 3, 3, 3)
    w = np.array([0.3, -1.2, 0.8])
    g = np.array([0.1, 0.0, -0.2])
    rb, wb = plants.step_rigid_body(r, w, g, 0.1, body, substeps=3)
    assert rb.shape == (2, 3, 3, 3) and wb.shape == (2, 3, 3)
    for i, k in [(0, 0), (1, 2)]:
        ri, wi = plants.step_rigid_body(r[i, k], w, g, 0.1, body, substeps=3)
        np.testing.assert_allclose(rb[i, k], ri, atol=1e-15)
        np.testing.assert_allclose(wb[i, k], wi, atol=1e-15)


@pytest.mark.parametrize('kwargs, match', [
    (dict(dt=0.0), 'dt: must be a positive finite number'),
    (dict(dt=-0.1), 'dt: must be a positive'),
    (dict(dt=float('nan')), 'dt: must be a positive'),
    (dict(dt='x'), 'dt: must be a positive'),
    (dict(substeps=0), 'substeps: must be an integer >= 1'),
    (dict(substeps=1.5), 'substeps: must be an integer'),
    (dict(method='euler'), 'method: must be one of'),
    (dict(R=np.eye(3)[:2]), r'R: expected shape \(\.\.\., 3, 3\)'),
    (dict(omega=np.zeros(2)), r'omega: expected shape \(\.\.\., 3\)'),
    (dict(torque=np.array([0.0, np.inf, 0.0])), 'torque: contains NaN/Inf'),
    (dict(omega=np.zeros((2, 3)), torque=np.zeros((3, 3))), 'broadcast'),
])
def test_step_rigid_body_validation(kwargs, match):
    """Bad arguments raise ValueError naming the argument."""
    args = dict(R=np.eye(3), omega=np.zeros(3), torque=np.zeros(3), dt=0.1,
                body=plants.RigidBody([1.0, 1.0, 1.0]))
    args.update(kwargs)
    with pytest.raises(ValueError, match=match):
        plants.step_rigid_body(**args)


# ----------------------------------------------------------------------------- kinematic


def test_step_kinematic_is_exact_exponential():
    """step_kinematic(R, xi, dt) = R exp(dt xi); half steps compose for a held velocity."""
    r = random_rotations(4)
    xi = RNG.normal(size=(4, 3))
    out = plants.step_kinematic(r, xi, 0.3, SO3)
    ref = (Rotation.from_matrix(r) * Rotation.from_rotvec(0.3 * xi)).as_matrix()
    np.testing.assert_allclose(out, ref, atol=1e-14)
    two = plants.step_kinematic(plants.step_kinematic(r, xi, 0.15, SO3), xi, 0.15, SO3)
    np.testing.assert_allclose(two, out, atol=1e-14)


def test_step_kinematic_other_group():
    """On Aff(1): X exp(dt xi) keeps the affine structure [[e^a, b], [0, 1]]."""
    x = np.array([[2.0, -1.0], [0.0, 1.0]])
    xi = np.array([0.5, 1.5])
    out = plants.step_kinematic(x, xi, 0.4, AFF1)
    np.testing.assert_allclose(out, x @ sla.expm(0.4 * AFF1.hat(xi)), atol=1e-15)
    np.testing.assert_allclose(out[1], [0.0, 1.0], atol=1e-15)


@pytest.mark.parametrize('args, match', [
    ((np.eye(3), np.zeros(3), 0.0), 'dt: must be a positive'),
    ((np.eye(3), np.array([np.nan, 0.0, 0.0]), 0.1), 'xi: contains NaN/Inf'),
    ((np.zeros((3, 2)), np.zeros(3), 0.1), r'X: expected shape \(\.\.\., n, n\)'),
    ((np.eye(3), np.float64(1.0), 0.1), r'xi: expected shape \(\.\.\., k\)'),
])
def test_step_kinematic_validation(args, match):
    """Bad arguments raise ValueError naming the argument."""
    with pytest.raises(ValueError, match=match):
        plants.step_kinematic(*args, SO3)


@pytest.mark.parametrize('method', ['rkmk4', 'cf4'])
def test_kinematic_plant_field_with_generic_integrator(method: str):
    """Constant input: exact; u(t) = exp(-tb) a + b: matches exp(a) exp(b) at t = 1."""
    x0 = SO3.exp(np.array([0.1, 0.2, 0.3]))
    u_const = np.array([0.7, -0.4, 1.2])
    field = plants.kinematic_plant_field(lambda t, x: u_const)
    (x,), z = itg.GENERIC_STEPS[method](field, 0.0, (x0,), np.zeros(0), 0.8, (SO3,))
    np.testing.assert_allclose(x, x0 @ SO3.exp(0.8 * u_const), atol=1e-14)
    assert z.shape == (0,)

    a = np.array([0.3, -0.7, 1.1])
    b = np.array([-0.9, 0.4, 0.6])
    field = plants.kinematic_plant_field(lambda t, x: SO3.exp(-t * b) @ a + b)
    step = itg.GENERIC_STEPS[method]
    xs, z = (np.eye(3),), np.zeros(0)
    for i in range(40):
        xs, z = step(field, i / 40, xs, z, 1 / 40, (SO3,))
    np.testing.assert_allclose(xs[0], SO3.exp(a) @ SO3.exp(b), atol=3e-8)


def test_with_lie_core_group_if_available():
    """The lie core's SO(3) group object works in step_kinematic."""
    so3 = pytest.importorskip('lie_regulator_ros.lie.so3')
    r = random_rotations(2)
    xi = RNG.normal(size=(2, 3))
    np.testing.assert_allclose(plants.step_kinematic(r, xi, 0.2, so3.GROUP),
                               plants.step_kinematic(r, xi, 0.2, SO3), atol=1e-14)
