"""
``exosystem_node``: the exosystem X_d' = mrp(C w) X_d, w' = S w, publishing the reference.

Publishes (relative names, frame ``world``), all stamped with the sample time t_k:

* ``reference/direction_<i>`` (geometry_msgs/Vector3Stamped): X_d y°_i, one per direction;
* ``reference/velocity`` (Vector3Stamped): the inertial angular velocity °Omega_d = C w;
* ``reference/acceleration`` (Vector3Stamped): its derivative C S w (for the feedforward
  baseline of the regulator only);
* ``reference/attitude`` (geometry_msgs/QuaternionStamped): R_d, ground truth for evaluation;
* ``reference/pose`` (geometry_msgs/PoseStamped): the same X_d as a pose at the origin, the
  type RViz2 and Foxglove display without configuration.

Lockstep: the node follows ``/clock``; on t_k it advances its
:class:`~lie_regulator_ros.sim.components.ReferenceGenerator` to step k and publishes; a
repeated t_k re-publishes the cached outputs.  Real-time: a timer at control_period.
Messages go out serialised and /clock is taken raw (:mod:`.cdr`: no rclpy message objects
on the per-step path).
"""

from typing import Optional, Sequence

from builtin_interfaces.msg import Time as TimeMsg
from geometry_msgs.msg import PoseStamped
from geometry_msgs.msg import QuaternionStamped
from geometry_msgs.msg import Vector3Stamped
import numpy as np
from rosgraph_msgs.msg import Clock

from .. import config
from .. import lie
from ..sim.components import ReferenceGenerator, ReferenceState
from ..lie.so3 import matrix_to_quaternion
from . import cdr
from .loop_node import LoopNode
from .messages import direction_topic
from .messages import WORLD_FRAME
from .process import run_node
from .qos import lockstep_qos
from .qos import sensor_qos
from .timing import LOCKSTEP
from .timing import RealtimeTicker
from .timing import stamp_to_ns


class ExosystemNode(LoopNode):
    """The exosystem node (see the module docstring for topics and timing)."""

    SECTION = 'exosystem'

    def setup(self) -> None:
        """Build the reference generator from the parameters and wire the topics."""
        values = self.values
        exo, X_d0 = config.build_exosystem(values)
        y_ring = config.build_directions(values)
        self.generator = ReferenceGenerator(exo, lie.get_group(values['group']), y_ring)
        self.state: ReferenceState = self.generator.initial_state(X_d0)
        # Compile (or load from the disk cache) the reference kernel before the first period.
        warm = self.generator.warm_up(X_d0, values['control_period'])
        self.get_logger().info(f'exosystem: step kernel ready in {warm:.3f} s')
        self.k = 0
        self._filled = False               # self._payloads hold step k's outputs
        self._payloads: list[bytes] = []
        self._vector_writer = cdr.vector3_writer(WORLD_FRAME)
        self._attitude_writer = cdr.quaternion_writer(WORLD_FRAME)
        self._pose_writer = cdr.pose_writer(WORLD_FRAME)
        # [C; C S] w = (velocity C w, acceleration C S w) in one product
        self._vel_acc = np.vstack([exo.C, exo.C @ exo.S])
        self.stale = 0
        self.republished = 0
        qos = sensor_qos(self.timing)
        self._pub_dirs = [self.create_publisher(Vector3Stamped,
                                                direction_topic('reference', i), qos)
                          for i in range(y_ring.shape[0])]
        self._pub_vel = self.create_publisher(Vector3Stamped, 'reference/velocity', qos)
        self._pub_acc = self.create_publisher(Vector3Stamped, 'reference/acceleration', qos)
        self._pub_att = self.create_publisher(QuaternionStamped, 'reference/attitude', qos)
        self._pub_pose = self.create_publisher(PoseStamped, 'reference/pose', qos)
        if self.timing == LOCKSTEP:
            self._clock_sub = self.create_subscription(Clock, '/clock', self._on_clock,
                                                       lockstep_qos(), raw=True)
        else:
            self.ticker = RealtimeTicker(self.steps.dt_ns)
            self._timer = self.create_timer(self.steps.dt, self._on_timer)
        self.get_logger().info(
            f'exosystem: {exo.state_dim} states, {y_ring.shape[0]} directions, '
            f'timing {self.timing}, dt {self.steps.dt} s')

    # -------------------------------------------------------------------------- stepping
    def advance_to(self, k: int) -> None:
        """Advance the reference to step k (>= the current step) by whole periods."""
        while self.k < k:
            self.state = self.generator.advance(self.state, self.steps.dt)
            self.k += 1
            self._filled = False

    def _fill(self, stamp_ns: int) -> None:
        """Serialise the step's outputs: directions, velocity, acceleration, R_d (twice)."""
        st = self.state
        sec, nanosec = cdr.split_stamp(stamp_ns)
        values = self.generator.directions(st).tolist()
        va = (self._vel_acc @ st.w).tolist()
        half = len(va) // 2
        values.append(va[:3])
        values.append(va[half:half + 3])
        encode = self._vector_writer.encode
        payloads = [encode(sec, nanosec, v) for v in values]
        q = matrix_to_quaternion(st.X_d)
        payloads.append(self._attitude_writer.encode(sec, nanosec, q))
        payloads.append(self._pose_writer.encode(sec, nanosec, q))
        self._payloads = payloads
        self._filled = True

    def publish_current(self, stamp: Optional[TimeMsg] = None) -> None:
        """Publish (or re-publish the unchanged) outputs of the current step."""
        if not self._filled:
            self._fill(self.steps.ns(self.k) if stamp is None else stamp_to_ns(stamp))
        pubs = self._pub_dirs + [self._pub_vel, self._pub_acc, self._pub_att, self._pub_pose]
        for pub, payload in zip(pubs, self._payloads):
            pub.publish(payload)

    def _on_clock(self, data: bytes) -> None:
        try:
            k = self.steps.step_of_ns(cdr.read_clock(data))
        except cdr.CdrError as err:
            self.stale += 1
            self.get_logger().error(f'exosystem: /clock dropped: {err}',
                                    throttle_duration_sec=2.0)
            return
        if k is None or k < self.k:
            self.stale += 1
            return
        if k == self.k and self._filled:
            self.republished += 1
        self.advance_to(k)
        self.publish_current()

    def _on_timer(self) -> None:
        k = self.ticker.due(self.get_clock().now().nanoseconds, self.k)
        self.advance_to(k)
        if not self._filled:
            self.publish_current(self.get_clock().now().to_msg())

    def destroy_node(self) -> None:
        """Log the real-time statistics, then destroy the node."""
        if self.timing != LOCKSTEP and getattr(self, 'ticker', None) is not None:
            self.get_logger().info(f'exosystem: {self.ticker.ticks} ticks, '
                                   f'{self.ticker.missed} missed periods')
        super().destroy_node()


def main(args: Optional[Sequence[str]] = None) -> int:
    """Run ``exosystem_node`` (``--help`` for usage; exit 0 on SIGINT, 2 on a bad parameter)."""
    return run_node('exosystem_node', 'Exosystem of the lie_regulator_ros loop: publishes the '
                    'reference directions, velocity and attitude.', 'exosystem',
                    lambda context: ExosystemNode(context=context), args)


if __name__ == '__main__':
    import sys
    sys.exit(main())
