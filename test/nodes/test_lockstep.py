"""
In-process lockstep runs over ROS 2 equal the sampled-data simulator.

The exosystem, plant and regulator nodes spin on one executor (as in the demo) with the
scenario's params file; every state recorded from the topics (ground truth X, reference
X_d, Imu rate, measurements y, internal model delta, command) must equal
``simulate(scenario, mode='sampled')`` to 1e-9 (same step functions, float64 messages).
The full convergence run belongs to the simulator tests; 5 s already shows the attitude
error dropping from 3.9 to about 0.02.
"""

import argparse

import numpy as np
import pytest

from lie_regulator_ros.config import load_scenario
from lie_regulator_ros.nodes import demo
from lie_regulator_ros.sim.closed_loop import simulate

from .conftest import BACKSTEPPING, KINEMATIC, REPO

VEHICLE = REPO / 'config' / 'paper_so3_vehicle.yaml'

TOL = 1e-9


def _compare(result, path, duration):
    """Return {state: max |ROS - simulator|} over all steps (asserting every step arrived)."""
    sc = load_scenario(path)
    tr = simulate(sc, mode='sampled', duration=duration)
    mon = result['monitor']
    n = tr.t.size
    ks = list(range(n))
    for name, store in (('X', mon.truth), ('X_d', mon.reference), ('rate', mon.rate),
                        ('command', mon.command), ('y', mon.y)):
        assert sorted(store) == ks, f'{name}: steps missing or extra'
    assert len(mon.delta) == n and len(mon.metrics) == n
    y_sim = np.einsum('kba,kbc,ic->kia', tr.states['X'], tr.states['X_d'], sc.y_ring)
    diffs = {
        'X': max(np.max(np.abs(mon.truth[k] - tr.states['X'][k])) for k in ks),
        'X_d': max(np.max(np.abs(mon.reference[k] - tr.states['X_d'][k])) for k in ks),
        # the Imu carries the true rate unless the vehicle's gyro is biased or noisy
        'rate': (0.0 if sc.plant.has_sensor_errors or sc.plant.estimator else
                 max(np.max(np.abs(mon.rate[k] - tr.states['rate'][k])) for k in ks)),
        'command': max(np.max(np.abs(mon.command[k] - tr.states['command'][k])) for k in ks),
        'delta': max(np.max(np.abs(mon.delta[k] - tr.states['delta'][k])) for k in ks),
        'y': max(np.max(np.abs(np.stack([mon.y[k][i] for i in range(len(sc.y_ring))])
                               - y_sim[k])) for k in ks),
        'final X (exact state)': np.max(np.abs(result['plant_state'].X - tr.states['X'][-1])),
    }
    return diffs, tr


@pytest.mark.parametrize('path', [BACKSTEPPING, KINEMATIC], ids=['backstepping', 'kinematic'])
def test_lockstep_equals_sampled_simulator(ros_domain_id, path):
    duration = 5.0
    result = demo.run_lockstep(str(path), duration, domain_id=ros_domain_id,
                               executor_kind='events', full_monitor=True, timeout=60.0)
    assert result is not None and result['completed']
    assert result['steps'] == 500
    diffs, tr = _compare(result, path, duration)
    print({k: f'{v:.2e}' for k, v in diffs.items()}, f"{result['steps_per_s']:.0f} steps/s")
    assert max(diffs.values()) <= TOL, diffs
    err = result['metrics']['attitude_error']
    np.testing.assert_allclose(err, tr.metrics['attitude_error'], atol=TOL)
    assert err[0] > 3.5 and err[-1] < 0.05, (err[0], err[-1])


@pytest.mark.parametrize('name', ['paper_so3_vehicle.yaml', 'paper_so3_vehicle_gyro_only.yaml'])
def test_vehicle_lockstep_equals_sampled_simulator(ros_domain_id, name):
    """
    The vehicle files over ROS equal the sampled simulator.

    Estimator attitude in Imu.orientation (or the biased gyro), imu/data_raw, disturbance
    torque, d_hat: the same seeded sensor errors and the same quaternion conversions on
    both sides, so the commands (which see the estimated attitude and rate) agree.
    """
    duration = 3.0
    path = VEHICLE.parent / name
    result = demo.run_lockstep(str(path), duration, domain_id=ros_domain_id,
                               executor_kind='events', full_monitor=True, timeout=60.0)
    assert result is not None and result['completed']
    diffs, tr = _compare(result, path, duration)
    assert max(diffs.values()) <= TOL, diffs
    # the estimator's error, or the integrated gyro bias, is in the loop: X_hat != X
    assert np.max(np.abs(tr.states['X_hat'] - tr.states['X'])) > 1e-4


def test_single_threaded_executor_gives_the_same_loop(ros_domain_id):
    """The loop does not depend on the executor (the SingleThreadedExecutor, 1 s)."""
    result = demo.run_lockstep(str(BACKSTEPPING), 1.0, domain_id=ros_domain_id,
                               executor_kind='single', full_monitor=True, timeout=60.0)
    assert result['completed']
    diffs, _ = _compare(result, BACKSTEPPING, 1.0)
    assert max(diffs.values()) <= TOL, diffs


def test_demo_records_a_bag_and_writes_plots(ros_domain_id, tmp_path, capsys):
    args = argparse.Namespace(config=str(BACKSTEPPING), duration=1.0, out=str(tmp_path / 'run'),
                              no_record=False, executor='events', domain_id=ros_domain_id,
                              no_plots=False)
    assert demo.run(args) == 0
    out = capsys.readouterr().out
    assert 'final tr(I - R_e)' in out and 'real-time factor' in out and 'steps/s' in out
    bag = tmp_path / 'run' / 'bag'
    assert (bag / 'metadata.yaml').is_file(), out
    assert str(bag) in out
    text = (bag / 'metadata.yaml').read_text()
    for topic in ('/clock', '/imu', '/command/torque', '/ground_truth/attitude',
                  '/measurements/direction_0', '/reference/direction_1', '/diagnostics'):
        assert f'name: {topic}' in text, topic
    assert list((tmp_path / 'run').glob('*.png')), out


def test_demo_rejects_a_scenario_the_nodes_do_not_run(ros_domain_id, capsys):
    args = argparse.Namespace(config=str(BACKSTEPPING.parent / 'se2_two_robots.yaml'),
                              duration=1.0, out=None, no_record=True, executor='events',
                              domain_id=ros_domain_id, no_plots=True)
    assert demo.run(args) == 2
    assert 'group' in capsys.readouterr().err
