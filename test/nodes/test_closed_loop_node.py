"""
``closed_loop_node``: the three loop nodes in one process on one executor.

In-process: ``make_nodes`` builds the exosystem, plant and regulator from the context's
``--ros-args`` (each its own params-file section) and, when a later node refuses its
parameters, destroys the ones it made.  In lockstep the composed nodes give the same step
outputs as the simulator (test_multiprocess runs the executable over 100 s).  As a process in
real time (5 ms period, 3 s): every Imu sample of the plant is answered by a command with
its stamp, and SIGINT ends it with exit code 0 and the nodes' shutdown lines.
"""

import re
import signal
import subprocess

from geometry_msgs.msg import WrenchStamped
import pytest
import rclpy
from rclpy.qos import qos_profile_sensor_data
from rclpy.qos import QoSProfile
from rclpy.qos import ReliabilityPolicy
from sensor_msgs.msg import Imu

from lie_regulator_ros.nodes import closed_loop_node
from lie_regulator_ros.nodes.exosystem_node import ExosystemNode
from lie_regulator_ros.nodes.parameters import NodeConfigError
from lie_regulator_ros.nodes.plant_node import PlantNode
from lie_regulator_ros.nodes.process import make_executor
from lie_regulator_ros.nodes.process import spin_until
from lie_regulator_ros.nodes.regulator_node import RegulatorNode

from .conftest import BACKSTEPPING, REPO
from .test_multiprocess import _command


def _context(domain_id, *ros_args):
    context = rclpy.Context()
    rclpy.init(args=['test', '--ros-args', '--params-file', str(BACKSTEPPING), *ros_args],
               context=context, domain_id=domain_id)
    return context


def test_make_nodes_builds_the_three_nodes_from_one_command_line(ros_domain_id):
    context = _context(ros_domain_id, '-p', 'control_period:=0.005')
    try:
        nodes = closed_loop_node.make_nodes(context)
        try:
            assert [type(n) for n in nodes] == [ExosystemNode, PlantNode, RegulatorNode]
            assert [n.get_name() for n in nodes] == ['exosystem', 'plant', 'regulator']
            assert {n.steps.dt for n in nodes} == {0.005}
            assert nodes[2].mode == 'backstepping'      # its section of the params file
        finally:
            for node in nodes:
                node.destroy_node()
    finally:
        rclpy.try_shutdown(context=context)


def test_make_nodes_destroys_what_it_made_when_a_later_node_refuses(ros_domain_id,
                                                                    monkeypatch):
    destroyed = []

    def recording(cls):
        class Recording(cls):
            def destroy_node(self):
                destroyed.append(self.get_name())
                super().destroy_node()
        return Recording

    monkeypatch.setattr(closed_loop_node, 'NODE_CLASSES',
                        tuple(recording(c) for c in closed_loop_node.NODE_CLASSES))
    # Only the regulator (made last) declares diagnostics_period.
    context = _context(ros_domain_id, '-p', 'diagnostics_period:=0.0')
    try:
        with pytest.raises(NodeConfigError, match=r'regulator\.diagnostics_period: must be > 0'):
            closed_loop_node.make_nodes(context)
        assert destroyed == ['plant', 'exosystem']
    finally:
        rclpy.try_shutdown(context=context)


@pytest.mark.slow
def test_real_time_process_answers_every_imu_and_exits_cleanly(ros_context, ros_env):
    reliable = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
    node = rclpy.create_node('closed_loop_probe', context=ros_context)
    imu, cmd = [], []

    def stamp(msg):
        return msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec

    node.create_subscription(Imu, 'imu', lambda m: imu.append(stamp(m)),
                             qos_profile_sensor_data)
    node.create_subscription(WrenchStamped, 'command/torque', lambda m: cmd.append(stamp(m)),
                             reliable)
    executor = make_executor(ros_context)
    executor.add_node(node)
    proc = subprocess.Popen(
        _command('closed_loop_node') + ['--ros-args', '--params-file', str(BACKSTEPPING),
                                        '-p', 'timing:=realtime', '-p', 'control_period:=0.005'],
        env=ros_env, cwd=REPO, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT, text=True)
    try:
        assert spin_until(executor, lambda: len(cmd) > 0 or proc.poll() is not None,
                          timeout=60.0, poll=0.05), 'no command within 60 s'
        assert proc.poll() is None, proc.communicate()[0]
        n0 = len(imu)
        spin_until(executor, lambda: False, timeout=3.0)
        window = imu[n0:-1]
        proc.send_signal(signal.SIGINT)
        out = proc.communicate(timeout=30)[0]
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
        executor.shutdown(timeout_sec=1.0)
        node.destroy_node()
    assert proc.returncode == 0, out
    assert 'Traceback' not in out, out
    # 3 s at 5 ms: about 600 samples; a loaded machine may lose a few (best-effort Imu).
    assert len(window) > 300, len(window)
    answered = set(cmd)
    missing = [s for s in window if s not in answered]
    assert len(missing) <= 0.02 * len(window), (len(missing), len(window))
    assert re.search(r'plant: \d+ steps, \d+ missed periods', out), out
    assert re.search(r'exosystem: \d+ ticks, \d+ missed periods', out), out
    assert 'closed_loop_node: executor shut down' in out, out
