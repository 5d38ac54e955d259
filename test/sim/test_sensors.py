"""
The vehicle's sensor errors (sim.sensors) and disturbance torque in the sampled simulator.

The error processes are seeded and independent of how they are drawn (a chunk of periods
in the simulator, one period per step in the plant node); their statistics are those
configured (checked against the closed forms of a random walk and of white noise); the
vehicle files reproduce, and the simulator refuses what it cannot run.
"""

from dataclasses import replace
import math
from pathlib import Path

import numpy as np
import pytest

from lie_regulator_ros import lie
from lie_regulator_ros.config import load_scenario, scenario_with
from lie_regulator_ros.sim.closed_loop import simulate
from lie_regulator_ros.sim.components import SampledPlant
from lie_regulator_ros.sim.sensors import SensorErrors

CONFIG = Path(__file__).resolve().parents[2] / 'config'

VEHICLE = CONFIG / 'paper_so3_vehicle.yaml'
GYRO_ONLY = CONFIG / 'paper_so3_vehicle_gyro_only.yaml'


def _cfg(**kw):
    return replace(load_scenario(VEHICLE).plant, **kw)


@pytest.mark.parametrize('K', [1, 3])
def test_errors_do_not_depend_on_how_they_are_drawn(K):
    cfg = _cfg(imu_rate_multiple=K)
    whole = SensorErrors(cfg, 0.01).periods(50)
    parts = SensorErrors(cfg, 0.01)
    pieces = [parts.periods(n) for n in (1, 7, 1, 41)]
    for a, b in zip(whole, (np.concatenate([p[i] for p in pieces]) for i in range(2))):
        np.testing.assert_array_equal(a, b)


def test_bias_random_walk_and_estimator_error_have_the_configured_statistics():
    dt, n, runs = 0.01, 200, 400
    cfg = _cfg(gyro_bias=np.array([0.02, -0.01, 0.0]), gyro_bias_random_walk=1e-2,
               estimator_attitude_noise=math.radians(0.5), estimator_attitude_drift=0.0)
    bias = np.stack([SensorErrors(replace(cfg, noise_seed=s), dt).periods(n)[0]
                     for s in range(runs)])
    # b(t) - b0 ~ N(0, q^2 t) per axis; t = k dt (sample 0 has its own increment)
    t = (np.arange(n) + 1) * dt
    var = np.var(bias - cfg.gyro_bias, axis=0).mean(axis=1)
    np.testing.assert_allclose(var[-50:], (1e-2 ** 2) * t[-50:], rtol=0.25)
    np.testing.assert_allclose(bias.mean(axis=(0, 1)), cfg.gyro_bias, atol=3e-3)
    eps = SensorErrors(cfg, dt).periods(20000)[1]
    assert np.std(eps, axis=0) == pytest.approx([math.radians(0.5)] * 3, rel=0.03)


def test_estimator_rate_offset_is_the_residual_bias_and_raw_without_an_estimator():
    est = SensorErrors(_cfg(), 0.01)
    bias, eps = est.periods(5)
    np.testing.assert_array_equal(est.rate_offset(bias), np.full((5, 3), 1e-3))
    assert np.any(eps != 0.0)
    raw = SensorErrors(load_scenario(GYRO_ONLY).plant, 0.01)
    bias, eps = raw.periods(5)
    np.testing.assert_array_equal(raw.rate_offset(bias), bias)
    np.testing.assert_array_equal(eps, np.zeros((5, 3)))
    assert np.all(np.abs(bias - 0.02) < 1e-3)


def test_vehicle_runs_reproduce_and_depend_on_the_seed():
    sc = load_scenario(VEHICLE)
    a = simulate(sc, duration=30.0)
    b = simulate(sc, duration=30.0)
    np.testing.assert_array_equal(a.states['X'], b.states['X'])
    c = simulate(scenario_with(sc, 'plant', noise_seed=8), duration=30.0)
    assert np.max(np.abs(a.states['X'] - c.states['X'])) > 1e-6


def test_the_regulator_sees_the_estimate_not_the_truth():
    tr = simulate(load_scenario(VEHICLE), duration=20.0)
    # X_hat (the regulator's attitude) differs from X by the filtered estimator error
    diff = np.linalg.norm(tr.states['X_hat'] - tr.states['X'], axis=(1, 2))
    assert 1e-5 < np.median(diff[100:]) < 0.05


def test_disturbance_is_added_to_the_command_of_the_rigid_body():
    sc = load_scenario(VEHICLE)
    d = sc.plant.disturbance_torque
    disturbed = SampledPlant(sc.plant, lie.SO3)
    clean = SampledPlant(replace(sc.plant, disturbance_torque=np.zeros(3)), lie.SO3)
    s0 = clean.initial_state()
    u = np.array([0.3, -0.2, 0.1])
    a = disturbed.advance(s0, u, 0.01)
    b = clean.advance(s0, u + d, 0.01)
    np.testing.assert_array_equal(a.X, b.X)
    np.testing.assert_array_equal(a.rate, b.rate)
    assert np.max(np.abs(clean.advance(s0, u, 0.01).rate - a.rate)) > 1e-5


def test_the_disturbance_estimate_removes_the_disturbance_error():
    sc = load_scenario(VEHICLE)
    on = simulate(sc, duration=200.0)
    off = simulate(scenario_with(sc, 'regulator', disturbance_estimate=False), duration=200.0)
    last = on.t >= 150.0
    assert on.metrics['attitude_error'][last].max() * 5 < off.metrics['attitude_error'][
        last].max()


@pytest.mark.parametrize('section, key, value, match', [
    ('plant', 'disturbance_torque', [0.0, 0.1], 'plant.disturbance_torque'),
    ('plant', 'gyro_bias', [0.1], 'plant.gyro_bias'),
    ('plant', 'estimator_rate_bias', [0.0, 0.0, 11.0], 'plant.estimator_rate_bias'),
    ('plant', 'imu_rate_multiple', 0, 'plant.imu_rate_multiple'),
    ('regulator', 'estimator_gain', 1.5, 'regulator.estimator_gain'),
    ('regulator', 'k_gamma', 0.0, 'regulator.k_gamma'),
    ('regulator', 'disturbance_limit', [0.1, 0.1], 'regulator.disturbance_limit'),
    ('regulator', 'attitude_source', 'ekf', 'regulator.attitude_source')])
def test_bad_vehicle_parameters_are_refused_naming_the_field(section, key, value, match):
    with pytest.raises(ValueError, match=match):
        scenario_with(load_scenario(VEHICLE), section, **{key: value})


def test_estimator_source_needs_an_estimator_and_a_sampled_run():
    with pytest.raises(ValueError, match='regulator.attitude_source'):
        scenario_with(load_scenario(GYRO_ONLY), 'regulator', attitude_source='estimator')
    with pytest.raises(ValueError, match='mode sampled'):
        simulate(load_scenario(VEHICLE), mode='continuous', duration=1.0)
    with pytest.raises(ValueError, match='regulator.disturbance_estimate'):
        scenario_with(load_scenario(CONFIG / 'paper_so3_kinematic.yaml'), 'regulator',
                      disturbance_estimate=True)
