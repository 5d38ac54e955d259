"""
Bad parameters of the regulator, at start-up and at run time, are refused with a message.

The message names '<section>.<name>' and the allowed values (the table's text, also for
run-time changes: the table is checked before rclpy's own descriptor check).  A good
run-time change takes effect at the next step and keeps the regulator's state.
"""

import math
import re
import subprocess
import sys
import time

from geometry_msgs.msg import Vector3Stamped
from geometry_msgs.msg import WrenchStamped
import numpy as np
import pytest
import rclpy
from rclpy.parameter import Parameter
from rclpy.parameter_client import AsyncParameterClient
from rclpy.serialization import deserialize_message
from sensor_msgs.msg import Imu

from lie_regulator_ros.nodes.parameters import NodeConfigError
from lie_regulator_ros.nodes.process import make_executor
from lie_regulator_ros.nodes.regulator_node import RegulatorNode

from .conftest import BACKSTEPPING, REPO

ARGS = ['--ros-args', '--params-file', str(BACKSTEPPING)]
ALLOWED = {
    'k_p': r'must be > 0 and <= 1e\+06', 'k_i': r'must be >= 0 and <= 1e\+06',
    'k_d': r'must be >= 0 and <= 1e\+06', 'limit': r'must be > 0 \(inf = no limit\)',
    'timeout': r'must be > 0 and <= 3600', 'tolerance': r'must be > 0 and <= 1',
    'max_rate': r'must be > 0 and <= 1e\+06', 'deadline': r'must be > 0 and <= 60'}
BAD = [
    ('k_p', 0.0, rf"regulator\.k_p: {ALLOWED['k_p']}, got 0\.0"),
    ('k_i', -0.1, rf"regulator\.k_i: {ALLOWED['k_i']}, got -0\.1"),
    ('k_d', math.inf, rf"regulator\.k_d: {ALLOWED['k_d']}, got inf"),
    ('torque_limit', [1.0, -1.0, 1.0], rf"regulator\.torque_limit\[1\]: {ALLOWED['limit']}, "
                                       r'got -1\.0'),
    ('torque_limit', [1.0, 1.0], r'regulator\.torque_limit: expected 3 values \(one per axis\) '
                                 r'or none, got 2'),
    ('rate_limit', [0.0, 1.0, 1.0], rf"regulator\.rate_limit\[0\]: {ALLOWED['limit']}, "
                                    r'got 0\.0'),
    ('rate_limit', [math.nan, 1.0, 1.0], r'regulator\.rate_limit\[0\]: .*got nan'),
    ('anti_windup', 'yes', r"regulator\.anti_windup: expected true or false, got 'yes'"),
    ('input_timeout', 0.0, rf"regulator\.input_timeout: {ALLOWED['timeout']}, got 0\.0"),
    ('input_timeout', 0.001, r'regulator\.input_timeout: must be >= control_period '
                             r'\(0\.01 s\), got 0\.001'),
    ('normalize_tolerance', 1.5, rf"regulator\.normalize_tolerance: {ALLOWED['tolerance']}"),
    ('max_rate', -1.0, rf"regulator\.max_rate: {ALLOWED['max_rate']}, got -1\.0"),
    ('lockstep_deadline', 0.0, rf"regulator\.lockstep_deadline: {ALLOWED['deadline']}"),
    ('diagnostics_period', 0.0, r'regulator\.diagnostics_period: must be > 0 and <= 3600'),
]
IDS = [f'{name}={value}' for name, value, _ in BAD]


@pytest.mark.parametrize('name, value, match', BAD, ids=IDS)
def test_bad_parameter_at_start_up(ros_context, name, value, match):
    with pytest.raises(NodeConfigError, match=match):
        RegulatorNode(context=ros_context, cli_args=ARGS,
                      parameter_overrides=[Parameter(name, value=value)])


def test_bad_parameters_at_run_time(ros_context):
    node = RegulatorNode(context=ros_context, cli_args=ARGS)
    try:
        before = node.regulator
        for name, value, match in BAD:
            result = node.set_parameters([Parameter(name, value=value)])[0]
            assert not result.successful, (name, value)
            assert re.search(match, result.reason), (name, value, result.reason)
            assert node.regulator is before          # nothing changed
        frozen = node.set_parameters([Parameter('body_frame', value='imu_link')])[0]
        assert not frozen.successful
        # rclpy's descriptor check (read_only): it names the parameter
        assert frozen.reason == 'Trying to set a read-only parameter: body_frame.'
    finally:
        node.destroy_node()


def test_bad_type_of_a_read_only_parameter_at_start_up(ros_context):
    with pytest.raises(NodeConfigError, match=r'regulator\.body_frame: expected a string'):
        RegulatorNode(context=ros_context, cli_args=ARGS,
                      parameter_overrides=[Parameter('body_frame', value=3)])


def test_refusal_over_the_parameter_service(ros_context):
    node = RegulatorNode(context=ros_context, cli_args=ARGS)
    client_node = rclpy.create_node('param_client', context=ros_context)
    executor = make_executor(ros_context)
    executor.add_node(node)
    executor.add_node(client_node)
    try:
        client = AsyncParameterClient(client_node, 'regulator')
        deadline = time.monotonic() + 10.0
        while not client.services_are_ready() and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.05)
        future = client.set_parameters([Parameter('torque_limit', value=[1.0, 0.0, 1.0])])
        while not future.done() and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.05)
        result = future.result().results[0]
        assert not result.successful
        assert result.reason.startswith('regulator.torque_limit[1]: must be > 0'), result.reason
    finally:
        executor.shutdown(timeout_sec=1.0)
        client_node.destroy_node()
        node.destroy_node()


def _feed_step(node, k, y, rate):
    for i, v in enumerate(y):
        msg = Vector3Stamped()
        msg.header.stamp = node.steps.stamp(k)
        msg.header.frame_id = 'base_link'
        msg.vector.x, msg.vector.y, msg.vector.z = (float(c) for c in v)
        node.on_direction(i, msg)
    imu = Imu()
    imu.header.stamp = node.steps.stamp(k)
    imu.header.frame_id = 'base_link'
    imu.angular_velocity.x, imu.angular_velocity.y, imu.angular_velocity.z = rate
    node.on_imu(imu)


def test_good_runtime_change_takes_effect_at_the_next_step(ros_context):
    node = RegulatorNode(context=ros_context, cli_args=ARGS)
    sent = []
    node._pub_cmd.publish = lambda data: sent.append(deserialize_message(data, WrenchStamped))
    try:
        y = [(0.0, 1.0, 0.0), (-1.0, 0.0, 0.0)]           # 90 deg off: a large torque
        _feed_step(node, 0, y, (0.5, 0.0, 0.0))
        _feed_step(node, 1, y, (0.5, 0.0, 0.0))
        big = np.abs([sent[-1].wrench.torque.x, sent[-1].wrench.torque.y,
                      sent[-1].wrench.torque.z])
        assert big.max() > 0.5 and node.saturated == 0
        state = node.state
        ok = node.set_parameters([Parameter('torque_limit', value=[0.5, 0.5, 0.5]),
                                  Parameter('k_p', value=3.0),
                                  Parameter('input_timeout', value=0.1)])[0]
        assert ok.successful, ok.reason
        assert node.state is state                       # the state is kept
        assert node.regulator.config.gains.k_p == 3.0 and node.gate.limits.timeout == 0.1
        _feed_step(node, 2, y, (0.5, 0.0, 0.0))
        t = sent[-1].wrench.torque
        assert max(abs(t.x), abs(t.y), abs(t.z)) == pytest.approx(0.5)
        assert node.saturated == 1 and node.steps_done == 3
        ok = node.set_parameters([Parameter('torque_limit', value=[])])[0]
        assert ok.successful and node.regulator.config.command_limit is None
    finally:
        node.destroy_node()


def test_executable_exits_2_naming_a_new_parameter(ros_env):
    out = subprocess.run(
        [sys.executable, '-m', 'lie_regulator_ros.nodes.regulator_node', *ARGS, '-p',
         'torque_limit:=[1.0, -2.0, 1.0]'], env=ros_env, cwd=REPO, capture_output=True,
        text=True, timeout=60, stdin=subprocess.DEVNULL)
    assert out.returncode == 2, out.stderr
    assert ('regulator_node: error: regulator.torque_limit[1]: must be > 0 (inf = no limit), '
            'got -2.0') in out.stderr
    assert 'Traceback' not in out.stderr
