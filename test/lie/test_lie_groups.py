"""Property tests shared by every matrix Lie group (jaxlie style, parametrized over groups)."""

import dataclasses

from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays
import numpy as np
import pytest
import scipy.linalg

from lie_regulator_ros import lie
from lie_regulator_ros.lie import base

GROUPS = [lie.SO3, lie.SE2, lie.SE3, lie.SL3]
MODULES = {'SO3': lie.so3, 'SE2': lie.se2, 'SE3': lie.se3, 'SL3': lie.sl3}
SETTINGS = settings(max_examples=30, deadline=None)
ATOL = 1e-9

parametrize_groups = pytest.mark.parametrize('group', GROUPS, ids=lambda g: g.name)

# Largest tangent norm for which exp stays in the principal domain of log: the rotation
# angle |w| < pi for SO(3)/SE(n); |v| = |mrp(v)|_F < pi bounds |Im eig| for SL(3).
LOG_DOMAIN = np.pi - 1e-3


def _unit_components(k: int):
    return arrays(np.float64, (k,),
                  elements=st.floats(-1.0, 1.0, allow_nan=False, allow_subnormal=False))


def tangents(k: int, max_norm: float = 3.0):
    """Tangent vectors of norm <= max_norm, including exact zero and tiny norms."""
    norms = st.one_of(st.floats(0.0, max_norm),
                      st.sampled_from([0.0, 1e-12, 1e-8, 1e-5, 1e-2, max_norm]))

    def build(c: np.ndarray, r: float) -> np.ndarray:
        n = np.linalg.norm(c)
        return c * (r / n) if n > 0 else np.zeros(k)
    return st.builds(build, _unit_components(k), norms)


def draw_tangent(data, group, max_norm: float = 3.0) -> np.ndarray:
    return data.draw(tangents(group.tangent_dim, max_norm))


def draw_element(data, group, max_norm: float = 3.0) -> np.ndarray:
    return group.exp(draw_tangent(data, group, max_norm))


def draw_matrix(data, n: int) -> np.ndarray:
    return data.draw(arrays(np.float64, (n, n), elements=st.floats(-3.0, 3.0)))


def close(a, b, atol: float = ATOL, rtol: float = 1e-9) -> bool:
    return np.allclose(a, b, atol=atol, rtol=rtol)


def vec(a: np.ndarray) -> np.ndarray:
    """Paper vec: column-major stacking."""
    return a.reshape(-1, order='F')


# ----------------------------------------------------------------------- hat / vee


@parametrize_groups
@SETTINGS
@given(data=st.data())
def test_vee_hat_roundtrip(group, data):
    v = draw_tangent(data, group, 10.0)
    assert close(group.vee(group.hat(v)), v, atol=1e-14, rtol=1e-14)
    assert group.hat(v).shape == (group.matrix_dim,) * 2


@parametrize_groups
@SETTINGS
@given(data=st.data())
def test_hat_lands_in_algebra_and_is_linear(group, data):
    u = draw_tangent(data, group)
    v = draw_tangent(data, group)
    assert close(group.project_to_algebra(group.hat(u)), group.hat(u))
    assert close(group.hat(2.0 * u - v), 2.0 * group.hat(u) - group.hat(v))


@parametrize_groups
@SETTINGS
@given(data=st.data())
def test_vee_equals_vee_of_projection(group, data):
    a = draw_matrix(data, group.matrix_dim)
    assert close(group.vee(a), group.vee(group.project_to_algebra(a)))
    assert close(group.hat(group.vee(a)), group.project_to_algebra(a))


# ----------------------------------------------------------------------- exp / log


@parametrize_groups
@SETTINGS
@given(data=st.data())
def test_exp_agrees_with_expm(group, data):
    v = draw_tangent(data, group, 6.0 if group.name != 'SL3' else 3.0)
    x = group.exp(v)
    assert close(x, scipy.linalg.expm(group.hat(v)), atol=1e-10)
    group.check_element(x, 'exp(v)', tol=1e-9)


@parametrize_groups
@SETTINGS
@given(data=st.data())
def test_log_exp_roundtrip(group, data):
    v = draw_tangent(data, group, LOG_DOMAIN)
    assert close(group.log(group.exp(v)), v, atol=1e-9)


@parametrize_groups
@SETTINGS
@given(data=st.data())
def test_exp_log_roundtrip(group, data):
    # Any element reachable by exp (angles beyond pi included for the rotation groups).
    x = draw_element(data, group, 8.0 if group.name != 'SL3' else 2.5)
    w = group.log(x)
    assert w.shape == (group.tangent_dim,)
    assert close(group.exp(w), x, atol=1e-9)


@parametrize_groups
def test_exp_log_identity_without_warnings(group):
    k, n = group.tangent_dim, group.matrix_dim
    with np.errstate(divide='raise', invalid='raise', over='raise'):
        assert np.array_equal(group.exp(np.zeros(k)), np.eye(n))
        assert np.allclose(group.log(np.eye(n)), 0.0, atol=1e-15)
        for eps in (1e-300, 1e-12, 1e-8):
            v = np.full(k, eps)
            assert close(group.exp(v), scipy.linalg.expm(group.hat(v)), atol=1e-15)
            # scipy's logm (SL(3)) is only accurate in absolute terms near I.
            atol = 1e-14 if group.name == 'SL3' else 1e-20
            assert close(group.log(group.exp(v)), v, atol=atol, rtol=1e-7)


@parametrize_groups
@SETTINGS
@given(data=st.data())
def test_inverse(group, data):
    x = draw_element(data, group)
    eye = np.eye(group.matrix_dim)
    assert close(group.inverse(x) @ x, eye)
    assert close(x @ group.inverse(x), eye)
    assert close(group.inverse(x), np.linalg.inv(x), atol=1e-8)


@parametrize_groups
@SETTINGS
@given(data=st.data())
def test_exp_of_negative_is_inverse(group, data):
    v = draw_tangent(data, group)
    assert close(group.exp(-v), group.inverse(group.exp(v)), atol=1e-8)


# ----------------------------------------------------------------------- adjoint


@parametrize_groups
@SETTINGS
@given(data=st.data())
def test_adjoint_is_homomorphism(group, data):
    x, y = draw_element(data, group), draw_element(data, group)
    u = group.hat(draw_tangent(data, group))
    assert close(group.adjoint(x @ y, u), group.adjoint(x, group.adjoint(y, u)), atol=1e-8)
    assert close(group.adjoint_matrix(x @ y),
                 group.adjoint_matrix(x) @ group.adjoint_matrix(y), atol=1e-8)
    assert close(group.adjoint_matrix(group.inverse(x)),
                 np.linalg.inv(group.adjoint_matrix(x)), atol=1e-7)


@parametrize_groups
@SETTINGS
@given(data=st.data())
def test_adjoint_stays_in_algebra(group, data):
    x = draw_element(data, group)
    ad = group.adjoint(x, group.hat(draw_tangent(data, group)))
    assert close(group.project_to_algebra(ad), ad, atol=1e-9)


@parametrize_groups
@SETTINGS
@given(data=st.data())
def test_adjoint_matrix_consistent_with_adjoint(group, data):
    x = draw_element(data, group)
    v = draw_tangent(data, group)
    m = group.adjoint_matrix(x)
    assert m.shape == (group.tangent_dim,) * 2
    assert close(group.vee(group.adjoint(x, group.hat(v))), m @ v, atol=1e-9)
    assert close(group.adjoint(x, group.hat(v)), x @ group.hat(v) @ np.linalg.inv(x),
                 atol=1e-8)


@parametrize_groups
@SETTINGS
@given(data=st.data())
def test_exp_commutes_with_adjoint(group, data):
    x = draw_element(data, group, 2.0)
    v = draw_tangent(data, group, 1.0)
    lhs = x @ group.exp(v) @ group.inverse(x)
    assert close(lhs, group.exp(group.adjoint_matrix(x) @ v), atol=1e-8)


# ----------------------------------------------------------------------- P_g, D, Q


@parametrize_groups
@SETTINGS
@given(data=st.data())
def test_projection_idempotent_and_orthogonal(group, data):
    a = draw_matrix(data, group.matrix_dim)
    p = group.project_to_algebra(a)
    assert close(group.project_to_algebra(p), p)
    assert close(group.hat(group.vee(p)), p)  # p lies in the algebra
    u = group.hat(draw_tangent(data, group))
    # tr(U^T A) = tr(U^T P_g(A)) for U in the algebra
    assert np.isclose(np.trace(u.T @ a), np.trace(u.T @ p), atol=1e-9)
    # A - P_g(A) is orthogonal to the algebra: to every basis element
    for e in group.basis:
        assert abs(np.trace(e.T @ (a - p))) < 1e-9


@parametrize_groups
@SETTINGS
@given(data=st.data())
def test_q_gives_trace_inner_product(group, data):
    u_v, v_v = draw_tangent(data, group), draw_tangent(data, group)
    u, v = group.hat(u_v), group.hat(v_v)
    assert np.isclose(np.trace(u.T @ v), u_v @ group.q @ v_v, atol=1e-9)
    assert np.isclose(np.trace(u.T @ v), group.inner(u_v, v_v), atol=1e-9)


@parametrize_groups
@SETTINGS
@given(data=st.data())
def test_duplication_maps_vrp_to_vec(group, data):
    v = draw_tangent(data, group)
    u = group.hat(v)
    assert close(vec(u), group.duplication @ v, atol=1e-12)
    assert close(u.T.reshape(-1), group.duplication @ v, atol=1e-12)
    assert close(base.vec(u), vec(u), atol=0.0)
    assert close(base.unvec(vec(u), group.matrix_dim), u, atol=0.0)


@parametrize_groups
def test_constants(group):
    n, k = group.matrix_dim, group.tangent_dim
    mod = MODULES[group.name]
    assert mod.GROUP is group
    assert (mod.MATRIX_DIM, mod.TANGENT_DIM) == (n, k)
    assert group.duplication.shape == (n * n, k)
    assert group.q.shape == (k, k)
    assert np.allclose(group.q, group.duplication.T @ group.duplication, atol=1e-15)
    assert mod.DUPLICATION is group.duplication and mod.Q is group.q
    assert np.linalg.matrix_rank(group.duplication) == k
    with pytest.raises(ValueError):
        group.q[0, 0] = 3.0  # read-only constants
    assert group.basis.shape == (k, n, n)
    assert np.array_equal(group.identity(), np.eye(n))
    assert group.identity((2, 1)).shape == (2, 1, n, n)
    with pytest.raises(dataclasses.FrozenInstanceError):
        group.name = 'other'


def test_expected_q_matrices():
    assert np.array_equal(lie.SO3.q, 2.0 * np.eye(3))
    assert np.array_equal(lie.SE2.q, np.diag([1.0, 1.0, 2.0]))
    assert np.array_equal(lie.SE3.q, np.diag([1.0, 1.0, 1.0, 2.0, 2.0, 2.0]))
    assert np.array_equal(lie.SL3.q, np.eye(8))


# ----------------------------------------------------------------------- action


@parametrize_groups
@SETTINGS
@given(data=st.data())
def test_act_is_left_action(group, data):
    x, z = draw_element(data, group), draw_element(data, group)
    y = data.draw(arrays(np.float64, (group.matrix_dim,), elements=st.floats(-5.0, 5.0)))
    assert close(group.act(x @ z, y), group.act(x, group.act(z, y)), atol=1e-8)
    assert close(group.act(group.identity(), y), y, atol=0.0)
    assert close(group.act(x, y), x @ y, atol=1e-12)


# ----------------------------------------------------------------------- batching


@parametrize_groups
@settings(max_examples=10, deadline=None)
@given(data=st.data())
def test_batched_equals_stacked(group, data):
    batch = (2, 3)
    k, n = group.tangent_dim, group.matrix_dim
    vs = np.stack([draw_tangent(data, group, LOG_DOMAIN) for _ in range(6)]).reshape(
        batch + (k,))
    ws = np.stack([draw_tangent(data, group) for _ in range(6)]).reshape(batch + (k,))
    ys = data.draw(arrays(np.float64, batch + (n,), elements=st.floats(-5.0, 5.0)))
    a = data.draw(arrays(np.float64, batch + (n, n), elements=st.floats(-3.0, 3.0)))
    xs = group.exp(vs)
    us = group.hat(ws)

    def stacked(fn, *args):
        out = [fn(*(arg[i, j] for arg in args)) for i in range(batch[0]) for j in range(batch[1])]
        return np.stack(out).reshape(batch + out[0].shape)

    cases = [
        (group.hat, (ws,)),
        (group.vee, (us,)),
        (group.vee, (a,)),
        (group.exp, (vs,)),
        (group.log, (xs,)),
        (group.inverse, (xs,)),
        (group.adjoint, (xs, us)),
        (group.adjoint_matrix, (xs,)),
        (group.project_to_algebra, (a,)),
        (group.act, (xs, ys)),
    ]
    for fn, args in cases:
        got = fn(*args)
        want = stacked(fn, *args)
        assert got.shape == want.shape, fn
        assert np.allclose(got, want, atol=1e-12, rtol=1e-12), fn


@parametrize_groups
def test_broadcasting_and_empty_batches(group):
    k, n = group.tangent_dim, group.matrix_dim
    rng = np.random.default_rng(7)
    xs = group.exp(0.5 * rng.normal(size=(4, 1, k)))
    u = group.hat(rng.normal(size=k))
    ad = group.adjoint(xs, u)  # group batch (4, 1) against a single algebra element
    assert ad.shape == (4, 1, n, n)
    assert np.allclose(ad[2, 0], group.adjoint(xs[2, 0], u))
    assert group.act(xs, np.ones(n)).shape == (4, 1, n)
    assert group.exp(np.zeros((0, k))).shape == (0, n, n)
    assert group.log(np.zeros((0, n, n))).shape == (0, k)
    assert group.hat(np.zeros((0, 5, k))).shape == (0, 5, n, n)
    assert group.vee(np.zeros((5, 0, n, n))).shape == (5, 0, k)


# ----------------------------------------------------------------------- validation


@parametrize_groups
def test_check_element_accepts_members(group):
    rng = np.random.default_rng(3)
    xs = group.exp(rng.normal(size=(5, group.tangent_dim)))
    out = group.check_element(xs, 'xs')
    assert out.dtype == np.float64 and out.shape == xs.shape
    group.check_element(group.identity().tolist())  # array-like input


@parametrize_groups
def test_check_element_shape_error_names_argument(group):
    n = group.matrix_dim
    with pytest.raises(ValueError) as info:
        group.check_element(np.eye(2), name='R_plant')
    assert str(info.value) == f'R_plant: expected shape (..., {n}, {n}), got (2, 2)'
    with pytest.raises(ValueError, match=r'^X: expected shape'):
        group.check_element(np.zeros(n * n))
    with pytest.raises(ValueError, match='cannot convert'):
        group.check_element([[1, 2], [3]], name='X')


@parametrize_groups
def test_check_element_detects_nan_and_inf(group):
    x = group.identity((3,))
    x[1, 0, 0] = np.nan
    with pytest.raises(ValueError, match=r'^Xd: contains NaN/Inf'):
        group.check_element(x, name='Xd')
    x[1, 0, 0] = np.inf
    with pytest.raises(ValueError, match=r'^Xd: contains NaN/Inf'):
        group.check_element(x, name='Xd')


@parametrize_groups
def test_check_element_tolerance_message(group):
    x = group.identity()
    x[0, 0] += 3e-2
    with pytest.raises(ValueError) as info:
        group.check_element(x, name='E', tol=1e-6)
    msg = str(info.value)
    label = {'SO3': 'SO(3)', 'SE2': 'SE(2)', 'SE3': 'SE(3)', 'SL3': 'SL(3)'}[group.name]
    assert msg.startswith(f'E: not in {label}: |')
    assert 'exceeds tolerance 1e-06' in msg
    # A loose tolerance accepts the same matrix (residual about 6e-2 or 3e-2).
    group.check_element(x, name='E', tol=0.1)


@parametrize_groups
def test_check_element_reports_worst_batch_index(group):
    xs = group.identity((2, 3))
    xs[1, 2, 0, 0] = 1.5
    with pytest.raises(ValueError, match=r'worst at index \(1, 2\)'):
        group.check_element(xs, name='X')


def test_check_element_specific_violations():
    with pytest.raises(ValueError, match=r'^R: not in SO\(3\): \|XᵀX − I\| = 3\.1e-02 exceeds '
                                         r'tolerance 1e-06$'):
        lie.SO3.check_element(np.diag([1.0, 1.0, 1.0 + 0.0155]), name='R', tol=1e-6)
    with pytest.raises(ValueError, match='reflection'):
        lie.SO3.check_element(np.diag([1.0, 1.0, -1.0]), name='R')
    with pytest.raises(ValueError, match='reflection'):
        lie.SE3.check_element(np.diag([1.0, -1.0, 1.0, 1.0]), name='T')
    bottom = np.eye(4)
    bottom[3, 0] = 0.5
    with pytest.raises(ValueError, match=r'^T: not in SE\(3\): \|bottom row − \(0, 0, 0, 1\)\|'):
        lie.SE3.check_element(bottom, name='T')
    bottom = np.eye(3)
    bottom[2, 2] = 2.0
    with pytest.raises(ValueError, match=r'^T: not in SE\(2\): \|bottom row − \(0, 0, 1\)\|'):
        lie.SE2.check_element(bottom, name='T')
    with pytest.raises(ValueError, match=r'^H: not in SL\(3\): \|det X − 1\| = 1\.0e\+00'):
        lie.SL3.check_element(2.0 ** (1 / 3) * np.eye(3), name='H')
    # Any matrix with det 1 is in SL(3), however non-orthogonal.
    lie.SL3.check_element(np.array([[2.0, 5.0, 0.0], [0.0, 0.5, 0.0], [1.0, 2.0, 1.0]]))


@parametrize_groups
def test_base_check_in_group(group):
    x = group.exp(np.full(group.tangent_dim, 0.1))
    assert np.array_equal(lie.check_in_group(x, group), x)
    assert np.array_equal(lie.check_in_group(x, group.name.lower(), name='Y'), x)
    with pytest.raises(ValueError, match=r'^Y: expected shape'):
        lie.check_in_group(np.eye(5), group, name='Y')
    with pytest.raises(ValueError, match='unknown Lie group'):
        lie.check_in_group(x, 'GL(3)')


def test_base_shape_and_residual_helpers():
    assert base.format_shape((3, 3)) == '(..., 3, 3)'
    assert base.check_shape([[1, 2, 3]], (3,), 'p').dtype == np.float64
    with pytest.raises(ValueError, match=r'^p: expected shape \(\.\.\., 3\), got \(\)$'):
        base.check_shape(1.0, (3,), 'p')
    base.check_residual(np.array([0.0, 1e-7]), 1e-6, 'X', 'G', 'r')
    with pytest.raises(ValueError, match=r'^X: not in G: r = 2\.0e-06 exceeds tolerance 1e-06 '
                                         r'\(worst at index \(1,\)\)$'):
        base.check_residual(np.array([0.0, 2e-6]), 1e-6, 'X', 'G', 'r')


@parametrize_groups
def test_check_tangent(group):
    k = group.tangent_dim
    assert group.check_tangent([0.0] * k).shape == (k,)
    assert group.check_tangent(np.zeros((2, k)), 'w').shape == (2, k)
    with pytest.raises(ValueError) as info:
        group.check_tangent(np.zeros(k + 1), name='omega_c')
    assert str(info.value) == f'omega_c: expected shape (..., {k}), got ({k + 1},)'
    bad = np.zeros(k)
    bad[-1] = np.nan
    with pytest.raises(ValueError, match=r'^omega_c: contains NaN/Inf'):
        group.check_tangent(bad, name='omega_c')


# ----------------------------------------------------------------------- registry


@pytest.mark.parametrize('name,expected', [
    ('SO3', 'SO3'), ('so3', 'SO3'), ('SO(3)', 'SO3'), ('so(3)', 'SO3'), ('SO_3', 'SO3'),
    ('SE2', 'SE2'), ('se(2)', 'SE2'), ('SE3', 'SE3'), ('SE(3)', 'SE3'), (' sl3 ', 'SL3'),
    ('SL(3)', 'SL3'),
])
def test_get_group_aliases(name, expected):
    assert lie.get_group(name).name == expected
    assert lie.get_group(name) is getattr(lie, expected)


def test_get_group_passthrough_and_errors():
    assert lie.get_group(lie.SE3) is lie.SE3
    for bad in ('SO4', '', 'GL3', 3):
        with pytest.raises(ValueError) as info:
            lie.get_group(bad)
        msg = str(info.value)
        assert repr(bad) in msg
        for allowed in ('SO3', 'SE2', 'SE3', 'SL3'):
            assert allowed in msg


def test_matrix_lie_group_rejects_inconsistent_constants():
    fields = {f.name: getattr(lie.SO3, f.name) for f in dataclasses.fields(lie.SO3)}
    with pytest.raises(ValueError, match='duplication must have shape'):
        lie.MatrixLieGroup(**{**fields, 'duplication': np.zeros((4, 3))})
    with pytest.raises(ValueError, match='q must equal'):
        lie.MatrixLieGroup(**{**fields, 'q': np.eye(3)})
    assert repr(lie.SO3) == "MatrixLieGroup('SO3', n=3, k=3)"


# ----------------------------------------------------------------------- contract

CONTRACT_FUNCTIONS = ('hat', 'vee', 'exp', 'log', 'inverse', 'adjoint', 'adjoint_matrix',
                      'project_to_algebra', 'act', 'check_element')


@parametrize_groups
def test_module_contract_of_docs_architecture(group):
    mod = MODULES[group.name]
    for attr in CONTRACT_FUNCTIONS + ('MATRIX_DIM', 'TANGENT_DIM', 'DUPLICATION', 'Q', 'GROUP'):
        assert hasattr(mod, attr), attr
        assert attr in mod.__all__, attr
    for fn in CONTRACT_FUNCTIONS:
        assert getattr(group, fn) is getattr(mod, fn)
        assert getattr(mod, fn).__doc__, fn
    assert group.duplication is mod.DUPLICATION and group.q is mod.Q


def test_no_ros_imports_in_lie():
    import pathlib
    root = pathlib.Path(lie.__file__).parent
    for path in root.glob('*.py'):
        text = path.read_text()
        for banned in ('import rclpy', 'from rclpy', 'import rosbag2', 'from rosbag2'):
            assert banned not in text, (path.name, banned)
