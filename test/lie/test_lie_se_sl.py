"""Group-specific tests for SE(2), SE(3) and SL(3): explicit forms, branches, log domain."""

from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays
import numpy as np
import pytest
import scipy.linalg

from lie_regulator_ros.lie import se2, se3, sl3, so3

SETTINGS = settings(max_examples=30, deadline=None)


def tangent(k: int, bound: float = 3.0):
    return arrays(np.float64, (k,), elements=st.floats(-bound, bound, allow_subnormal=False))


def test_se3_hat_layout():
    xi = np.array([1.0, 2.0, 3.0, 0.1, 0.2, 0.3])
    u = se3.hat(xi)
    assert np.array_equal(u[:3, :3], so3.hat(xi[3:]))
    assert np.array_equal(u[:3, 3], xi[:3])
    assert np.array_equal(u[3], np.zeros(4))


def test_se2_hat_layout():
    assert np.array_equal(se2.hat([1.0, 2.0, 0.5]),
                          [[0.0, -0.5, 1.0], [0.5, 0.0, 2.0], [0.0, 0.0, 0.0]])


@SETTINGS
@given(xi=tangent(6, 4.0), p=tangent(3, 10.0))
def test_se3_adjoint_matrix_explicit_form_and_action(xi, p):
    x = se3.exp(xi)
    r, t = x[:3, :3], x[:3, 3]
    expected = np.block([[r, so3.hat(t) @ r], [np.zeros((3, 3)), r]])
    assert np.allclose(se3.adjoint_matrix(x), expected, atol=1e-12)
    point = se3.act(x, np.append(p, 1.0))
    assert np.allclose(point, np.append(r @ p + t, 1.0), atol=1e-12)
    direction = se3.act(x, np.append(p, 0.0))
    assert np.allclose(direction, np.append(r @ p, 0.0), atol=1e-12)


@SETTINGS
@given(xi=tangent(3, 4.0))
def test_se2_adjoint_matrix_explicit_form(xi):
    x = se2.exp(xi)
    tx, ty = x[0, 2], x[1, 2]
    expected = np.array([[x[0, 0], x[0, 1], ty], [x[1, 0], x[1, 1], -tx], [0.0, 0.0, 1.0]])
    assert np.allclose(se2.adjoint_matrix(x), expected, atol=1e-15)


@pytest.mark.parametrize('angle', [0.0, 1e-14, 1e-9, 1e-5, 9.9e-3, 1.01e-2, 0.5, 3.0,
                                   np.pi - 1e-9])
def test_se3_small_angle_branches(angle):
    rng = np.random.default_rng(11)
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    xi = np.concatenate([rng.normal(size=3), angle * axis])
    x = se3.exp(xi)
    assert np.allclose(x, scipy.linalg.expm(se3.hat(xi)), atol=1e-13)
    assert np.allclose(se3.log(x), xi, atol=1e-12)


@pytest.mark.parametrize('angle', [0.0, 1e-14, 1e-9, 1e-5, 0.5, -3.0, np.pi - 1e-9, -np.pi + 1e-9])
def test_se2_angles(angle):
    xi = np.array([0.7, -1.3, angle])
    x = se2.exp(xi)
    assert np.allclose(x, scipy.linalg.expm(se2.hat(xi)), atol=1e-13)
    assert np.allclose(se2.log(x), xi, atol=1e-12)


def test_se2_log_at_pi_and_wrapping():
    xi = np.array([0.3, 0.4, np.pi])
    out = se2.log(se2.exp(xi))
    assert np.isclose(abs(out[2]), np.pi)
    assert np.allclose(se2.exp(out), se2.exp(xi), atol=1e-14)
    wrapped = se2.log(se2.exp(np.array([0.3, 0.4, 2 * np.pi + 0.5])))
    assert np.isclose(wrapped[2], 0.5)


def test_sl3_basis_is_orthonormal_and_traceless():
    basis = sl3.GROUP.basis
    gram = np.einsum('iab,jab->ij', basis, basis)
    assert np.allclose(gram, np.eye(8), atol=1e-15)
    assert np.allclose(np.trace(basis, axis1=1, axis2=2), 0.0, atol=1e-15)
    assert np.array_equal(sl3.Q, np.eye(8))
    v = np.arange(1.0, 9.0)
    s2, s6 = np.sqrt(2.0), np.sqrt(6.0)
    expected = np.array([[v[6] / s2 + v[7] / s6, v[0], v[1]],
                         [v[2], -v[6] / s2 + v[7] / s6, v[3]],
                         [v[4], v[5], -2.0 * v[7] / s6]])
    assert np.allclose(sl3.hat(v), expected, atol=1e-15)


@SETTINGS
@given(a=arrays(np.float64, (3, 3), elements=st.floats(-5.0, 5.0)))
def test_sl3_projection_removes_trace(a):
    p = sl3.project_to_algebra(a)
    assert np.allclose(p, a - np.trace(a) / 3.0 * np.eye(3), atol=1e-14)
    assert abs(np.trace(p)) < 1e-13


@SETTINGS
@given(v=tangent(8, 1.0))
def test_sl3_exp_has_unit_determinant(v):
    x = sl3.exp(v)
    assert np.isclose(np.linalg.det(x), 1.0, atol=1e-12)


@pytest.mark.parametrize('x', [
    np.diag([-1.0, -1.0, 1.0]),
    np.diag([-2.0, -0.5, 1.0]),
    np.diag([-4.0, -0.25, 1.0]) @ sl3.exp(np.full(8, 0.01)),
])
def test_sl3_log_raises_without_real_principal_log(x):
    with pytest.raises(ValueError, match=r'^H: no real principal logarithm in sl\(3\)'):
        sl3.log(x, name='H')
    with pytest.raises(ValueError, match=r'no real principal logarithm'):
        sl3.GROUP.log(np.stack([np.eye(3), x]))


def test_sl3_log_raises_off_the_group():
    with pytest.raises(ValueError, match=r'log X not in sl\(3\)'):
        sl3.log(2.0 * np.eye(3))


def test_sl3_log_of_rotation_by_less_than_pi():
    # A rotation is in SL(3); its real logarithm is the so(3) one, in sl(3) coordinates.
    w = np.array([0.4, -2.0, 1.1])
    lg = sl3.hat(sl3.log(so3.exp(w)))
    assert np.allclose(lg, so3.hat(w), atol=1e-10)
