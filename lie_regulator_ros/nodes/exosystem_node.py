"""
``exosystem_node``: the exosystem X_d' = mrp(C w) X_d, w' = S w, publishing the reference.

Publishes (relative names, frame ``world``), all stamped with the sample time t_k:

* ``reference/direction_<i>`` (geometry_msgs/Vector3Stamped): X_d y°_i, one per direction;
* ``reference/velocity`` (Vector3Stamped): the inertial angular velocity °Omega_d = C w;
* ``reference/acceleration`` (Vector3Stamped): its derivative C S w (for the feedforward
  baseline of the regulator only);
* ``reference/attitude`` (geometry_msgs/QuaternionStamped): R_d, ground truth for evaluation.

Lockstep: the node follows ``/clock``; on t_k it advances its
:class:`~lie_regulator_ros.sim.components.ReferenceGenerator` to step k and publishes; a
repeated t_k re-publishes the cached outputs.  Real-time: a timer at control_period.
"""

from typing import Optional, Sequence

from geometry_msgs.msg import QuaternionStamped
from geometry_msgs.msg import Vector3Stamped
from rosgraph_msgs.msg import Clock

from .. import config
from .. import lie
from ..sim.components import ReferenceGenerator, ReferenceState
from .common import direction_topic
from .common import lockstep_qos
from .common import LOCKSTEP
from .common import LoopNode
from .common import matrix_to_quaternion
from .common import RealtimeTicker
from .common import run_node
from .common import sensor_qos
from .common import set_vector3
from .common import WORLD_FRAME


class ExosystemNode(LoopNode):
    """The exosystem node (see the module docstring for topics and timing)."""

    SECTION = 'exosystem'
    SIM_TIME = True

    def setup(self) -> None:
        """Build the reference generator from the parameters and wire the topics."""
        values = self.values
        exo, X_d0 = config.build_exosystem(values)
        y_ring = config.build_directions(values)
        self.generator = ReferenceGenerator(exo, lie.get_group(values['group']), y_ring)
        self.state: ReferenceState = self.generator.initial_state(X_d0)
        self.k = 0
        self._cache: Optional[list] = None
        self.stale = 0
        self.republished = 0
        qos = sensor_qos(self.timing)
        self._pub_dirs = [self.create_publisher(Vector3Stamped,
                                                direction_topic('reference', i), qos)
                          for i in range(y_ring.shape[0])]
        self._pub_vel = self.create_publisher(Vector3Stamped, 'reference/velocity', qos)
        self._pub_acc = self.create_publisher(Vector3Stamped, 'reference/acceleration', qos)
        self._pub_att = self.create_publisher(QuaternionStamped, 'reference/attitude', qos)
        if self.timing == LOCKSTEP:
            self._clock_sub = self.create_subscription(Clock, '/clock', self._on_clock,
                                                       lockstep_qos())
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
            self._cache = None

    def _messages(self, stamp) -> list:
        gen, st = self.generator, self.state
        out = []
        for d in gen.directions(st):
            msg = Vector3Stamped()
            msg.header.stamp = stamp
            msg.header.frame_id = WORLD_FRAME
            set_vector3(msg.vector, d)
            out.append(msg)
        for v in (gen.velocity(st), gen.exo.velocity(gen.exo.S @ st.w)):
            msg = Vector3Stamped()
            msg.header.stamp = stamp
            msg.header.frame_id = WORLD_FRAME
            set_vector3(msg.vector, v)
            out.append(msg)
        att = QuaternionStamped()
        att.header.stamp = stamp
        att.header.frame_id = WORLD_FRAME
        q = att.quaternion
        q.x, q.y, q.z, q.w = matrix_to_quaternion(st.X_d)
        out.append(att)
        return out

    def publish_current(self, stamp=None) -> None:
        """Publish (or re-publish the cached) outputs of the current step."""
        if self._cache is None:
            self._cache = self._messages(stamp if stamp is not None
                                         else self.steps.stamp(self.k))
        pubs = self._pub_dirs + [self._pub_vel, self._pub_acc, self._pub_att]
        for pub, msg in zip(pubs, self._cache):
            pub.publish(msg)

    def _on_clock(self, msg: Clock) -> None:
        k = self.steps.step_of(msg.clock)
        if k is None or k < self.k:
            self.stale += 1
            return
        if k == self.k and self._cache is not None:
            self.republished += 1
        self.advance_to(k)
        self.publish_current()

    def _on_timer(self) -> None:
        k = self.ticker.due(self.get_clock().now().nanoseconds, self.k)
        self.advance_to(k)
        if self._cache is None:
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
