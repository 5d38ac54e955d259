"""
exosystem_node's outputs over ROS: reference/pose is X_d, as reference/attitude is.

In process (the executor fixture): a peer publishes /clock steps (a jump included) and
collects reference/pose, reference/attitude and reference/direction_<i>; the pose must be
the exosystem's X_d of that step (the simulator's ReferenceGenerator stepped as often)
at the origin, frame world, stamped t_k, with the very quaternion of reference/attitude.
"""

import time

from geometry_msgs.msg import PoseStamped
from geometry_msgs.msg import QuaternionStamped
from geometry_msgs.msg import Vector3Stamped
import numpy as np
from rclpy.node import Node
from rosgraph_msgs.msg import Clock

from lie_regulator_ros.config import load_scenario
from lie_regulator_ros.lie.so3 import quaternion_to_matrix
from lie_regulator_ros.nodes.exosystem_node import ExosystemNode
from lie_regulator_ros.nodes.messages import direction_topic
from lie_regulator_ros.nodes.qos import lockstep_qos
from lie_regulator_ros.nodes.timing import ns_to_stamp
from lie_regulator_ros.nodes.timing import stamp_to_ns
from lie_regulator_ros.sim.components import ReferenceGenerator

from .conftest import BACKSTEPPING


def test_reference_pose_is_the_exosystem_attitude(ros_context, executor):
    exo = ExosystemNode(context=ros_context,
                        cli_args=['--ros-args', '--params-file', str(BACKSTEPPING)])
    peer = Node('exosystem_peer', context=ros_context)
    got: dict[str, dict[int, object]] = {}

    def collect(name):
        return lambda msg: got.setdefault(name, {}).__setitem__(stamp_to_ns(msg.header.stamp),
                                                                msg)

    topics = [(PoseStamped, 'reference/pose'), (QuaternionStamped, 'reference/attitude'),
              (Vector3Stamped, direction_topic('reference', 0)),
              (Vector3Stamped, direction_topic('reference', 1))]
    subs = [peer.create_subscription(t, name, collect(name), lockstep_qos())
            for t, name in topics]
    clock = peer.create_publisher(Clock, '/clock', lockstep_qos())
    for node in (exo, peer):
        executor.add_node(node)

    def spin_until(done):
        deadline = time.monotonic() + 10.0
        while not done() and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.02)
        return done()

    try:
        assert spin_until(lambda: clock.get_subscription_count() > 0
                          and all(s.get_publisher_count() > 0 for s in subs))
        steps = [0, 1, 2, 7]                                  # 2 -> 7: several periods
        for k in steps:
            clock.publish(Clock(clock=exo.steps.stamp(k)))
            assert spin_until(lambda: all(exo.steps.ns(k) in got.get(name, {})
                                          for _, name in topics)), (k, got.keys())
        sc = load_scenario(BACKSTEPPING)
        ref = ReferenceGenerator(sc.exosystem, sc.group, sc.y_ring)
        state, at = ref.initial_state(sc.exosystem_initial), 0
        for k in steps:
            while at < k:
                state, at = ref.advance(state, sc.control_period), at + 1
            t_k = exo.steps.ns(k)
            pose = got['reference/pose'][t_k]
            attitude = got['reference/attitude'][t_k]
            assert pose.header.frame_id == 'world'
            assert pose.header.stamp == ns_to_stamp(t_k)
            assert pose.pose.orientation == attitude.quaternion
            p, o = pose.pose.position, pose.pose.orientation
            assert (p.x, p.y, p.z) == (0.0, 0.0, 0.0)
            assert abs(o.x ** 2 + o.y ** 2 + o.z ** 2 + o.w ** 2 - 1.0) < 1e-15
            X_d = quaternion_to_matrix(o.x, o.y, o.z, o.w)
            np.testing.assert_allclose(X_d, state.X_d, rtol=0, atol=1e-12)
            # The directions of the same step are X_d y°_i of the same X_d.
            for i in range(2):
                v = got[direction_topic('reference', i)][t_k].vector
                np.testing.assert_allclose((v.x, v.y, v.z), X_d @ sc.y_ring[i], rtol=0,
                                           atol=1e-12)
        assert np.max(np.abs(state.X_d - sc.exosystem_initial)) > 1e-3     # it moved
    finally:
        for node in (peer, exo):
            node.destroy_node()
