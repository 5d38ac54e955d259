"""
``direction_sensor_node``: body directions y_i = R^T X_d y°_i from a vehicle's attitude.

On a vehicle without a sensor that measures the reference directions directly (a camera
observing a target's markers, a star tracker), they follow from the attitude R of the
vehicle's own estimator and the exosystem's inertial directions d_i = X_d y°_i.

Subscribes to ``reference/direction_<i>`` (geometry_msgs/Vector3Stamped, frame ``world``)
and to the estimator's attitude, by ``attitude_topic_type``:

* ``imu``: ``imu`` (sensor_msgs/Imu, frame ``body_frame``), ``orientation`` used only when
  ``orientation_covariance[0] != -1`` (REP 145: -1 means no orientation; such a sample is
  counted in ``no_orientation`` and gives nothing);
* ``quaternion``: ``attitude`` (geometry_msgs/QuaternionStamped, the body's orientation in
  the estimator's world frame, taken as the exosystem's ``world``);
* ``odometry``: ``odom`` (nav_msgs/Odometry, ``pose.pose.orientation``; its
  ``child_frame_id`` must be ``body_frame``).

Publishes, for each valid attitude sample stamped t (the estimator's time),
``measurements/direction_<i>`` (Vector3Stamped, frame ``body_frame``, stamp t):
R^T d_i, plus seeded Gaussian noise of std ``direction_noise_std`` (reproducible for a
``noise_seed``).  A valid attitude is a finite quaternion whose norm is within 5 %
(:data:`QUATERNION_TOLERANCE`) of 1; it is normalised.

Lockstep: d_i is the reference direction stamped exactly t; the node publishes once every
direction of stamp t and the attitude of stamp t are in, in either arrival order
(:class:`StampPairing`, a small bounded buffer).  A repeated attitude of the last
published stamp re-publishes the cached directions (a plant watchdog re-publishing its
step).  Real-time: the newest d_i, if its stamp is within ``max_age`` of t
(:class:`LatestDirections`, the last one received; a direction newer than the
attitude by more than max_age means the two clocks disagree, so it is refused too), else
nothing (counted in ``stale``).

Every input comes in raw and goes out serialised (:mod:`.cdr`).  Bad input never stops the
node: a malformed payload (``malformed``), a wrong frame, a non-finite direction, a
non-unit or non-finite quaternion (``rejected``) is counted and logged (throttled) with a
message naming the field, kept in ``last_rejection``.
"""

import math
from typing import Any, Callable, Optional, Sequence

from geometry_msgs.msg import QuaternionStamped
from geometry_msgs.msg import Vector3Stamped
from nav_msgs.msg import Odometry
import numpy as np
from sensor_msgs.msg import Imu

from .. import config
from ..lie.so3 import quaternion_to_matrix
from . import cdr
from .loop_node import LoopNode
from .messages import direction_topic, WORLD_FRAME
from .process import run_node
from .qos import sensor_qos
from .timing import LOCKSTEP

#: A quaternion whose norm differs from 1 by more than this fraction is rejected.
QUATERNION_TOLERANCE = 0.05
#: Lockstep: stamps kept waiting for their partner, per side (attitude, directions).
PAIRING_CAPACITY = 8
#: Seconds between two logs of the same kind (rclpy throttle_duration_sec).
LOG_THROTTLE_S = 2.0
#: attitude_topic_type -> (topic, message type, reader, field of the quaternion).
ATTITUDE_TOPICS = {
    'imu': ('imu', Imu, cdr.READ_IMU_ESTIMATE, 'orientation'),
    'quaternion': ('attitude', QuaternionStamped, cdr.READ_QUATERNION, 'quaternion'),
    'odometry': ('odom', Odometry, cdr.READ_ODOMETRY, 'pose.pose.orientation'),
}
_NO_ORIENTATION = -1.0          # Imu orientation_covariance[0]: not provided (REP 145)
_NS = 1_000_000_000


def attitude_matrix(q: Sequence[float], field: str) -> np.ndarray:
    """
    Return the rotation matrix (3, 3) of a quaternion (x, y, z, w), normalised.

    Raises ValueError naming `field` if a component is not finite or the norm differs from
    1 by more than QUATERNION_TOLERANCE (a garbled or uninitialised estimate).
    """
    if not all(math.isfinite(c) for c in q):
        raise ValueError(f'{field}: not finite, got {tuple(q)}')
    norm = math.sqrt(sum(c * c for c in q))
    if abs(norm - 1.0) > QUATERNION_TOLERANCE:
        raise ValueError(f'{field}: norm {norm:.6g}, not a unit quaternion (allowed '
                         f'1 +/- {QUATERNION_TOLERANCE:g})')
    return quaternion_to_matrix(*q)


class StampPairing:
    """
    Lockstep: pair each attitude sample with the nu reference directions of its stamp.

    :meth:`add_direction` and :meth:`add_attitude` return (stamp_ns, attitude,
    [d_0, ..., d_nu-1]) when their sample completes a stamp, else None; either side may
    come first.  At most `capacity` stamps wait on each side (the oldest is dropped
    beyond).  Completing stamp t drops whatever older stamps still wait (they could only
    be published out of order); a later sample stamped t or earlier is late.  Both are
    counted (``dropped``, ``late``).  No ROS: tested on its own.
    """

    def __init__(self, nu: int, capacity: int = PAIRING_CAPACITY) -> None:
        """Pair attitudes with nu directions; keep at most `capacity` stamps per side."""
        if nu < 1 or capacity < 1:
            raise ValueError(f'nu {nu} and capacity {capacity}: both must be >= 1')
        self.nu = nu
        self.capacity = capacity
        self._directions: dict[int, dict[int, Any]] = {}
        self._attitudes: dict[int, Any] = {}
        self.last_stamp: Optional[int] = None     # the last completed stamp
        self.dropped = 0
        self.late = 0

    @property
    def waiting(self) -> tuple[int, int]:
        """Return the numbers of stamps waiting: (attitudes, direction sets)."""
        return len(self._attitudes), len(self._directions)

    def add_direction(self, i: int, stamp_ns: int, value: Any) -> Optional[tuple]:
        """Add direction i stamped stamp_ns; return the completed stamp's set, or None."""
        if not 0 <= i < self.nu:
            raise IndexError(f'direction {i}: outside 0..{self.nu - 1}')
        if self._late(stamp_ns):
            return None
        got = self._directions.get(stamp_ns)
        if got is None:
            got = self._directions[stamp_ns] = {}
            self._bound(self._directions)
        got[i] = value
        return self._complete(stamp_ns)

    def add_attitude(self, stamp_ns: int, attitude: Any) -> Optional[tuple]:
        """Add the attitude stamped stamp_ns; return the completed stamp's set, or None."""
        if self._late(stamp_ns):
            return None
        new = stamp_ns not in self._attitudes
        self._attitudes[stamp_ns] = attitude
        if new:
            self._bound(self._attitudes)
        return self._complete(stamp_ns)

    def _late(self, stamp_ns: int) -> bool:
        if self.last_stamp is not None and stamp_ns <= self.last_stamp:
            self.late += 1
            return True
        return False

    def _bound(self, store: dict) -> None:
        while len(store) > self.capacity:
            del store[min(store)]
            self.dropped += 1

    def _complete(self, stamp_ns: int) -> Optional[tuple]:
        got = self._directions.get(stamp_ns)
        if got is None or len(got) < self.nu or stamp_ns not in self._attitudes:
            return None
        attitude = self._attitudes[stamp_ns]
        for store in (self._directions, self._attitudes):
            for stamp in [s for s in store if s <= stamp_ns]:
                del store[stamp]
                if stamp < stamp_ns:
                    self.dropped += 1
        self.last_stamp = stamp_ns
        return stamp_ns, attitude, [got[i] for i in range(self.nu)]


class LatestDirections:
    """
    Real time: the newest reference direction of each index, used near the attitude stamp.

    The newest is the last one received (one publisher per topic: the exosystem's stream in
    order), not the one with the largest stamp, so that one wrongly stamped in the future
    cannot shadow the good ones after it.  :meth:`select` returns the nu newest directions
    if every one is stamped within max_age_ns of the attitude stamp, else None and the
    reason naming the direction.  No ROS: tested on its own.
    """

    def __init__(self, nu: int, max_age_ns: int) -> None:
        """Keep the newest of nu directions; accept them within max_age_ns."""
        self.nu = nu
        self.max_age_ns = max_age_ns
        self._latest: dict[int, tuple[int, Any]] = {}

    def add(self, i: int, stamp_ns: int, value: Any) -> None:
        """Keep direction i stamped stamp_ns as the newest one."""
        if not 0 <= i < self.nu:
            raise IndexError(f'direction {i}: outside 0..{self.nu - 1}')
        self._latest[i] = (stamp_ns, value)

    def select(self, stamp_ns: int) -> tuple[Optional[list], str]:
        """Return ([d_0, ..., d_nu-1], '') for an attitude stamped stamp_ns, or (None, why)."""
        out = []
        for i in range(self.nu):
            kept = self._latest.get(i)
            if kept is None:
                return None, f'{direction_topic("reference", i)}: none received yet'
            age = stamp_ns - kept[0]
            if abs(age) > self.max_age_ns:
                return None, (f'{direction_topic("reference", i)}: stamped {abs(age) / _NS:g} s '
                              f'{"before" if age > 0 else "after"} the attitude, max_age '
                              f'{self.max_age_ns / _NS:g} s')
            out.append(kept[1])
        return out, ''


class DirectionSensorNode(LoopNode):
    """The direction sensor node (see the module docstring for topics and timing)."""

    SECTION = 'direction_sensor'

    def setup(self) -> None:
        """Read the parameters and wire the topics."""
        values = self.values
        self.nu = config.build_directions(values).shape[0]
        self.body_frame = values['body_frame']
        self.attitude_type = values['attitude_topic_type']
        self.noise_std = values['direction_noise_std']
        self.rng = np.random.default_rng(values['noise_seed'])
        topic, msg_type, self._read_attitude, field = ATTITUDE_TOPICS[self.attitude_type]
        self.attitude_topic = topic
        self._field = f'{topic}.{field}'
        self.pairing = StampPairing(self.nu)
        self.latest = LatestDirections(self.nu, int(round(values['max_age'] * _NS)))
        # Counters (totals since start).
        self.received = 0           # attitude samples read
        self.directions_received = 0    # valid reference directions
        self.published = 0          # direction sets published (re-publications apart)
        self.republished = 0
        self.malformed = 0
        self.rejected = 0
        self.no_orientation = 0
        self.stale = 0
        self.callback_errors = 0
        self.last_rejection = ''
        self._payloads: list[bytes] = []
        self._writer = cdr.vector3_writer(self.body_frame)
        qos = sensor_qos(self.timing)
        self._pubs = [self.create_publisher(Vector3Stamped, direction_topic('measurements', i),
                                            qos)
                      for i in range(self.nu)]
        self._subs_dirs = [
            self.create_subscription(
                Vector3Stamped, direction_topic('reference', i),
                lambda data, i=i: self._guarded(self._on_direction, i, data), qos, raw=True)
            for i in range(self.nu)]
        self._sub_attitude = self.create_subscription(
            msg_type, topic, lambda data: self._guarded(self._on_attitude, data), qos,
            raw=True)
        self.get_logger().info(
            f'direction_sensor: {self.nu} directions from the {self.attitude_type} attitude '
            f'on {topic}, frame {self.body_frame!r}, timing {self.timing}, noise std '
            f'{self.noise_std:g}')

    # --------------------------------------------------------------------------- inputs
    def _guarded(self, callback: Callable[..., None], *args: Any) -> None:
        """Run a callback; an unexpected error is counted and logged, never raised."""
        try:
            callback(*args)
        except Exception as err:  # noqa: B902 - a callback must not stop the executor
            self.callback_errors += 1
            self.get_logger().error(f'direction_sensor: callback error ({self.callback_errors} '
                                    f'so far): {type(err).__name__}: {err}',
                                    throttle_duration_sec=LOG_THROTTLE_S)

    def _reject(self, text: str) -> None:
        self.rejected += 1
        self.last_rejection = text
        self.get_logger().warning(f'direction_sensor: rejected ({self.rejected} so far): '
                                  f'{text}', throttle_duration_sec=LOG_THROTTLE_S)

    def _read(self, reader: Callable[[bytes], tuple], data: bytes) -> Optional[tuple]:
        """Return the sample of a raw input, or None if malformed (counted, logged)."""
        try:
            return reader(data)
        except cdr.CdrError as err:
            self.malformed += 1
            self.last_rejection = str(err)
            self.get_logger().error(f'direction_sensor: input dropped ({self.malformed} so '
                                    f'far): {err}', throttle_duration_sec=LOG_THROTTLE_S)
            return None

    def _on_direction(self, i: int, data: bytes) -> None:
        sample = self._read(cdr.READ_VECTOR3, data)
        if sample is None:
            return
        stamp_ns, frame_id, d = sample
        name = direction_topic('reference', i)
        if frame_id != WORLD_FRAME:
            self._reject(f'{name}: header.frame_id {frame_id!r}, expected {WORLD_FRAME!r}')
            return
        if not all(math.isfinite(c) for c in d):
            self._reject(f'{name}.vector: not finite, got {d}')
            return
        self.directions_received += 1
        if self.timing == LOCKSTEP:
            done = self.pairing.add_direction(i, stamp_ns, d)
            if done is not None:
                self._publish(*done)
        else:
            self.latest.add(i, stamp_ns, d)

    def _on_attitude(self, data: bytes) -> None:
        sample = self._read(self._read_attitude, data)
        if sample is None:
            return
        self.received += 1
        stamp_ns, frame_id, values = sample[:3]
        topic = self.attitude_topic
        if self.attitude_type == 'imu':
            if self.body_frame and frame_id != self.body_frame:
                self._reject(f'{topic}: header.frame_id {frame_id!r}, expected '
                             f'{self.body_frame!r} (body_frame)')
                return
            if values[4] == _NO_ORIENTATION:
                self.no_orientation += 1
                self.get_logger().warning(
                    f'direction_sensor: {topic} carries no orientation '
                    '(orientation_covariance[0] = -1, REP 145); nothing to publish '
                    f'({self.no_orientation} such samples)', throttle_duration_sec=10.0)
                return
        elif self.attitude_type == 'odometry' and self.body_frame \
                and sample[3] != self.body_frame:
            self._reject(f'{topic}: child_frame_id {sample[3]!r}, expected '
                         f'{self.body_frame!r} (body_frame)')
            return
        try:
            R = attitude_matrix(values[:4], self._field)
        except ValueError as err:
            self._reject(str(err))
            return
        if self.timing == LOCKSTEP:
            if stamp_ns == self.pairing.last_stamp and self._payloads:
                self.republished += 1
                self._send()
                return
            done = self.pairing.add_attitude(stamp_ns, R)
            if done is not None:
                self._publish(*done)
            return
        directions, reason = self.latest.select(stamp_ns)
        if directions is None:
            self.stale += 1
            self.get_logger().warning(f'direction_sensor: nothing published for the attitude '
                                      f'at {stamp_ns / _NS:.9f} s ({self.stale} so far): '
                                      f'{reason}', throttle_duration_sec=LOG_THROTTLE_S)
            return
        self._publish(stamp_ns, R, directions)

    # --------------------------------------------------------------------------- output
    def _publish(self, stamp_ns: int, R: np.ndarray, directions: list) -> None:
        """Publish y_i = R^T d_i (+ noise) stamped stamp_ns."""
        y = np.array(directions, dtype=float) @ R          # row i: (R^T d_i)^T
        if self.noise_std > 0.0:
            y = y + self.rng.normal(0.0, self.noise_std, size=y.shape)
        sec, nanosec = cdr.split_stamp(stamp_ns)
        encode = self._writer.encode
        self._payloads = [encode(sec, nanosec, v) for v in y.tolist()]
        self.published += 1
        self._send()

    def _send(self) -> None:
        for pub, payload in zip(self._pubs, self._payloads):
            pub.publish(payload)

    def destroy_node(self) -> None:
        """Log the run statistics, then destroy the node."""
        if getattr(self, 'pairing', None) is not None:
            self.get_logger().info(
                f'direction_sensor: {self.received} attitude samples, {self.published} '
                f'direction sets published, {self.rejected} rejected, {self.malformed} '
                f'malformed, {self.no_orientation} without orientation, {self.stale} stale')
        super().destroy_node()


def main(args: Optional[Sequence[str]] = None) -> int:
    """Run ``direction_sensor_node`` (``--help``; exit 0 on SIGINT, 2 on a bad parameter)."""
    return run_node('direction_sensor_node', 'Body directions of the lie_regulator_ros loop '
                    "from a vehicle estimator's attitude: y_i = R^T X_d y°_i.",
                    'direction_sensor', lambda context: DirectionSensorNode(context=context),
                    args)


if __name__ == '__main__':
    import sys
    sys.exit(main())
