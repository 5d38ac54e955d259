"""
The compiled SE(2) kernels against their numpy references.

* :mod:`lie_regulator_ros.lie.se2_kernels` (9-tuple elements, 3-tuple tangents) against
  :mod:`lie_regulator_ros.lie.se2` and the RKMK4 algebra of ``sim.integrators``;
* :mod:`lie_regulator_ros.control.theorem1_kernels` against ``theorem1_law(lie.SE2, ...)``;
* :func:`lie_regulator_ros.sim.se2_kernels.simulate_se2` against
  ``closed_loop._generic_continuous`` on the shipped two-robot scenario.

Every comparison is to 1e-12 at random points (hypothesis) or 1e-10 after a whole run of
2 s.  The module runs both compiled and with ``NUMBA_DISABLE_JIT=1`` (plain Python: the
2 s run then takes about 0.2 s, most of it in the numpy reference).
"""

import math
from pathlib import Path
import time

from hypothesis import given, settings
from hypothesis import strategies as st
import numpy as np
import pytest

from lie_regulator_ros import lie
from lie_regulator_ros.config import load_scenario
from lie_regulator_ros.control import theorem1_kernels
from lie_regulator_ros.control.measurements import body_measurements, MeasurementModel
from lie_regulator_ros.control.theorem1 import theorem1_law
from lie_regulator_ros.lie import kernels as so3k, se2, se2_kernels as k
from lie_regulator_ros.sim import integrators
from lie_regulator_ros.sim.closed_loop import _ExactExosystemState, _generic_continuous
from lie_regulator_ros.sim.se2_kernels import simulate_se2

pytestmark = pytest.mark.jit_fallback

CONFIG = Path(__file__).resolve().parents[2] / 'config'
SCENARIO = load_scenario(CONFIG / 'se2_two_robots.yaml')
SE2 = lie.SE2
TOL = 1e-12
SETTINGS = settings(max_examples=100, deadline=None)

coords = st.floats(-5.0, 5.0, allow_subnormal=False)
small = st.floats(-2.0, 2.0, allow_subnormal=False)
# tiny angles, the principal range and several turns
angles = st.one_of(st.floats(-1e-9, 1e-9), st.floats(-math.pi, math.pi),
                   st.floats(-3.0 * math.pi, 3.0 * math.pi))
tangents = st.tuples(coords, coords, angles)
vec3 = st.tuples(coords, coords, coords)
mat9 = st.tuples(*([coords] * 9))
poses = st.tuples(small, small, st.floats(-math.pi, math.pi))


def _tup(a):
    """Return the array `a` flattened to a tuple of Python floats (the kernels' layout)."""
    return tuple(float(x) for x in np.ravel(a))


def _mat(x):
    """Return a 9-tuple as a (3, 3) array."""
    return np.asarray(x, dtype=np.float64).reshape(3, 3)


def _close(a, b, tol=TOL):
    """Assert max |a - b| <= tol."""
    err = np.abs(np.asarray(a, dtype=float) - np.asarray(b, dtype=float)).max()
    assert err <= tol, err


# --------------------------------------------------------------------------- group operations


@SETTINGS
@given(xi=tangents)
def test_exp_matches_se2_exp(xi):
    """se2_kernels.exp(xi) equals se2.exp(xi) from |w| < 1e-9 up to 3 pi."""
    _close(_mat(k.exp(*xi)), se2.exp(np.array(xi)))


def test_exp_at_zero_angle_and_non_finite():
    """At w = 0 exp is the pure translation; a non-finite angle gives NaN, not an error."""
    _close(_mat(k.exp(1.5, -2.0, 0.0)), [[1.0, 0.0, 1.5], [0.0, 1.0, -2.0], [0.0, 0.0, 1.0]],
           0.0)
    for w in (math.inf, -math.inf, math.nan):
        assert all(math.isnan(v) for v in k.exp(1.0, 0.0, w)[:6])


@SETTINGS
@given(x=tangents)
def test_log_matches_se2_log(x):
    """se2_kernels.log(X) equals se2.log(X) (principal branch) at X = exp(xi)."""
    X = se2.exp(np.array(x))
    _close(k.log(_tup(X)), se2.log(X))


@SETTINGS
@given(a=tangents, b=tangents)
def test_mul_and_inverse_match_numpy(a, b):
    """mul(A, B) = A @ B and inverse(A) = se2.inverse(A) on SE(2)."""
    A, B = se2.exp(np.array(a)), se2.exp(np.array(b))
    _close(_mat(k.mul(_tup(A), _tup(B))), A @ B)
    _close(_mat(k.inverse(_tup(A))), se2.inverse(A))


@SETTINGS
@given(a=mat9, b=mat9)
def test_mat_mul_and_transpose_match_numpy(a, b):
    """lie.kernels.mul and transpose are the 3x3 product and transpose of any matrices."""
    _close(_mat(so3k.mul(a, b)), _mat(a) @ _mat(b))
    _close(_mat(k.transpose(a)), _mat(a).T, 0.0)


@SETTINGS
@given(x=tangents, y=vec3)
def test_act_matches_se2_act(x, y):
    """The 3 x 3 product lie.kernels.apply is the action X y on homogeneous 3-vectors."""
    X = se2.exp(np.array(x))
    _close(so3k.apply(_tup(X), y), se2.act(X, np.array(y)))


@SETTINGS
@given(x=tangents, xi=vec3)
def test_adjoints_match_se2_adjoint(x, xi):
    """The adjoints are vrp(Ad_X mrp(xi)) and vrp(Ad_{X^-1} mrp(xi)) of lie.se2."""
    X = se2.exp(np.array(x))
    U = se2.hat(np.array(xi))
    _close(k.adjoint(_tup(X), xi), se2.vee(se2.adjoint(X, U)))
    _close(k.adjoint(_tup(X), xi), se2.adjoint_matrix(X) @ np.array(xi))
    _close(k.adjoint_inv(_tup(X), xi), se2.vee(se2.adjoint(se2.inverse(X), U)))


@SETTINGS
@given(a=mat9)
def test_project_matches_se2_projection(a):
    """project_to_algebra(A) = vrp(P_se2(A)) for any 3x3 A."""
    _close(k.project_to_algebra(a), se2.vee(se2.project_to_algebra(_mat(a))))


def test_q_is_the_group_metric():
    """Q_DIAG is the diagonal of SE2.q = D^T D, which is diagonal."""
    np.testing.assert_array_equal(np.diag(k.Q_DIAG), SE2.q)


@SETTINGS
@given(a=vec3, b=vec3)
def test_bracket_and_dexpinv_match_integrators(a, b):
    """bracket, dexpinv (left) and dexpinv_right equal the generic RKMK4 algebra on SE(2)."""
    u, v = np.array(a), np.array(b)
    _close(k.bracket(a, b), integrators.commutator(SE2, u, v))
    _close(k.dexpinv(a, b), integrators._dexpinv_left(SE2, u, v))
    _close(k.dexpinv_right(a, b), integrators.dexpinv(SE2, u, v))


# --------------------------------------------------------------------------- Theorem 1 law


def _law_case(meas, x, xd, delta):
    """Return (X, y, delta) for plant pose x, reference pose xd (exp coordinates)."""
    X, X_d = se2.exp(np.array(x)), se2.exp(np.array(xd))
    return X, body_measurements(X, X_d, meas.y_ring), np.array(delta, dtype=float)


def _check_law(meas, gains, model, x, xd, delta):
    X, y, d = _law_case(meas, x, xd, delta)
    u_ref, d_dot_ref = theorem1_law(SE2, X, y, d, gains, model, meas)
    d_dot = np.empty_like(d)
    u = theorem1_kernels.law(_tup(X), np.ascontiguousarray(y), d, model.S, model.C,
                             gains.k_p, gains.k_i, meas.weights, meas.y_ref, d_dot)
    _close(u, u_ref)
    _close(d_dot, d_dot_ref)


deltas = st.lists(st.floats(-1.0, 1.0), min_size=9, max_size=9)


@SETTINGS
@given(x=poses, xd=poses, delta=deltas)
def test_law_matches_theorem1_law(x, xd, delta):
    """The compiled law equals theorem1_law(SE2, ...) with the shipped scenario's models."""
    reg = SCENARIO.regulator
    assert reg.internal_model.state_dim == len(delta)
    _check_law(reg.measurements, reg.gains, reg.internal_model, x, xd, delta)


@SETTINGS
@given(x=poses, xd=poses, xr=poses, delta=deltas,
       weights=st.tuples(st.floats(0.1, 3.0), st.floats(0.1, 3.0)))
def test_law_with_weights_and_reference_element(x, xd, xr, delta, weights):
    """Unequal weights w_i and a reference element X_r (y^r = X_r y°) are transcribed too."""
    reg = SCENARIO.regulator
    meas = MeasurementModel(reg.measurements.y_ring, X_r=se2.exp(np.array(xr)),
                            weights=np.array(weights))
    _check_law(meas, reg.gains, reg.internal_model, x, xd, delta)


# --------------------------------------------------------------------------- whole run

HORIZON = 2.0


def _both_runs(n, every, X0, X_d0, delta0):
    exo = SCENARIO.exosystem
    w_of_t = _ExactExosystemState(exo.S, exo.w0)
    fast = simulate_se2(SCENARIO, n, SCENARIO.sim_dt, X0, X_d0, delta0, w_of_t, every)
    ref = _generic_continuous(SCENARIO, n, SCENARIO.sim_dt, X0, X_d0, delta0, w_of_t, every,
                              None, time.perf_counter())
    return fast, ref


@pytest.mark.parametrize('every', [1, 7])
def test_run_matches_generic_continuous(every):
    """simulate_se2 records what _generic_continuous records, to 1e-10, at every sample."""
    n = int(round(HORIZON / SCENARIO.sim_dt))
    m = SCENARIO.regulator.internal_model.state_dim
    (X, X_d, delta, t, wall, compile_s), ref = _both_runs(
        n, every, SCENARIO.plant.initial_pose, SCENARIO.exosystem_initial, np.zeros(m))
    X_r, X_d_r, delta_r, t_r, _ = ref
    assert X.shape == X_r.shape == (len(t_r), 3, 3)
    assert delta.shape == delta_r.shape == (len(t_r), m)
    np.testing.assert_array_equal(t, t_r)
    for a, b in ((X, X_r), (X_d, X_d_r), (delta, delta_r)):
        _close(a[-1], b[-1], 1e-10)
        _close(a, b, 1e-10)
    assert wall >= 0.0 and compile_s >= 0.0


def test_batched_run_matches_generic_continuous():
    """A batch of initial poses and deltas runs trajectory by trajectory, same records."""
    n = int(round(0.5 * HORIZON / SCENARIO.sim_dt))
    m = SCENARIO.regulator.internal_model.state_dim
    X0 = se2.exp(np.array([[0.0, 0.0, 0.0], [0.5, -1.0, 2.5]]))
    delta0 = np.linspace(-0.5, 0.5, 2 * m).reshape(2, m)
    X_d0 = np.broadcast_to(SCENARIO.exosystem_initial, (2, 3, 3))
    fast, ref = _both_runs(n, 3, X0, X_d0, delta0)
    for a, b in zip(fast[:3], ref[:3]):
        assert a.shape == b.shape
        _close(a, b, 1e-10)


def test_zero_steps_records_the_initial_state():
    """Zero steps give one sample, the initial state."""
    m = SCENARIO.regulator.internal_model.state_dim
    X, X_d, delta, t, _, _ = simulate_se2(
        SCENARIO, 0, 0.01, SCENARIO.plant.initial_pose, SCENARIO.exosystem_initial,
        np.zeros(m), _ExactExosystemState(SCENARIO.exosystem.S, SCENARIO.exosystem.w0), 5)
    np.testing.assert_array_equal(X, SCENARIO.plant.initial_pose[None])
    np.testing.assert_array_equal(X_d, SCENARIO.exosystem_initial[None])
    np.testing.assert_array_equal(delta, np.zeros((1, m)))
    np.testing.assert_array_equal(t, [0.0])


def test_rejects_other_groups_and_bad_record_every():
    """simulate_se2 refuses a non-SE(2) scenario and record_every < 1."""
    so3 = load_scenario(CONFIG / 'paper_so3_kinematic.yaml')
    with pytest.raises(ValueError, match='SE2'):
        simulate_se2(so3, 1, 0.01, np.eye(3), np.eye(3), np.zeros(1), None, 1)
    with pytest.raises(ValueError, match='record_every'):
        simulate_se2(SCENARIO, 1, 0.01, np.eye(3), np.eye(3), np.zeros(9), None, 0)
