"""
Real-time regulator: a step runs on the arrival of a complete sample set, not on a tick.

The callbacks are called directly (no executor, no timer), with stamps of the node's own
clock, so each case is deterministic: the step happens inside the callback that completes
the set (Imu last or a direction last); a set that never completes is stepped by a tick
half a period later on the earlier direction sample (counted as fallback); a tick with no
new Imu since the last one is a skipped tick; a stale input is a safe hold from the timer
only.  The watchdog ticks every control period, but at 1 kHz every 10 ms.
"""

import math
import time

from geometry_msgs.msg import Vector3Stamped
import numpy as np
import pytest
import rclpy
from rclpy.parameter import Parameter
from rclpy.qos import qos_profile_sensor_data
from sensor_msgs.msg import Imu

from lie_regulator_ros.nodes.plant_node import PlantNode
from lie_regulator_ros.nodes.regulator_node import RegulatorNode
from lie_regulator_ros.nodes.timing import ns_to_stamp

from .conftest import BACKSTEPPING

DIRECTIONS = ([0.0, 0.0, 1.0], [1.0, 0.0, 0.0])


@pytest.fixture
def regulator(ros_context):
    """Yield a real-time regulator node of the paper scenario (10 ms period)."""
    node = RegulatorNode(context=ros_context,
                         cli_args=['--ros-args', '--params-file', str(BACKSTEPPING)],
                         parameter_overrides=[Parameter('timing', value='realtime')])
    node._timer.cancel()            # the test calls on_timer itself
    yield node
    node.destroy_node()


def _direction(i: int, stamp_ns: int) -> Vector3Stamped:
    msg = Vector3Stamped()
    msg.header.stamp = ns_to_stamp(stamp_ns)
    msg.header.frame_id = 'base_link'
    msg.vector.x, msg.vector.y, msg.vector.z = DIRECTIONS[i]
    return msg


def _imu(stamp_ns: int) -> Imu:
    msg = Imu()
    msg.header.stamp = ns_to_stamp(stamp_ns)
    msg.header.frame_id = 'base_link'
    msg.angular_velocity.x = 0.1
    return msg


def _now(node: RegulatorNode) -> int:
    return node.get_clock().now().nanoseconds


def test_steps_when_the_imu_completes_the_set(regulator):
    for k in range(3):
        t = _now(regulator)
        regulator.on_direction(0, _direction(0, t))
        regulator.on_direction(1, _direction(1, t))
        assert regulator.steps_done == k
        regulator.on_imu(_imu(t))
        assert regulator.steps_done == k + 1 and regulator.run_state == 'ACTIVE'
        assert regulator.trigger.last_imu_ns == t and regulator.fallback_steps == 0
    regulator.on_timer()            # steps since the last tick: nothing to do
    assert regulator.steps_done == 3 and regulator.skipped_ticks == 0
    regulator.on_timer()            # a whole tick without a new Imu sample
    assert regulator.steps_done == 3 and regulator.skipped_ticks == 1


def test_steps_when_a_direction_completes_the_set(regulator):
    t = _now(regulator)
    regulator.on_imu(_imu(t))
    regulator.on_direction(0, _direction(0, t))
    assert regulator.steps_done == 0
    regulator.on_direction(1, _direction(1, t))
    assert regulator.steps_done == 1


def test_timer_covers_a_set_that_never_completes(regulator):
    t0 = _now(regulator)
    for i in range(2):
        regulator.on_direction(i, _direction(i, t0))
    regulator.on_imu(_imu(t0))
    assert regulator.steps_done == 1
    t1 = t0 + regulator.steps.dt_ns
    regulator.on_direction(0, _direction(0, t1))     # direction 1 of t1 is lost
    regulator.on_imu(_imu(t1))
    assert regulator.steps_done == 1
    # A tick waits half a period for the set, then steps on the earlier direction 1
    # (the tick's time is given: on_timer would read the clock).
    half = regulator.steps.dt_ns // 2
    regulator._realtime_step(t1 + half - 1, on_arrival=False)
    assert regulator.steps_done == 1
    regulator._realtime_step(t1 + half, on_arrival=False)
    assert regulator.steps_done == 2 and regulator.fallback_steps == 1
    assert regulator.run_state == 'ACTIVE'


def test_watchdog_period(ros_context):
    periods = {}
    for dt in (0.01, 0.001):
        node = RegulatorNode(context=ros_context, cli_args=[
            '--ros-args', '--params-file', str(BACKSTEPPING)], parameter_overrides=[
            Parameter('timing', value='realtime'), Parameter('control_period', value=dt)])
        periods[dt] = (node.watchdog_period, node._timer.timer_period_ns)
        node.set_parameters([Parameter('input_timeout', value=0.02)])
        periods[dt] += (node.watchdog_period,)
        node.destroy_node()
    # timeout 50 ms -> 10 ms; 1 kHz: 10 ms, then 4 ms for a 20 ms timeout
    assert periods[0.01] == (0.01, 10_000_000, 0.01)
    assert periods[0.001] == (0.01, 10_000_000, pytest.approx(0.004))


def test_stale_inputs_hold_from_the_timer(regulator):
    t_old = _now(regulator) - int(1e9)      # 1 s old: beyond input_timeout (50 ms)
    for i in range(2):
        regulator.on_direction(i, _direction(i, t_old))
    regulator.on_imu(_imu(t_old))
    assert regulator.steps_done == 0        # a late set is not stepped on arrival
    regulator.on_timer()
    assert regulator.steps_done == 1 and regulator.run_state == 'SAFE_HOLD'
    assert regulator.hold_reason == 'stale'


@pytest.mark.parametrize('timeout', [0.1, 0.0])
def test_realtime_plant_applies_zero_after_the_command_timeout(ros_context, timeout):
    """A command older than command_timeout is no longer applied (0: hold it forever)."""
    from geometry_msgs.msg import WrenchStamped

    from lie_regulator_ros.nodes import cdr

    plant = PlantNode(context=ros_context,
                      cli_args=['--ros-args', '--params-file', str(BACKSTEPPING)],
                      parameter_overrides=[Parameter('timing', value='realtime'),
                                           Parameter('command_timeout', value=timeout)])
    plant._timer.cancel()
    writer = cdr.command_writer(WrenchStamped, 'base_link')
    far_future = (2**31 - 1, 0)            # a wrong stamp (year 2038): no effect
    try:
        assert plant.applied_command(_now(plant)).tolist() == [0.0, 0.0, 0.0]   # none yet
        plant._on_command(writer.encode(*far_future, (0.1, -0.2, 0.3)))
        t0 = _now(plant)
        assert plant.applied_command(t0 + 50_000_000).tolist() == [0.1, -0.2, 0.3]
        plant._on_command(writer.encode(*far_future, (math.nan, 9.0, 9.0)))  # ignored
        late = plant.applied_command(_now(plant) + 150_000_000).tolist()
        if timeout > 0.0:
            assert late == [0.0, 0.0, 0.0] and plant.timed_out_periods == 1
        else:
            assert late == [0.1, -0.2, 0.3] and plant.timed_out_periods == 0
        plant._on_command(writer.encode(0, 0, (0.0, 0.5, 0.0)))   # stamp zero: fresh too
        assert plant.applied_command(_now(plant) + 1_000_000).tolist() == [0.0, 0.5, 0.0]
    finally:
        plant.destroy_node()


def test_realtime_plant_imu_runs_at_imu_rate_multiple(ros_context, executor):
    """imu_rate_multiple K: K Imu samples (estimate and raw) per control period in real time."""
    vehicle = BACKSTEPPING.parent / 'paper_so3_vehicle.yaml'
    plant = PlantNode(context=ros_context,
                      cli_args=['--ros-args', '--params-file', str(vehicle)],
                      parameter_overrides=[Parameter('timing', value='realtime'),
                                           Parameter('imu_rate_multiple', value=4)])
    plant._timer.cancel()

    class OnTime:
        """A ticker whose every tick is the next period (no missed period on a slow VM)."""

        missed = 0

        def due(self, now_ns, current):
            return current + 1

    plant.ticker = OnTime()
    probe = rclpy.create_node('probe', context=ros_context)
    seen = {'imu': [], 'raw': [], 'dir': []}
    qos = qos_profile_sensor_data
    probe.create_subscription(Imu, 'imu', seen['imu'].append, qos)
    probe.create_subscription(Imu, 'imu/data_raw', seen['raw'].append, qos)
    probe.create_subscription(Vector3Stamped, 'measurements/direction_0', seen['dir'].append,
                              qos)
    executor.add_node(plant)
    executor.add_node(probe)
    try:
        deadline = time.monotonic() + 10.0
        while plant._pub_imu.get_subscription_count() < 1 and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.05)
        plant._latest_dirs = {0: [1.0, 0.0, 0.0], 1: [0.0, 1.0, 0.0]}
        ticks = 12
        for j in range(ticks):
            plant._on_timer()
            # best-effort sensor QoS: take each tick's messages before the next
            end = time.monotonic() + 5.0
            while (len(seen['imu']) <= j or len(seen['raw']) <= j) \
                    and time.monotonic() < end:
                executor.spin_once(timeout_sec=0.05)
        for _ in range(5):
            executor.spin_once(timeout_sec=0.05)
    finally:
        executor.remove_node(plant)
        executor.remove_node(probe)
        plant.destroy_node()
        probe.destroy_node()
    assert len(seen['imu']) == len(seen['raw']) == ticks
    assert len(seen['dir']) == ticks // 4        # the directions at the control rate
    assert all(m.orientation_covariance[0] != -1.0 for m in seen['imu'])   # the estimate
    assert all(m.orientation_covariance[0] == -1.0 for m in seen['raw'])   # the raw gyro
    # the raw gyro carries the 0.02 rad/s bias, the estimate only the 1e-3 residual
    raw = np.array([[m.angular_velocity.x, m.angular_velocity.y, m.angular_velocity.z]
                    for m in seen['raw']])
    est = np.array([[m.angular_velocity.x, m.angular_velocity.y, m.angular_velocity.z]
                    for m in seen['imu']])
    assert np.all(np.abs(raw - est - 0.019) < 0.002)
