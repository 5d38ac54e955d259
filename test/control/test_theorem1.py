"""Theorem 1 on every group: dL/dt = -k_p |P(sum w_i e_i y_i^T)|^2 along the closed loop."""

import numpy as np
import pytest

from lie_regulator_ros import lie
from lie_regulator_ros.control.assumptions import check_assumption1
from lie_regulator_ros.control.exosystem import Harmonic, harmonic_exosystem
from lie_regulator_ros.control.measurements import body_measurements, MeasurementModel
from lie_regulator_ros.control.theorem1 import (
    Gains, theorem1_law, theorem1_lyapunov, theorem1_lyapunov_rate)

from .closed_loop_fd import central_difference, expm

GAINS = Gains(k_p=1.5, k_i=0.7)

# Enough measurements for Assumption 1 on each group (homogeneous points for SE(n)).
DIRECTIONS = {
    'SO3': [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]],
    'SE2': [[1.0, 0.0, 1.0], [0.0, 1.0, 1.0]],
    'SE3': [[1.0, 0.0, 0.0, 1.0], [0.0, 1.0, 0.0, 1.0], [0.0, 0.0, 1.0, 1.0]],
    'SL3': [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
}


def _setup(name, rng):
    group = lie.get_group(name)
    k = group.tangent_dim
    exo = harmonic_exosystem([Harmonic(0.8, rng.normal(size=k)),
                              Harmonic(2.3, rng.normal(size=k), 0.4)], k,
                             constant=rng.normal(size=k))
    meas = MeasurementModel(np.array(DIRECTIONS[name]),
                            X_r=expm(group.hat(0.3 * rng.normal(size=k))),
                            weights=rng.uniform(0.5, 2.0, size=len(DIRECTIONS[name])))
    return group, exo, meas


@pytest.mark.parametrize('name', list(DIRECTIONS))
def test_lyapunov_rate_identity(name):
    rng = np.random.default_rng(11)
    group, exo, meas = _setup(name, rng)
    assert check_assumption1(group, meas).ok
    k = group.tangent_dim
    for _ in range(20):
        X = expm(group.hat(0.4 * rng.normal(size=k)))
        X_d = expm(group.hat(0.4 * rng.normal(size=k)))
        w = rng.normal(size=exo.state_dim)
        d = rng.normal(size=exo.state_dim)
        y = body_measurements(X, X_d, meas.y_ring)
        u, d_dot = theorem1_law(group, X, y, d, GAINS, exo, meas)

        def lyap(h):
            Xh = X @ expm(h * group.hat(u))
            X_dh = expm(h * group.hat(exo.velocity(w))) @ X_d
            return theorem1_lyapunov(body_measurements(Xh, X_dh, meas.y_ref @ np.linalg.inv(
                meas.X_r).T), w + h * (exo.S @ w), d + h * d_dot, GAINS, meas)

        pred = float(theorem1_lyapunov_rate(group, y, GAINS, meas))
        assert pred <= 0.0
        assert central_difference(lyap) == pytest.approx(pred, abs=1e-6, rel=1e-6)


@pytest.mark.parametrize('name', list(DIRECTIONS))
def test_velocity_is_in_algebra_and_batched(name):
    rng = np.random.default_rng(12)
    group, exo, meas = _setup(name, rng)
    k = group.tangent_dim
    X = np.stack([expm(group.hat(0.5 * rng.normal(size=k))) for _ in range(4)])
    X_d = np.stack([expm(group.hat(0.5 * rng.normal(size=k))) for _ in range(4)])
    d = rng.normal(size=(4, exo.state_dim))
    y = body_measurements(X, X_d, meas.y_ring)
    u, d_dot = theorem1_law(group, X, y, d, GAINS, exo, meas)
    assert u.shape == (4, k) and d_dot.shape == (4, exo.state_dim)
    for i in range(4):
        u1, d1 = theorem1_law(group, X[i], y[i], d[i], GAINS, exo, meas)
        np.testing.assert_allclose(u[i], u1, atol=1e-12)
        np.testing.assert_allclose(d_dot[i], d1, atol=1e-12)


def test_regulation_set_is_an_equilibrium():
    """X^-1 X_d = X_r and delta = w give U = Ad_{X^-1} U_d and delta' = S w (Theorem 1)."""
    rng = np.random.default_rng(13)
    group, exo, meas = _setup('SE3', rng)
    X = expm(group.hat(rng.normal(size=6)))
    X_d = X @ meas.X_r
    w = rng.normal(size=exo.state_dim)
    y = body_measurements(X, X_d, meas.y_ring)
    u, d_dot = theorem1_law(group, X, y, w, GAINS, exo, meas)
    expected = group.vee(np.linalg.inv(X) @ group.hat(exo.velocity(w)) @ X)
    np.testing.assert_allclose(u, expected, atol=1e-10)
    np.testing.assert_allclose(d_dot, exo.S @ w, atol=1e-10)
