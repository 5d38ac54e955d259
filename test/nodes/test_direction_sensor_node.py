"""
direction_sensor_node: y_i = R^T d_i from a vehicle estimator's attitude.

ROS-free: the lockstep stamp pairing, the real-time newest-direction selection, the
quaternion check and the ``direction_sensor`` params-file section.  In process over ROS
(the executor fixture): the published directions equal R^T d to 1e-12 with the estimator's
stamp, for an Imu (in both arrival orders), a QuaternionStamped and an Odometry attitude;
an Imu without orientation gives nothing; a non-unit, NaN or malformed attitude is
rejected, named and counted, and the node goes on; the seeded noise is reproducible; in
real time the newest direction is used within max_age only.
"""

import math
import time

from geometry_msgs.msg import QuaternionStamped
from geometry_msgs.msg import Vector3Stamped
from nav_msgs.msg import Odometry
import numpy as np
import pytest
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import qos_profile_sensor_data
from scipy.spatial.transform import Rotation
from sensor_msgs.msg import Imu
import yaml

from lie_regulator_ros import config
from lie_regulator_ros.nodes.direction_sensor_node import attitude_matrix
from lie_regulator_ros.nodes.direction_sensor_node import DirectionSensorNode
from lie_regulator_ros.nodes.direction_sensor_node import LatestDirections
from lie_regulator_ros.nodes.direction_sensor_node import main
from lie_regulator_ros.nodes.direction_sensor_node import StampPairing
from lie_regulator_ros.nodes.messages import direction_topic
from lie_regulator_ros.nodes.parameters import NodeConfigError
from lie_regulator_ros.nodes.qos import lockstep_qos
from lie_regulator_ros.nodes.timing import ns_to_stamp

from .conftest import BACKSTEPPING

ARGS = ['--ros-args', '--params-file', str(BACKSTEPPING)]
Y_RING = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])     # the scenario's y°_i
T0 = 1_000_000_000                                          # start_time 1 s, in ns
DT = 10_000_000                                             # control_period 0.01 s


# ------------------------------------------------------------------------------ no ROS
def test_pairing_completes_a_stamp_in_either_arrival_order():
    pairing = StampPairing(2)
    assert pairing.add_direction(0, T0, 'd0') is None
    assert pairing.add_direction(1, T0, 'd1') is None
    assert pairing.add_attitude(T0, 'R') == (T0, 'R', ['d0', 'd1'])      # attitude last
    assert pairing.add_attitude(T0 + DT, 'R1') is None
    assert pairing.add_direction(1, T0 + DT, 'e1') is None
    assert pairing.add_direction(0, T0 + DT, 'e0') == (T0 + DT, 'R1', ['e0', 'e1'])
    assert pairing.waiting == (0, 0) and pairing.last_stamp == T0 + DT
    assert pairing.dropped == 0 and pairing.late == 0
    # A sample at or before the last completed stamp is late, never completes anything.
    assert pairing.add_attitude(T0 + DT, 'again') is None
    assert pairing.add_direction(0, T0, 'old') is None
    assert pairing.late == 2 and pairing.waiting == (0, 0)


def test_pairing_never_mixes_stamps_and_stays_bounded():
    pairing = StampPairing(2, capacity=3)
    assert pairing.add_attitude(T0 + 2 * DT, 'R2') is None
    assert pairing.add_direction(0, T0 + DT, 'a') is None     # another stamp: no match
    assert pairing.add_direction(1, T0 + 2 * DT, 'b') is None
    assert pairing.waiting == (1, 2)
    for k in range(3, 8):
        pairing.add_attitude(T0 + k * DT, f'R{k}')
    assert pairing.waiting == (3, 2) and pairing.dropped == 3    # R2, R3, R4 dropped
    # Completing stamp 5 drops the older direction sets still waiting (1 and 2).
    pairing.add_direction(0, T0 + 5 * DT, 'c0')
    assert pairing.add_direction(1, T0 + 5 * DT, 'c1') == (T0 + 5 * DT, 'R5', ['c0', 'c1'])
    assert pairing.waiting == (2, 0) and pairing.dropped == 5
    with pytest.raises(IndexError, match='direction 2'):
        pairing.add_direction(2, T0, 'x')


def test_latest_directions_within_max_age():
    latest = LatestDirections(2, max_age_ns=50_000_000)
    assert latest.select(T0) == (None, 'reference/direction_0: none received yet')
    latest.add(0, T0, 'a0')
    assert latest.select(T0)[1] == 'reference/direction_1: none received yet'
    latest.add(1, T0, 'a1')
    latest.add(0, T0 + 50 * DT, 'future')           # wrongly stamped: replaced by the next
    latest.add(0, T0 + DT, 'b0')
    assert latest.select(T0 + 3 * DT) == (['b0', 'a1'], '')
    assert latest.select(T0 + 5 * DT) == (['b0', 'a1'], '')              # exactly max_age
    directions, why = latest.select(T0 + 6 * DT)
    assert directions is None
    assert why == 'reference/direction_1: stamped 0.06 s before the attitude, max_age 0.05 s'
    directions, why = latest.select(T0 - 5 * DT)
    assert directions is None and 'direction_0: stamped 0.06 s after' in why


def test_attitude_matrix_checks_the_quaternion():
    q = Rotation.from_rotvec([0.3, -0.2, 1.1]).as_quat()              # (x, y, z, w)
    R = Rotation.from_quat(q).as_matrix()
    np.testing.assert_allclose(attitude_matrix(tuple(q), 'imu.orientation'), R, atol=1e-15)
    np.testing.assert_allclose(attitude_matrix(tuple(1.049 * q), 'x'), R, atol=1e-15)
    np.testing.assert_allclose(attitude_matrix(tuple(0.951 * q), 'x'), R, atol=1e-15)
    for bad, match in (((0.0, 0.0, 0.0, 0.5), r'imu\.orientation: norm 0\.5, not a unit'),
                       (tuple(1.06 * q), 'norm 1.06'),
                       ((0.0, 0.0, 0.0, 0.0), 'norm 0,'),
                       ((math.nan, 0.0, 0.0, 1.0), r'imu\.orientation: not finite'),
                       ((0.0, math.inf, 0.0, 1.0), 'not finite')):
        with pytest.raises(ValueError, match=match):
            attitude_matrix(bad, 'imu.orientation')


def test_params_file_section_is_accepted(tmp_path):
    raw = yaml.safe_load(BACKSTEPPING.read_text())
    raw['/**/direction_sensor'] = {'ros__parameters': {
        'attitude_topic_type': 'odometry', 'direction_noise_std': 0.01, 'noise_seed': 3,
        'body_frame': 'fmu_body', 'max_age': 0.02}}
    path = tmp_path / 'vehicle.yaml'
    path.write_text(yaml.safe_dump(raw))
    values = config.section_values(config.load_params_file(path), 'direction_sensor')
    assert values['attitude_topic_type'] == 'odometry' and values['max_age'] == 0.02
    assert values['body_frame'] == 'fmu_body' and values['noise_seed'] == 3
    assert values['reference_directions'] == Y_RING.ravel().tolist()      # from '/**'
    assert config.load_scenario(path).values['direction_sensor']['noise_seed'] == 3
    defaults = config.section_values(config.load_params_file(BACKSTEPPING), 'direction_sensor')
    assert (defaults['attitude_topic_type'], defaults['direction_noise_std'],
            defaults['noise_seed'], defaults['body_frame'], defaults['max_age']) == \
        ('imu', 0.0, 0, 'base_link', 0.05)
    raw['/**/direction_sensor']['ros__parameters']['max_age'] = 0.0
    path.write_text(yaml.safe_dump(raw))
    with pytest.raises(ValueError, match=r'direction_sensor\.max_age: must be > 0'):
        config.load_scenario(path)


def test_help_lists_the_parameters_without_ros(capsys):
    with pytest.raises(SystemExit) as exit_info:
        main(['--help'])
    assert exit_info.value.code == 0
    out = capsys.readouterr().out
    for name in ('attitude_topic_type', 'direction_noise_std', 'noise_seed', 'body_frame',
                 'max_age', 'reference_directions'):
        assert name in out, name


def test_bad_parameters_are_refused_naming_them(ros_context):
    for name, value, match in (
            ('attitude_topic_type', 'gps', r'direction_sensor\.attitude_topic_type: must be '
                                           'one of imu, quaternion, odometry'),
            ('direction_noise_std', -1.0, r'direction_sensor\.direction_noise_std: must be'),
            ('group', 'SE2', r'direction_sensor\.group: .*SO3')):
        with pytest.raises(NodeConfigError, match=match):
            DirectionSensorNode(context=ros_context, cli_args=ARGS,
                                parameter_overrides=[Parameter(name, value=value)])


# --------------------------------------------------------------------------------- ROS
def _rotation(seed):
    rot = Rotation.random(random_state=seed)
    return rot.as_quat(), rot.as_matrix()          # (x, y, z, w), R


def _reference(seed):
    """Return the inertial directions d_i = X_d y°_i for a random X_d."""
    return Y_RING @ Rotation.random(random_state=100 + seed).as_matrix().T


def _attitude_message(kind, stamp_ns, q, frame='base_link', covariance0=0.0,
                      child='base_link'):
    if kind == 'imu':
        msg = Imu()
        msg.orientation.x, msg.orientation.y, msg.orientation.z, msg.orientation.w = q
        msg.orientation_covariance[0] = covariance0
        msg.angular_velocity.x = 0.25
    elif kind == 'quaternion':
        msg = QuaternionStamped()
        msg.quaternion.x, msg.quaternion.y, msg.quaternion.z, msg.quaternion.w = q
        frame = 'world'
    else:
        msg = Odometry()
        orientation = msg.pose.pose.orientation
        orientation.x, orientation.y, orientation.z, orientation.w = q
        msg.pose.pose.position.x = 5.0
        msg.twist.twist.angular.z = 0.5
        msg.child_frame_id = child
        frame = 'odom'
    msg.header.stamp = ns_to_stamp(stamp_ns)
    msg.header.frame_id = frame
    return msg


def _direction_message(stamp_ns, d, frame='world'):
    msg = Vector3Stamped()
    msg.header.stamp = ns_to_stamp(stamp_ns)
    msg.header.frame_id = frame
    msg.vector.x, msg.vector.y, msg.vector.z = (float(c) for c in d)
    return msg


class Rig:
    """A direction sensor node and a peer node: publishes its inputs, collects its output."""

    TOPICS = {'imu': ('imu', Imu), 'quaternion': ('attitude', QuaternionStamped),
              'odometry': ('odom', Odometry)}

    def __init__(self, ros_context, executor, kind='imu', overrides=(), qos=None):
        """Start the sensor (attitude_topic_type `kind`) and its peer on `executor`."""
        over = [Parameter('attitude_topic_type', value=kind), *overrides]
        self.kind = kind
        self.executor = executor
        self.sensor = DirectionSensorNode(context=ros_context, cli_args=ARGS,
                                          parameter_overrides=over)
        self.peer = Node('direction_sensor_peer', context=ros_context)
        qos = qos or lockstep_qos()
        topic, msg_type = self.TOPICS[kind]
        self.pub_attitude = self.peer.create_publisher(msg_type, topic, qos)
        self.pub_dirs = [self.peer.create_publisher(Vector3Stamped,
                                                    direction_topic('reference', i), qos)
                         for i in range(2)]
        self.got: dict[int, dict[int, Vector3Stamped]] = {}
        self.subs = [self.peer.create_subscription(
            Vector3Stamped, direction_topic('measurements', i),
            lambda msg, i=i: self._on_measurement(i, msg), qos) for i in range(2)]
        self.closed = False
        executor.add_node(self.sensor)
        executor.add_node(self.peer)
        assert self.wait(lambda: all(p.get_subscription_count() for p in
                                     self.pub_dirs + [self.pub_attitude])
                         and all(s.get_publisher_count() for s in self.subs)), 'not matched'

    def _on_measurement(self, i, msg):
        stamp = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
        self.got.setdefault(stamp, {})[i] = msg

    def wait(self, done, timeout=10.0):
        """Spin until done() (or `timeout` s, the test then fails on what it waited for)."""
        deadline = time.monotonic() + timeout
        while not done() and time.monotonic() < deadline:
            self.executor.spin_once(timeout_sec=0.02)
        return done()

    def directions(self, stamp_ns, d, wait=True):
        """Publish the reference directions d (nu, 3) stamped stamp_ns."""
        before = self.sensor.directions_received
        for pub, row in zip(self.pub_dirs, d):
            pub.publish(_direction_message(stamp_ns, row))
        if wait:
            assert self.wait(lambda: self.sensor.directions_received == before + len(d))

    def attitude(self, msg, wait=True):
        """Publish an attitude message; wait until the sensor has read it."""
        before = self.sensor.received
        self.pub_attitude.publish(msg)
        if wait:
            assert self.wait(lambda: self.sensor.received == before + 1)

    def measured(self, stamp_ns):
        """Wait for both directions stamped stamp_ns; return them as a (2, 3) array."""
        assert self.wait(lambda: len(self.got.get(stamp_ns, {})) == 2), sorted(self.got)
        msgs = self.got[stamp_ns]
        assert all(m.header.frame_id == self.sensor.body_frame for m in msgs.values())
        return np.array([[msgs[i].vector.x, msgs[i].vector.y, msgs[i].vector.z]
                         for i in range(2)])

    def close(self):
        """Destroy both nodes (once)."""
        if self.closed:
            return
        self.closed = True
        for node in (self.peer, self.sensor):
            self.executor.remove_node(node)
            node.destroy_node()


@pytest.fixture
def rigs(ros_context, executor):
    """Yield a factory of Rigs; destroy them after the test."""
    made = []

    def make(kind='imu', overrides=(), qos=None):
        made.append(Rig(ros_context, executor, kind, overrides, qos))
        return made[-1]

    yield make
    for rig in made:
        rig.close()


def _body(R, d):
    """Return R^T d_i per row."""
    return (R.T @ d.T).T


def test_imu_orientation_gives_body_directions_with_the_estimator_stamp(rigs):
    rig = rigs('imu')
    q, R = _rotation(1)
    d = _reference(1)
    t1 = T0 + 3 * DT
    rig.directions(t1, d)                                # directions first
    assert rig.sensor.pairing.waiting == (0, 1) and not rig.got
    rig.attitude(_attitude_message('imu', t1, q))
    np.testing.assert_allclose(rig.measured(t1), _body(R, d), rtol=0, atol=1e-12)
    q2, R2 = _rotation(2)
    d2 = _reference(2)
    t2 = t1 + DT
    rig.attitude(_attitude_message('imu', t2, q2))       # attitude first
    assert rig.sensor.pairing.waiting == (1, 0) and t2 not in rig.got
    rig.directions(t2, d2)
    np.testing.assert_allclose(rig.measured(t2), _body(R2, d2), rtol=0, atol=1e-12)
    assert sorted(rig.got) == [t1, t2]
    sensor = rig.sensor
    assert (sensor.published, sensor.rejected, sensor.malformed, sensor.callback_errors) == \
        (2, 0, 0, 0)
    # The plant's watchdog re-publishing its step: the cached directions again.
    rig.got.clear()
    rig.attitude(_attitude_message('imu', t2, q2))
    np.testing.assert_allclose(rig.measured(t2), _body(R2, d2), rtol=0, atol=1e-12)
    assert sensor.republished == 1 and sensor.published == 2


def test_imu_without_orientation_gives_nothing(rigs):
    rig = rigs('imu')
    q, R = _rotation(3)
    d = _reference(3)
    t1, t2 = T0, T0 + DT
    rig.directions(t1, d)
    rig.attitude(_attitude_message('imu', t1, q, covariance0=-1.0))
    assert rig.sensor.no_orientation == 1
    rig.directions(t2, d)
    rig.attitude(_attitude_message('imu', t2, q))
    np.testing.assert_allclose(rig.measured(t2), _body(R, d), rtol=0, atol=1e-12)
    # Same publishers, reliable, in order: anything for t1 would have arrived before t2.
    assert sorted(rig.got) == [t2]
    assert rig.sensor.published == 1 and rig.sensor.pairing.dropped == 1   # t1's directions


def test_bad_attitudes_are_rejected_named_and_counted(rigs):
    rig = rigs('imu')
    q, R = _rotation(4)
    d = _reference(4)
    sensor = rig.sensor
    for k, (bad, why) in enumerate([((0.0, 0.0, 0.0, 0.5), 'norm 0.5, not a unit'),
                                    ((math.nan, 0.0, 0.0, 1.0), 'not finite'),
                                    ((0.0, 0.0, 0.0, 0.0), 'norm 0, not a unit')]):
        rig.directions(T0 + k * DT, d)
        rig.attitude(_attitude_message('imu', T0 + k * DT, bad))
        assert sensor.rejected == k + 1, sensor.last_rejection
        assert sensor.last_rejection.startswith(f'imu.orientation: {why}'), \
            sensor.last_rejection
    rig.attitude(_attitude_message('imu', T0 + 5 * DT, q, frame='imu_link'))
    assert sensor.rejected == 4 and "imu: header.frame_id 'imu_link'" in sensor.last_rejection
    before = sensor.rejected
    rig.pub_dirs[0].publish(_direction_message(T0 + 5 * DT, d[0], frame='map'))
    assert rig.wait(lambda: sensor.rejected == before + 1)
    assert "reference/direction_0: header.frame_id 'map'" in sensor.last_rejection
    rig.pub_attitude.publish(b'\x00\x01\x00\x00' + bytes(12))       # truncated Imu
    assert rig.wait(lambda: sensor.malformed == 1)
    assert 'sensor_msgs/Imu' in sensor.last_rejection
    # The node goes on: 4 % off unit norm is accepted (normalised).
    t = T0 + 6 * DT
    rig.directions(t, d)
    rig.attitude(_attitude_message('imu', t, tuple(1.04 * q)))
    np.testing.assert_allclose(rig.measured(t), _body(R, d), rtol=0, atol=1e-12)
    assert sorted(rig.got) == [t] and sensor.callback_errors == 0


@pytest.mark.parametrize('kind', ['quaternion', 'odometry'])
def test_quaternion_and_odometry_attitudes(rigs, kind):
    rig = rigs(kind)
    assert rig.sensor.attitude_topic == {'quaternion': 'attitude', 'odometry': 'odom'}[kind]
    q, R = _rotation(5)
    d = _reference(5)
    t = T0 + 7 * DT
    rig.directions(t, d)
    rig.attitude(_attitude_message(kind, t, q))
    np.testing.assert_allclose(rig.measured(t), _body(R, d), rtol=0, atol=1e-12)
    if kind == 'odometry':
        rig.directions(t + DT, d)
        rig.attitude(_attitude_message(kind, t + DT, q, child='base_footprint'))
        assert rig.sensor.rejected == 1
        assert rig.sensor.last_rejection == ("odom: child_frame_id 'base_footprint', expected "
                                             "'base_link' (body_frame)")
    rig.attitude(_attitude_message(kind, t + 2 * DT, (0.0, 0.0, 2.0, 0.0)))
    assert rig.sensor.last_rejection.startswith(
        {'quaternion': 'attitude.quaternion: norm 2',
         'odometry': 'odom.pose.pose.orientation: norm 2'}[kind])
    assert sorted(rig.got) == [t] and rig.sensor.callback_errors == 0


def _noisy_run(rigs, seed):
    rig = rigs('imu', [Parameter('direction_noise_std', value=0.01),
                       Parameter('noise_seed', value=seed),
                       Parameter('body_frame', value='fmu_body')])
    out = []
    for k in range(3):
        q, R = _rotation(10 + k)
        d = _reference(10 + k)
        rig.directions(T0 + k * DT, d)
        rig.attitude(_attitude_message('imu', T0 + k * DT, q, frame='fmu_body'))
        out.append(rig.measured(T0 + k * DT) - _body(R, d))
    rig.close()
    return np.array(out)


def test_seeded_noise_is_reproducible(rigs):
    first, again, other = _noisy_run(rigs, 7), _noisy_run(rigs, 7), _noisy_run(rigs, 8)
    np.testing.assert_array_equal(first, again)
    assert np.all(first != 0.0) and np.all(np.abs(first) < 0.1)
    assert np.all(first != other)
    # The noise is the generator's draw for the seed, one (nu, 3) block per sample.
    rng = np.random.default_rng(7)
    expected = np.array([rng.normal(0.0, 0.01, size=(2, 3)) for _ in range(3)])
    np.testing.assert_allclose(first, expected, rtol=0, atol=1e-12)


def test_realtime_uses_the_newest_direction_within_max_age(rigs):
    rig = rigs('quaternion', [Parameter('timing', value='realtime')],
               qos=qos_profile_sensor_data)
    sensor = rig.sensor
    q, R = _rotation(6)
    wrong, new = _reference(6), _reference(7)
    t = T0 + 50 * DT
    rig.directions(t + 30 * DT, wrong)          # wrongly stamped: the next one replaces it
    rig.directions(t - DT, new)
    rig.attitude(_attitude_message('quaternion', t, q))
    np.testing.assert_allclose(rig.measured(t), _body(R, new), rtol=0, atol=1e-12)
    rig.attitude(_attitude_message('quaternion', t + 5 * DT, q))    # directions 0.06 s old
    assert sensor.stale == 1
    rig.attitude(_attitude_message('quaternion', t + 4 * DT, q))    # 0.05 s: still fresh
    np.testing.assert_allclose(rig.measured(t + 4 * DT), _body(R, new), rtol=0, atol=1e-12)
    rig.directions(t + 30 * DT, wrong)
    rig.attitude(_attitude_message('quaternion', t + 6 * DT, q))    # 0.24 s in its future
    assert sensor.stale == 2
    assert sorted(rig.got) == [t, t + 4 * DT] and sensor.published == 2
