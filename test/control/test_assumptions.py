"""Assumption 1 (any group) and Assumption 3 (SO(3)) checks."""

import numpy as np

from lie_regulator_ros import lie
from lie_regulator_ros.control.assumptions import (
    check_assumption1, check_assumption3, cost_hessian, so3_equilibria)
from lie_regulator_ros.control.measurements import MeasurementModel

from .closed_loop_fd import expm


def test_paper_example_violates_assumption3_but_not_assumption1():
    meas = MeasurementModel(np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]]))
    assert check_assumption1(lie.SO3, meas).ok
    report = check_assumption3(meas, k_p=2.0)
    assert not report.ok
    np.testing.assert_allclose(report.eigenvalues, [0.0, 1.0, 1.0], atol=1e-12)
    assert 'repeated' in report.message and 'direction_weights' in report.message


def test_unequal_weights_satisfy_assumption3():
    meas = MeasurementModel(np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]]),
                            weights=np.array([1.0, 0.5]))
    report = check_assumption3(meas, k_p=2.0)
    assert report.ok
    np.testing.assert_allclose(report.eigenvalues, [0.0, 0.5, 1.0], atol=1e-12)


def test_single_direction_fails_assumption1():
    meas = MeasurementModel(np.array([[0.0, 0.0, 1.0]]))
    report = check_assumption1(lie.SO3, meas)
    assert not report.ok and '1 of 3 directions' in report.message
    assert not check_assumption3(meas, 2.0).ok


def test_se2_needs_two_points():
    one = MeasurementModel(np.array([[1.0, 0.0, 1.0]]))
    two = MeasurementModel(np.array([[1.0, 0.0, 1.0], [0.0, 1.0, 1.0]]))
    assert not check_assumption1(lie.SE2, one).ok
    assert check_assumption1(lie.SE2, two).ok


def test_hessian_matches_finite_differences_of_cost():
    rng = np.random.default_rng(3)
    meas = MeasurementModel(np.array([[1.0, 0.0, 0.0], [0.3, 1.0, 0.0]]),
                            weights=np.array([1.0, 2.0]))
    H = cost_hessian(lie.SO3, meas)

    def cost(xi):
        e = meas.y_ref - meas.y_ref @ expm(lie.SO3.hat(xi)).T
        return 0.5 * np.sum(meas.weights[:, None] * e * e)

    h = 1e-4
    for _ in range(5):
        a, b = rng.normal(size=3), rng.normal(size=3)
        fd = (cost(h * (a + b)) - cost(h * (a - b)) - cost(h * (b - a)) + cost(-h * (a + b)))
        assert abs(fd / (4 * h * h) - a @ H @ b) < 1e-5


def test_equilibria_are_critical_points():
    meas = MeasurementModel(np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]]),
                            weights=np.array([1.0, 0.5]))
    Y = np.einsum('i,ia,ib->ab', meas.weights, meas.y_ref, meas.y_ref)
    for R_e in so3_equilibria(meas, 2.0):
        np.testing.assert_allclose(R_e @ R_e.T, np.eye(3), atol=1e-12)
        np.testing.assert_allclose(R_e @ Y, Y @ R_e.T, atol=1e-12)
