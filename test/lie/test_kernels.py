"""
The scalar SO(3) kernels of :mod:`lie_regulator_ros.lie.kernels` against numpy references.

Rotations are 9-tuples (row-major), vectors 3-tuples; every kernel is compared at random
points (hypothesis) with the batched numpy code it is the scalar twin of.  The module runs
both compiled and with ``NUMBA_DISABLE_JIT=1`` (plain Python).
"""

import math

from hypothesis import given, settings
from hypothesis import strategies as st
import numpy as np
import pytest
from scipy.linalg import expm, expm_frechet
from scipy.spatial.transform import Rotation

from lie_regulator_ros.lie import kernels, so3, SO3
from lie_regulator_ros.sim import integrators

pytestmark = pytest.mark.jit_fallback

SETTINGS = settings(max_examples=200, deadline=None)
coords = st.floats(-10.0, 10.0, allow_subnormal=False)
vec3 = st.tuples(coords, coords, coords)
mat9 = st.tuples(*([coords] * 9))
unit_axes = vec3.filter(lambda a: np.linalg.norm(a) > 1e-3).map(
    lambda a: np.asarray(a) / np.linalg.norm(a))
# tiny angles, angles near pi and the whole range up to 3 pi
exp_angles = st.one_of(st.floats(0.0, 1e-9), st.floats(0.0, 3.0 * math.pi),
                       st.floats(math.pi - 1e-3, math.pi + 1e-3))
log_angles = st.one_of(st.floats(0.0, 1e-6), st.floats(0.0, math.pi),
                       st.floats(math.pi - 1e-3, math.pi))
quats = st.tuples(coords, coords, coords, coords).filter(lambda q: np.linalg.norm(q) > 1e-3)


def _tup(a):
    """Return the array `a` flattened to a tuple of Python floats (the kernels' layout)."""
    return tuple(float(x) for x in np.ravel(a))


def _mat(r):
    """Return a 9-tuple rotation as a (3, 3) array."""
    return np.asarray(r, dtype=np.float64).reshape(3, 3)


@SETTINGS
@given(axis=unit_axes, angle=exp_angles, sign=st.sampled_from([1.0, -1.0]))
def test_exp_matches_so3_exp(axis, angle, sign):
    """kernels.exp(t) equals so3.exp(t) to 1e-12 for |t| from below 1e-9 up to 3 pi."""
    t = _tup(sign * angle * axis)
    out = _mat(kernels.exp(*t))
    assert np.abs(out - so3.exp(np.array(t))).max() <= 1e-12


@SETTINGS
@given(t=st.tuples(*([st.floats(-1e-9, 1e-9)] * 3)))
def test_exp_at_tiny_vectors(t):
    """At |t| < 2e-9 kernels.exp(t) is I + hat(t) to round-off, as so3.exp(t)."""
    out = _mat(kernels.exp(*t))
    assert np.abs(out - so3.exp(np.array(t))).max() <= 1e-15
    assert np.abs(out - (np.eye(3) + so3.hat(t))).max() <= 1e-15


@pytest.mark.parametrize('t', [(math.inf, 0.0, 0.0), (math.nan, 0.0, 0.0),
                               (-math.inf, 0.0, 0.0), (0.0, 1.0, math.nan)])
def test_exp_of_non_finite_is_nan(t):
    """A non-finite rotation vector gives 9 NaNs, without an exception."""
    out = kernels.exp(*t)
    assert len(out) == 9
    assert all(math.isnan(x) for x in out)


@SETTINGS
@given(axis=unit_axes, angle=log_angles)
def test_log_matches_so3_log(axis, angle):
    """kernels.log(R) equals so3.log(R) to 1e-9 below pi - 1e-6; closer to pi exp(log R) = R."""
    r = so3.exp(angle * axis)
    ours = np.array(kernels.log(_tup(r)))
    ref = so3.log(r)
    assert np.linalg.norm(ours) <= math.pi + 1e-12
    if np.linalg.norm(ref) < math.pi - 1e-6:
        assert np.abs(ours - ref).max() <= 1e-9
    else:  # +-axis * pi are both logarithms
        assert abs(np.linalg.norm(ours) - np.linalg.norm(ref)) <= 1e-9
        assert np.abs(so3.exp(ours) - r).max() <= 1e-9
    assert np.abs(_mat(kernels.exp(*_tup(ours))) - r).max() <= 1e-9


@SETTINGS
@given(q=quats)
def test_exp_log_round_trip_at_random_rotations(q):
    """For R from a random quaternion (scipy), kernels.exp(kernels.log(R)) = R to 1e-9."""
    r = Rotation.from_quat(q).as_matrix()
    w = kernels.log(_tup(r))
    assert np.abs(_mat(kernels.exp(*w)) - r).max() <= 1e-9
    ref = so3.log(r)
    if np.linalg.norm(ref) < math.pi - 1e-6:
        assert np.abs(np.array(w) - ref).max() <= 1e-9


@SETTINGS
@given(a=mat9, b=mat9, v=vec3)
def test_mul_apply_apply_transpose_match_matmul(a, b, v):
    """mul, apply and apply_transpose equal A @ B, A @ v, A.T @ v to 1e-12 relative."""
    ma, mb, vv = _mat(a), _mat(b), np.array(v)
    scale = 1.0 + np.abs(ma) @ np.abs(mb)
    assert np.all(np.abs(_mat(kernels.mul(a, b)) - ma @ mb) <= 1e-12 * scale)
    scale = 1.0 + np.abs(ma) @ np.abs(vv)
    assert np.all(np.abs(np.array(kernels.apply(a, v)) - ma @ vv) <= 1e-12 * scale)
    scale = 1.0 + np.abs(ma.T) @ np.abs(vv)
    assert np.all(np.abs(np.array(kernels.apply_transpose(a, v)) - ma.T @ vv) <= 1e-12 * scale)


@SETTINGS
@given(a=vec3, b=vec3)
def test_cross_matches_np_cross(a, b):
    """kernels.cross(a, b) equals np.cross(a, b) to 1e-12 relative to |a| |b|."""
    scale = 1.0 + np.linalg.norm(a) * np.linalg.norm(b)
    assert np.abs(np.array(kernels.cross(a, b)) - np.cross(a, b)).max() <= 1e-12 * scale


@SETTINGS
@given(th=vec3, xi=vec3)
def test_dexpinv_matches_integrators(th, xi):
    """
    kernels.dexpinv(th, xi) = xi + 1/2 th x xi + 1/12 th x (th x xi), to 1e-12 relative.

    The reference is integrators._dexpinv_left(SO3, th, xi), which computes exactly that
    series (the public integrators.dexpinv is Munthe-Kaas' right-trivialised
    v - 1/2 [u, v] + ..., equal to it at u = -th, also checked), and the formula written
    with np.cross.
    """
    t, x = np.array(th), np.array(xi)
    ours = np.array(kernels.dexpinv(th, xi))
    c = np.cross(t, x)
    formula = x + 0.5 * c + np.cross(t, c) / 12.0
    scale = 1e-12 * (1.0 + np.linalg.norm(x) * (1.0 + np.linalg.norm(t)) ** 2)
    assert np.abs(ours - integrators._dexpinv_left(SO3, t, x)).max() <= scale
    assert np.abs(ours - integrators.dexpinv(SO3, -t, x)).max() <= scale
    assert np.abs(ours - formula).max() <= scale


@SETTINGS
@given(axis=unit_axes, angle=st.floats(1e-3, 0.5), xi=vec3)
def test_dexpinv_is_exact_inverse_of_dexp_to_fourth_order(axis, angle, xi):
    """
    The series is the inverse of the left-trivialised differential of exp up to O(|th|^4).

    J_i = vee(exp(-hat th) Dexp_{hat th}(hat e_i)) (scipy's exact Frechet derivative), so
    d/dt exp(hat th) = exp(hat th) hat(J th'); the exact inverse J^-1 xi differs from the
    series by th^4 |xi| / 720 + ..., bounded here by th^4 |xi| / 200.
    """
    t = angle * axis
    a = so3.hat(t)
    jac = np.stack([so3.vee(expm(-a) @ expm_frechet(a, so3.hat(e), compute_expm=False))
                    for e in np.eye(3)], axis=-1)
    exact = np.linalg.solve(jac, np.array(xi))
    ours = np.array(kernels.dexpinv(_tup(t), xi))
    assert np.linalg.norm(ours - exact) <= angle ** 4 * np.linalg.norm(xi) / 200 + 1e-13


@SETTINGS
@given(h=coords, v=vec3, k=vec3)
def test_scale_and_axpy(h, v, k):
    """scale(h, v) = h v and axpy(v, h, k) = v + h k (numpy), to 1e-12 relative."""
    vv, kk = np.array(v), np.array(k)
    assert np.all(np.abs(np.array(kernels.scale(h, v)) - h * vv) <= 1e-12 * abs(h) * np.abs(vv))
    scale = 1e-12 * (np.abs(vv) + abs(h) * np.abs(kk))
    assert np.all(np.abs(np.array(kernels.axpy(v, h, k)) - (vv + h * kk)) <= scale)


@SETTINGS
@given(h6=coords, a=vec3, b=vec3, c=vec3, d=vec3)
def test_rk4_combine(h6, a, b, c, d):
    """rk4_combine(h6, a, b, c, d) = h6 (a + 2 (b + c) + d) (numpy), to 1e-12 relative."""
    a, b, c, d = (np.array(x) for x in (a, b, c, d))
    ref = h6 * (a + 2.0 * (b + c) + d)
    out = np.array(kernels.rk4_combine(h6, _tup(a), _tup(b), _tup(c), _tup(d)))
    scale = 1e-12 * abs(h6) * (np.abs(a) + 2.0 * (np.abs(b) + np.abs(c)) + np.abs(d))
    assert np.all(np.abs(out - ref) <= scale)
