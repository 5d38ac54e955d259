"""SO(3)-specific tests: the paper's Omega_x, wedge, Q = 2 I, agreement with scipy Rotation."""

from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from lie_regulator_ros.lie import so3

SETTINGS = settings(max_examples=40, deadline=None)
vectors = arrays(np.float64, (3,), elements=st.floats(-10.0, 10.0, allow_subnormal=False))
unit_vectors = vectors.filter(lambda a: np.linalg.norm(a) > 1e-3).map(
    lambda a: a / np.linalg.norm(a))


def test_hat_is_the_papers_omega_cross():
    o1, o2, o3 = 0.3, -1.7, 2.9
    expected = np.array([[0.0, -o3, o2],
                         [o3, 0.0, -o1],
                         [-o2, o1, 0.0]])
    assert np.array_equal(so3.hat([o1, o2, o3]), expected)
    assert np.array_equal(so3.vee(expected), [o1, o2, o3])


def test_q_is_two_identity():
    assert np.array_equal(so3.Q, 2.0 * np.eye(3))
    assert so3.DUPLICATION.shape == (9, 3)


@SETTINGS
@given(a=vectors, b=vectors)
def test_wedge_identities(a, b):
    ab = so3.wedge(a, b)
    assert np.allclose(ab, np.cross(a, b), atol=1e-12)
    # The paper's identity (a ^ b)_x = b a^T - a b^T.
    assert np.allclose(so3.hat(ab), np.outer(b, a) - np.outer(a, b), atol=1e-12)
    # a_x b = a ^ b
    assert np.allclose(so3.hat(a) @ b, ab, atol=1e-12)


def test_wedge_is_batched():
    rng = np.random.default_rng(0)
    a, b = rng.normal(size=(4, 2, 3)), rng.normal(size=(2, 3))
    assert np.allclose(so3.wedge(a, b), np.cross(a, b))


@SETTINGS
@given(w=vectors)
def test_exp_log_agree_with_scipy_rotation(w):
    assert np.allclose(so3.exp(w), Rotation.from_rotvec(w).as_matrix(), atol=1e-12)
    r = Rotation.from_rotvec(w)
    ours = so3.log(r.as_matrix())
    theirs = r.as_rotvec()
    if np.linalg.norm(theirs) < np.pi - 1e-6:
        assert np.allclose(ours, theirs, atol=1e-10)
    else:  # at angle pi both +-w are valid logarithms
        assert np.allclose(so3.exp(ours), r.as_matrix(), atol=1e-12)
    assert np.linalg.norm(ours) <= np.pi + 1e-12


@SETTINGS
@given(axis=unit_vectors,
       offset=st.sampled_from([-1e-6, -1e-9, -1e-10, -1e-12, -1e-14, 0.0, 1e-12, 1e-9]))
def test_angles_near_pi_agree_with_scipy(axis, offset):
    angle = np.pi + offset
    w = angle * axis
    r_ref = Rotation.from_rotvec(w).as_matrix()
    assert np.allclose(so3.exp(w), r_ref, atol=1e-14)
    ours = so3.log(r_ref)
    theirs = Rotation.from_matrix(r_ref).as_rotvec()
    assert np.linalg.norm(ours) <= np.pi + 1e-14
    assert np.isclose(np.linalg.norm(ours), np.linalg.norm(theirs), atol=1e-12)
    if offset <= -1e-9:
        # Angle clearly below pi: the logarithm is unique, and so3.log is accurate to
        # machine precision (not 1e-16 / sin(angle) as an axis from R - R^T would be).
        assert np.allclose(ours, w, atol=1e-13)
        assert np.allclose(theirs, w, atol=1e-9)
    else:
        # Within ~1e-12 of pi: +-w are both (numerically) valid; the rotation must match.
        assert np.allclose(so3.exp(ours), r_ref, atol=1e-13)
        assert min(np.abs(ours - theirs).max(), np.abs(ours + theirs).max()) < 1e-9


@SETTINGS
@given(axis=unit_vectors, angle=st.sampled_from([1e-12, 1e-15, 1e-9, 1e-6, 1e-4, 1e-2]))
def test_tiny_angles_agree_with_scipy(axis, angle):
    w = angle * axis
    r_ref = Rotation.from_rotvec(w).as_matrix()
    assert np.allclose(so3.exp(w), r_ref, atol=5e-16, rtol=0)
    assert np.allclose(so3.log(r_ref), w, atol=1e-20, rtol=1e-9)
    assert np.allclose(so3.log(so3.exp(w)), w, atol=1e-20, rtol=1e-9)


@pytest.mark.parametrize('r', [
    np.diag([1.0, -1.0, -1.0]),
    np.diag([-1.0, 1.0, -1.0]),
    np.diag([-1.0, -1.0, 1.0]),
    2.0 * np.outer([0.6, 0.8, 0.0], [0.6, 0.8, 0.0]) - np.eye(3),
    2.0 * np.outer([1.0, -1.0, 1.0], [1.0, -1.0, 1.0]) / 3.0 - np.eye(3),
])
def test_log_at_exactly_pi(r):
    w = so3.log(r)
    assert np.isclose(np.linalg.norm(w), np.pi)
    assert np.allclose(so3.exp(w), r, atol=1e-15)


def test_log_near_pi_sign_follows_antisymmetric_part():
    axis = np.array([0.2, -0.9, 0.3])
    axis /= np.linalg.norm(axis)
    for delta in (1e-3, 1e-7, 1e-10):
        for sign in (1.0, -1.0):
            w = sign * (np.pi - delta) * axis
            assert np.allclose(so3.log(so3.exp(w)), w, atol=1e-14)


def test_log_is_batched_over_mixed_branches():
    w = np.array([[0.0, 0.0, 0.0], [1e-9, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 3.1],
                  [-2.9, 0.5, 0.1], [0.0, np.pi - 1e-11, 0.0]])
    out = so3.log(so3.exp(w))
    assert np.allclose(out, w, atol=1e-12)
    for i in range(len(w)):
        assert np.array_equal(out[i], so3.log(so3.exp(w[i])))


@SETTINGS
@given(w=vectors)
def test_exp_is_rotation_and_adjoint_matrix_is_r(w):
    r = so3.exp(w)
    assert np.allclose(r.T @ r, np.eye(3), atol=1e-14)
    assert np.isclose(np.linalg.det(r), 1.0)
    assert np.array_equal(so3.adjoint_matrix(r), r)
    v = np.array([0.3, -0.2, 0.9])
    # Ad_R v_x = (R v)_x
    assert np.allclose(so3.adjoint(r, so3.hat(v)), so3.hat(r @ v), atol=1e-12)
    assert np.array_equal(so3.inverse(r), r.T)


def test_inverse_does_not_alias_input():
    r = so3.exp([0.1, 0.2, 0.3])
    r_inv = so3.inverse(r)
    r_inv[0, 0] = 5.0
    assert r[0, 0] != 5.0
