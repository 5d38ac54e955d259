"""The loop's CDR writers and readers against rclpy's own (de)serialisation."""

import math
import struct

from geometry_msgs.msg import PoseStamped
from geometry_msgs.msg import QuaternionStamped
from geometry_msgs.msg import TwistStamped
from geometry_msgs.msg import Vector3Stamped
from geometry_msgs.msg import WrenchStamped
from hypothesis import given, settings
from hypothesis import strategies as st
from nav_msgs.msg import Odometry
import pytest
from rclpy.serialization import deserialize_message, serialize_message
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import Imu
from std_msgs.msg import Float64MultiArray
from std_msgs.msg import MultiArrayDimension

from lie_regulator_ros.nodes import cdr

FRAMES = st.text(st.characters(blacklist_categories=('Cs',), blacklist_characters='\x00'),
                 max_size=12)
SECS = st.integers(-2**31, 2**31 - 1)
NSECS = st.integers(0, 2**32 - 1)
FLOATS = st.floats(allow_nan=False, width=64)
VEC3 = st.tuples(FLOATS, FLOATS, FLOATS)


def _header(msg, frame, sec, nsec):
    msg.header.frame_id = frame
    msg.header.stamp.sec, msg.header.stamp.nanosec = sec, nsec
    return msg


def _set(target, names, values):
    for name, value in zip(names, values):
        setattr(target, name, value)


@settings(max_examples=200, deadline=None)
@given(frame=FRAMES, sec=SECS, nsec=NSECS, v=VEC3, q=st.tuples(FLOATS, FLOATS, FLOATS, FLOATS))
def test_writers_give_what_rclpy_deserialises(frame, sec, nsec, v, q):
    ref = _header(Vector3Stamped(), frame, sec, nsec)
    _set(ref.vector, 'xyz', v)
    data = cdr.vector3_writer(frame).encode(sec, nsec, v)
    assert deserialize_message(data, Vector3Stamped) == ref
    assert len(data) == len(serialize_message(ref))

    ref = _header(QuaternionStamped(), frame, sec, nsec)
    _set(ref.quaternion, 'xyzw', q)
    data = cdr.quaternion_writer(frame).encode(sec, nsec, q)
    assert deserialize_message(data, QuaternionStamped) == ref

    for msg_type, part in ((WrenchStamped, 'wrench.torque'), (TwistStamped, 'twist.angular')):
        ref = _header(msg_type(), frame, sec, nsec)
        outer, inner = part.split('.')
        _set(getattr(getattr(ref, outer), inner), 'xyz', v)
        data = cdr.command_writer(msg_type, frame).encode(sec, nsec, v)
        assert deserialize_message(data, msg_type) == ref

    ref = _header(Imu(), frame, sec, nsec)
    _set(ref.angular_velocity, 'xyz', v)
    ref.orientation_covariance[0] = -1.0
    ref.linear_acceleration_covariance[0] = -1.0
    for j in (0, 4, 8):
        ref.angular_velocity_covariance[j] = 0.25
    data = cdr.imu_rate_writer(frame, 0.25).encode(sec, nsec, v)
    assert deserialize_message(data, Imu) == ref
    assert len(data) == len(serialize_message(ref))

    # an estimator's Imu (imu/data): orientation with its covariance, and the rate
    q = (v[0], v[1], v[2], 0.5)
    _set(ref.orientation, 'xyzw', q)
    for j in (0, 4, 8):
        ref.orientation_covariance[j] = 1e-4
    data = cdr.imu_estimate_writer(frame, 1e-4, 0.25).encode(sec, nsec, q + tuple(v))
    assert deserialize_message(data, Imu) == ref
    assert cdr.READ_IMU_ESTIMATE(data)[2] == q + (1e-4,) + tuple(v)


@settings(max_examples=200, deadline=None)
@given(frame=FRAMES, sec=SECS, nsec=NSECS, v=VEC3, other=VEC3)
def test_readers_read_rclpy_serialised_messages(frame, sec, nsec, v, other):
    ns = sec * 1_000_000_000 + nsec
    msg = _header(Vector3Stamped(), frame, sec, nsec)
    _set(msg.vector, 'xyz', v)
    assert cdr.READ_VECTOR3(serialize_message(msg)) == (ns, frame, v)

    msg = _header(Imu(), frame, sec, nsec)
    _set(msg.angular_velocity, 'xyz', v)
    _set(msg.linear_acceleration, 'xyz', other)
    msg.orientation.w = 0.5
    assert cdr.READ_IMU_RATE(serialize_message(msg)) == (ns, frame, v)

    msg = _header(WrenchStamped(), frame, sec, nsec)
    _set(msg.wrench.torque, 'xyz', v)
    _set(msg.wrench.force, 'xyz', other)
    assert cdr.READ_TORQUE(serialize_message(msg)) == (ns, frame, v)

    msg = _header(TwistStamped(), frame, sec, nsec)
    _set(msg.twist.angular, 'xyz', v)
    _set(msg.twist.linear, 'xyz', other)
    assert cdr.READ_BODY_RATE(serialize_message(msg)) == (ns, frame, v)

    clock = Clock()
    clock.clock.sec, clock.clock.nanosec = sec, nsec
    assert cdr.read_clock(serialize_message(clock)) == ns
    assert deserialize_message(cdr.ClockWriter().encode(sec, nsec), Clock) == clock


def test_non_finite_values_pass_bit_exact():
    data = cdr.vector3_writer('base_link').encode(1, 2, (math.nan, math.inf, -0.0))
    _, _, (x, y, z) = cdr.READ_VECTOR3(data)
    assert math.isnan(x) and y == math.inf and math.copysign(1.0, z) < 0.0


@settings(max_examples=50, deadline=None)
@given(label=FRAMES, values=st.lists(FLOATS, min_size=0, max_size=20))
def test_array_writer(label, values):
    writer = cdr.ArrayWriter(label, len(values))
    ref = Float64MultiArray()
    ref.layout.dim = [MultiArrayDimension(label=label, size=len(values), stride=len(values))]
    ref.data = values
    assert deserialize_message(writer.encode(values), Float64MultiArray) == ref
    raw = struct.pack(f'<{len(values)}d', *values)
    assert deserialize_message(writer.encode_bytes(raw), Float64MultiArray) == ref
    with pytest.raises(ValueError, match='float64'):
        writer.encode_bytes(raw + b'\x00' * 8)


def test_big_endian_payload_is_read():
    frame = b'base_link\x00'
    body = struct.pack('>iII', 3, 4, len(frame)) + frame
    body += bytes(-len(body) % 8) + struct.pack('>3d', 0.5, -1.0, 2.0)
    expected = (3_000_000_004, 'base_link', (0.5, -1.0, 2.0))
    assert cdr.READ_VECTOR3(b'\x00\x00\x00\x00' + body) == expected


def test_truncated_payloads_raise_cdr_error_naming_the_type():
    data = cdr.imu_rate_writer('base_link', 0.0).encode(1, 2, (0.1, 0.2, 0.3))
    for n in range(len(data)):
        with pytest.raises(cdr.CdrError, match='sensor_msgs/Imu'):
            cdr.READ_IMU_RATE(data[:n])
    with pytest.raises(cdr.CdrError, match='rosgraph_msgs/Clock'):
        cdr.read_clock(b'\x00\x01\x00\x00\x01')


def test_bad_frame_id_raises():
    data = bytearray(cdr.vector3_writer('world').encode(1, 2, (1.0, 0.0, 0.0)))
    data[16 + 5] = 0x41                     # the NUL terminator of 'world'
    with pytest.raises(cdr.CdrError, match='NUL-terminated'):
        cdr.READ_VECTOR3(bytes(data))
    data = bytearray(cdr.vector3_writer('world').encode(1, 2, (1.0, 0.0, 0.0)))
    data[16] = 0xff
    with pytest.raises(cdr.CdrError, match='UTF-8'):
        cdr.READ_VECTOR3(bytes(data))


@settings(max_examples=300, deadline=None)
@given(data=st.binary(max_size=400))
def test_arbitrary_bytes_give_a_sample_or_cdr_error(data):
    for reader in (cdr.READ_VECTOR3, cdr.READ_IMU_RATE, cdr.READ_TORQUE, cdr.READ_BODY_RATE):
        try:
            stamp, frame, values = reader(data)
        except cdr.CdrError:
            continue
        assert isinstance(stamp, int) and isinstance(frame, str) and len(values) == 3
    for reader, n in ((cdr.READ_QUATERNION, 4), (cdr.READ_IMU_ESTIMATE, 8),
                      (cdr.READ_ODOMETRY, 7)):
        try:
            sample = reader(data)
        except cdr.CdrError:
            continue
        stamp, frame, values = sample[:3]
        assert isinstance(stamp, int) and isinstance(frame, str) and len(values) == n
        assert all(isinstance(v, float) for v in values)
        if reader is cdr.READ_ODOMETRY:
            assert len(sample) == 4 and isinstance(sample[3], str)
    try:
        assert isinstance(cdr.read_clock(data), int)
    except cdr.CdrError:
        pass


def test_command_writer_refuses_other_types():
    with pytest.raises(ValueError, match='WrenchStamped or TwistStamped'):
        cdr.command_writer(Vector3Stamped, 'base_link')


def test_nodes_drop_malformed_payloads_over_ros(ros_context, executor):
    """Garbage on the regulator's and the plant's raw inputs: counted, no callback error."""
    import time

    from rclpy.node import Node

    from lie_regulator_ros.nodes.plant_node import PlantNode
    from lie_regulator_ros.nodes.qos import lockstep_qos
    from lie_regulator_ros.nodes.regulator_node import RegulatorNode

    from .conftest import BACKSTEPPING

    args = ['--ros-args', '--params-file', str(BACKSTEPPING)]
    reg = RegulatorNode(context=ros_context, cli_args=args)
    plant = PlantNode(context=ros_context, cli_args=args, autostart=False)
    source = Node('garbage', context=ros_context)
    pubs = [source.create_publisher(Imu, 'imu', lockstep_qos()),
            source.create_publisher(Vector3Stamped, 'measurements/direction_0', lockstep_qos()),
            source.create_publisher(WrenchStamped, 'command/torque', lockstep_qos()),
            source.create_publisher(Vector3Stamped, 'reference/direction_1', lockstep_qos())]
    for node in (reg, plant, source):
        executor.add_node(node)
    try:
        deadline = time.monotonic() + 10.0
        while time.monotonic() < deadline and any(p.get_subscription_count() == 0
                                                  for p in pubs):
            executor.spin_once(timeout_sec=0.05)
        for payload in (b'', b'\x00\x01\x00\x00', b'\x00\x01\x00\x00' + bytes(12),
                        b'\x00\x01\x00\x00\xff\xff\xff\xff' * 4):
            for pub in pubs:
                pub.publish(payload)
        deadline = time.monotonic() + 10.0
        while time.monotonic() < deadline and (reg.gate.counts['malformed'] < 8
                                               or plant.malformed < 8):
            executor.spin_once(timeout_sec=0.05)
        assert reg.gate.counts['malformed'] == 8 and plant.malformed == 8
        assert reg.callback_errors == 0 and reg.steps_done == 0
        assert 'sensor_msgs/Imu' in reg.gate.last_rejection or \
            'geometry_msgs/Vector3Stamped' in reg.gate.last_rejection
    finally:
        for node in (source, plant, reg):
            node.destroy_node()


@settings(max_examples=100, deadline=None)
@given(frame=FRAMES, sec=SECS, nsec=NSECS,
       statuses=st.lists(st.tuples(st.sampled_from([0, 1, 2, 3]), FRAMES, FRAMES, FRAMES,
                                   st.lists(st.tuples(FRAMES, FRAMES), max_size=4)),
                         max_size=4))
def test_diagnostic_array_encoding(frame, sec, nsec, statuses):
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue

    msg = _header(DiagnosticArray(), frame, sec, nsec)
    msg.status = [DiagnosticStatus(level=bytes([level]), name=name, message=text,
                                   hardware_id=hw,
                                   values=[KeyValue(key=k, value=v) for k, v in pairs])
                  for level, name, text, hw, pairs in statuses]
    data = cdr.encode_diagnostic_array(msg)
    assert deserialize_message(data, DiagnosticArray) == msg
    assert len(data) == len(serialize_message(msg))
    assert data == cdr.encode_diagnostic_array(deserialize_message(data, DiagnosticArray))


# ------------------------------------------------------- a vehicle estimator's attitude
def _big_endian(data, n_strings, n_doubles):
    """Return a plain CDR little-endian payload (strings, then doubles) as big-endian."""
    out = bytearray(data)
    out[:4] = bytes(4)
    struct.pack_into('>iI', out, 4, *struct.unpack_from('<iI', data, 4))
    at = 12
    for _ in range(n_strings):
        at += -(at - 4) % 4
        (length,) = struct.unpack_from('<I', data, at)
        struct.pack_into('>I', out, at, length)
        at += 4 + length
    at += -(at - 4) % 8
    assert at + 8 * n_doubles == len(data)
    struct.pack_into(f'>{n_doubles}d', out, at, *struct.unpack_from(f'<{n_doubles}d', data, at))
    return bytes(out)


def _other_encapsulation(data):
    """Return the payload as PL_CDR_LE (00 03): not plain CDR, so read through rclpy."""
    return b'\x00\x03' + data[2:]


def _all_paths(reader, msg_type, msg, n_strings, n_doubles, expected):
    """Check the reader gives `expected` from rclpy's bytes, big-endian and the fallback."""
    data = serialize_message(msg)
    assert reader(data) == expected
    big = _big_endian(data, n_strings, n_doubles)
    assert deserialize_message(big, msg_type) == msg        # the conversion is right
    assert reader(big) == expected
    assert reader(_other_encapsulation(data)) == expected


QUAT = st.tuples(FLOATS, FLOATS, FLOATS, FLOATS)


@settings(max_examples=200, deadline=None)
@given(frame=FRAMES, child=FRAMES, sec=SECS, nsec=NSECS, q=QUAT, cov=FLOATS, v=VEC3,
       other=VEC3)
def test_estimator_readers_read_rclpy_serialised_messages(frame, child, sec, nsec, q, cov, v,
                                                          other):
    ns = sec * 1_000_000_000 + nsec
    msg = _header(Imu(), frame, sec, nsec)
    _set(msg.orientation, 'xyzw', q)
    msg.orientation_covariance[0] = cov
    msg.orientation_covariance[1] = other[0]              # neighbours must not leak in
    msg.angular_velocity_covariance[0] = other[1]
    _set(msg.angular_velocity, 'xyz', v)
    _set(msg.linear_acceleration, 'xyz', other)
    _all_paths(cdr.READ_IMU_ESTIMATE, Imu, msg, 1, cdr.IMU_DOUBLES,
               (ns, frame, (*q, cov, *v)))

    msg = _header(QuaternionStamped(), frame, sec, nsec)
    _set(msg.quaternion, 'xyzw', q)
    _all_paths(cdr.READ_QUATERNION, QuaternionStamped, msg, 1, 4, (ns, frame, q))

    msg = _header(Odometry(), frame, sec, nsec)
    msg.child_frame_id = child
    _set(msg.pose.pose.orientation, 'xyzw', q)
    _set(msg.pose.pose.position, 'xyz', other)
    _set(msg.twist.twist.angular, 'xyz', v)
    _set(msg.twist.twist.linear, 'xyz', other)
    msg.pose.covariance[35] = cov
    msg.twist.covariance[0] = other[2]
    _all_paths(cdr.READ_ODOMETRY, Odometry, msg, 2, cdr.ODOMETRY_DOUBLES,
               (ns, frame, (*q, *v), child))


@settings(max_examples=100, deadline=None)
@given(frame=FRAMES, sec=SECS, nsec=NSECS, q=QUAT, v=VEC3)
def test_estimator_readers_read_the_writers(frame, sec, nsec, q, v):
    ns = sec * 1_000_000_000 + nsec
    assert cdr.READ_QUATERNION(cdr.quaternion_writer(frame).encode(sec, nsec, q)) == \
        (ns, frame, q)
    # The plant's Imu: no orientation (covariance[0] = -1), orientation the default.
    data = cdr.imu_rate_writer(frame, 0.5).encode(sec, nsec, v)
    assert cdr.READ_IMU_ESTIMATE(data) == (ns, frame, (0.0, 0.0, 0.0, 1.0, -1.0, *v))


def _padding(frame):
    """Return the byte range of the alignment padding between frame_id and the doubles."""
    end = 16 + len(frame.encode('utf-8')) + 1
    return end, end + (-(end - 4) % 8)


@settings(max_examples=200, deadline=None)
@given(frame=FRAMES, sec=SECS, nsec=NSECS, q=QUAT)
def test_pose_writer_gives_rclpy_bytes(frame, sec, nsec, q):
    """
    Check a pose of this orientation at the origin gives rclpy's bytes.

    rclpy's serialize_message leaves the alignment padding uninitialised (garbage seen in
    practice), so those bytes are compared with zero instead of with rclpy's.
    """
    ref = _header(PoseStamped(), frame, sec, nsec)
    _set(ref.pose.orientation, 'xyzw', q)
    data = cdr.pose_writer(frame).encode(sec, nsec, q)
    expected = serialize_message(ref)
    start, stop = _padding(frame)
    assert len(data) == len(expected)
    assert data[:start] == expected[:start] and data[stop:] == expected[stop:]
    assert not any(data[start:stop])
    assert deserialize_message(data, PoseStamped) == ref
    assert deserialize_message(_big_endian(data, 1, cdr.POSE_DOUBLES), PoseStamped) == ref


def test_malformed_odometry_raises_cdr_error_naming_the_type_and_field():
    msg = _header(Odometry(), 'odom', 1, 2)
    msg.child_frame_id = 'base_link'
    data = serialize_message(msg)
    for n in range(len(data)):
        with pytest.raises(cdr.CdrError, match='nav_msgs/Odometry'):
            cdr.READ_ODOMETRY(data[:n])
    child_at = _padding('odom')[0] + 3                 # 'odom\0', pad to 4, length field
    assert struct.unpack_from('<I', data, child_at)[0] == len('base_link') + 1
    bad = bytearray(data)
    bad[child_at + 4 + len('base_link')] = 0x41        # the NUL of child_frame_id
    with pytest.raises(cdr.CdrError, match='child_frame_id is not a NUL-terminated'):
        cdr.READ_ODOMETRY(bytes(bad))
    bad = bytearray(data)
    bad[child_at + 4] = 0xff
    with pytest.raises(cdr.CdrError, match='child_frame_id is not UTF-8'):
        cdr.READ_ODOMETRY(bytes(bad))
    bad = bytearray(data)
    struct.pack_into('<I', bad, child_at, 10_000)
    with pytest.raises(cdr.CdrError, match='Odometry: child_frame_id .*length field 10000'):
        cdr.READ_ODOMETRY(bytes(bad))
    with pytest.raises(cdr.CdrError, match='nav_msgs/Odometry: not deserialisable'):
        cdr.READ_ODOMETRY(_other_encapsulation(data[:40]))
    imu = serialize_message(Imu())
    for n in range(len(imu)):
        with pytest.raises(cdr.CdrError, match='sensor_msgs/Imu'):
            cdr.READ_IMU_ESTIMATE(imu[:n])


def test_field_reader_refuses_unordered_fields():
    with pytest.raises(ValueError, match='increasing indices'):
        cdr.FieldReader(Imu, cdr.IMU_DOUBLES, [(3, 'orientation.w'), (0, 'orientation.x')])
    with pytest.raises(ValueError, match='increasing indices'):
        cdr.FieldReader(Imu, cdr.IMU_DOUBLES, [(cdr.IMU_DOUBLES, 'orientation.x')])
