"""
CDR (de)serialisation of the loop's per-step messages, straight to and from floats.

The loop nodes publish serialised messages (``Publisher.publish(bytes)``) and take them with
raw subscriptions: rclpy's conversion between a Python message object and the rmw's C
message costs more than the loop's own computation; :mod:`struct` does the same job for a
fraction of it (the ping-pong floors of bench/results/RESULTS.md compare both).

The wire format is the one rmw_fastrtps and rmw_cyclonedds use for ROS 2 messages: a
4-byte encapsulation header (``00 01 00 00``, plain CDR little-endian; ``00 00`` is
big-endian) then the fields in order, each aligned to its size relative to the end of the
encapsulation header (float64 to 8).  Strings are a uint32 length including the
terminating NUL, then the bytes and the NUL.  The messages handled here are a
std_msgs/Header (int32 sec, uint32 nanosec, string frame_id) followed by float64 fields
only (Vector3Stamped, QuaternionStamped, PoseStamped, WrenchStamped, TwistStamped, Imu),
nav_msgs/Odometry (a second string, child_frame_id, between the header and its 85
float64 fields), a rosgraph_msgs/Clock, and a std_msgs/Float64MultiArray with one
dimension.

Writers build a template once (padding is zero, so equal values give equal bytes) and
write the stamp and the changing values into it.  Readers check the lengths and the string
and raise :class:`CdrError` naming the type and what is wrong; a payload that is neither
plain CDR little- nor big-endian is handed to rclpy's ``deserialize_message`` (whatever the
rmw accepts).  test/nodes/test_cdr.py compares both directions with rclpy's serialisation.
"""

import struct
from typing import Any, Optional, Sequence

from geometry_msgs.msg import QuaternionStamped
from geometry_msgs.msg import TwistStamped
from geometry_msgs.msg import Vector3Stamped
from geometry_msgs.msg import WrenchStamped
from nav_msgs.msg import Odometry
from rclpy.serialization import deserialize_message
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import Imu

ENCAPSULATION_LE = b'\x00\x01\x00\x00'
_NS = 1_000_000_000
#: Doubles after the header: offsets (in float64 fields) of the parts the nodes use.
IMU_DOUBLES = 37            # orientation 4, covariance 9, angular_velocity 3, covariance 9,
IMU_ANGULAR_VELOCITY = 13   # linear_acceleration 3, covariance 9
IMU_ORIENTATION_COVARIANCE = 4
IMU_ANGULAR_VELOCITY_COVARIANCE = 16
IMU_LINEAR_ACCELERATION_COVARIANCE = 28
#: nav_msgs/Odometry after header and child_frame_id: pose (position 3, orientation 4,
#: covariance 36) then twist (linear 3, angular 3, covariance 36).
ODOMETRY_DOUBLES = 85
ODOMETRY_ORIENTATION = 3
ODOMETRY_ANGULAR_VELOCITY = 46
#: geometry_msgs/PoseStamped after the header: position 3, orientation 4.
POSE_DOUBLES = 7
POSE_ORIENTATION = 3
_STAMP_LE = struct.Struct('<iI')
_STAMP_BE = struct.Struct('>iI')
_HEADER = {'<': struct.Struct('<iII'), '>': struct.Struct('>iII')}
_UINT32 = {'<': struct.Struct('<I'), '>': struct.Struct('>I')}


class CdrError(ValueError):
    """A serialised message is malformed; the text names the type and the fault."""


def split_stamp(stamp_ns: int) -> tuple[int, int]:
    """Return (sec, nanosec) of integer nanoseconds (builtin_interfaces/Time fields)."""
    return divmod(stamp_ns, _NS)


# ----------------------------------------------------------------------------- writing
class _Template:
    """A CDR little-endian payload under construction: fields appended with alignment."""

    def __init__(self) -> None:
        self.buf = bytearray(ENCAPSULATION_LE)

    def _align(self, size: int) -> None:
        self.buf += bytes(-(len(self.buf) - 4) % size)

    def uint32(self, value: int) -> int:
        self._align(4)
        at = len(self.buf)
        self.buf += struct.pack('<I', value)
        return at

    def uint8(self, value: int) -> None:
        self.buf.append(value)

    def int32(self, value: int) -> None:
        self._align(4)
        self.buf += struct.pack('<i', value)

    def string(self, text: str) -> None:
        data = text.encode('utf-8')
        self.uint32(len(data) + 1)
        self.buf += data + b'\x00'

    def float64s(self, values: Sequence[float]) -> int:
        self._align(8)
        at = len(self.buf)
        self.buf += struct.pack(f'<{len(values)}d', *values)
        return at


class StampedWriter:
    """
    Serialise a Header-stamped message of float64 fields (e.g. geometry_msgs/Vector3Stamped).

    n_doubles: the float64 fields after the header, in declaration order (Vector3Stamped 3,
    QuaternionStamped 4, WrenchStamped/TwistStamped 6, Imu 37); fixed: {index: value} of
    constant fields (e.g. Imu covariances); the `count` fields from `first` change per
    message.
    """

    def __init__(self, frame_id: str, n_doubles: int, first: int = 0, count: int = 3,
                 fixed: Optional[dict[int, float]] = None) -> None:
        """Build the template (frame_id and the fixed values written once)."""
        if not 0 <= first <= first + count <= n_doubles:
            raise ValueError(f'fields {first}..{first + count} outside 0..{n_doubles}')
        values = [0.0] * n_doubles
        for index, value in (fixed or {}).items():
            values[index] = float(value)
        t = _Template()
        t.uint32(0)                      # stamp.sec (int32, written per message)
        t.uint32(0)                      # stamp.nanosec
        t.string(frame_id)
        doubles_at = t.float64s(values)
        self._buf = t.buf
        self._values = struct.Struct(f'<{count}d')
        self._values_at = doubles_at + 8 * first

    def encode(self, sec: int, nanosec: int, values: Sequence[float]) -> bytes:
        """Return the payload with this stamp and the changing values (`count` floats)."""
        buf = self._buf
        _STAMP_LE.pack_into(buf, 4, sec, nanosec)
        self._values.pack_into(buf, self._values_at, *values)
        return bytes(buf)


def encode_diagnostic_array(msg: Any) -> bytes:
    """
    Serialise a diagnostic_msgs/DiagnosticArray message object (padding zero).

    rclpy's ``serialize_message`` leaves the alignment padding uninitialised, so equal
    messages could give different bytes; this gives the same bytes for equal messages.
    """
    t = _Template()
    t.int32(msg.header.stamp.sec)
    t.uint32(msg.header.stamp.nanosec)
    t.string(msg.header.frame_id)
    t.uint32(len(msg.status))
    for status in msg.status:
        level = status.level
        t.uint8(level[0] if isinstance(level, bytes) else int(level))
        t.string(status.name)
        t.string(status.message)
        t.string(status.hardware_id)
        t.uint32(len(status.values))
        for pair in status.values:
            t.string(pair.key)
            t.string(pair.value)
    return bytes(t.buf)


class ClockWriter:
    """Serialise a rosgraph_msgs/Clock."""

    def __init__(self) -> None:
        """Build the template."""
        self._buf = bytearray(ENCAPSULATION_LE + bytes(8))

    def encode(self, sec: int, nanosec: int) -> bytes:
        """Return the payload of the Clock at (sec, nanosec)."""
        _STAMP_LE.pack_into(self._buf, 4, sec, nanosec)
        return bytes(self._buf)


class ArrayWriter:
    """
    Serialise a std_msgs/Float64MultiArray with one dimension (label, size = stride = n).

    data_offset is 0; every message carries exactly n values.
    """

    def __init__(self, label: str, n: int) -> None:
        """Build the template of n values."""
        t = _Template()
        t.uint32(1)                      # layout.dim: one MultiArrayDimension
        t.string(label)
        t.uint32(n)                      # size
        t.uint32(n)                      # stride
        t.uint32(0)                      # layout.data_offset
        t.uint32(n)                      # data: sequence length
        self._values_at = t.float64s([0.0] * n)
        self._buf = t.buf
        self._values = struct.Struct(f'<{n}d')
        self.n = n

    def encode(self, values: Sequence[float]) -> bytes:
        """Return the payload with these n values."""
        self._values.pack_into(self._buf, self._values_at, *values)
        return bytes(self._buf)

    def encode_bytes(self, raw: bytes) -> bytes:
        """Return the payload with the values given as n native little-endian float64 bytes."""
        if len(raw) != 8 * self.n:
            raise ValueError(f'{len(raw)} bytes for {self.n} float64 values')
        at = self._values_at
        self._buf[at:at + len(raw)] = raw
        return bytes(self._buf)


# ----------------------------------------------------------------------------- reading
def _byte_order(data: bytes, type_name: str) -> Optional[str]:
    """Return '<' or '>' for plain CDR, None for another encapsulation."""
    if len(data) < 4:
        raise CdrError(f'{type_name}: {len(data)} bytes, shorter than the encapsulation header')
    if data[0] != 0 or data[1] > 1:
        return None
    return '<' if data[1] == 1 else '>'


class StampedReader:
    """
    Read the stamp, frame_id and `count` float64 fields from `first` of a stamped message.

    ``reader(data)`` returns (stamp_ns, frame_id, (values...)); raises CdrError if the
    payload is malformed.  msg_type and `field` (the dotted path of the Vector3 or
    Quaternion read, e.g. 'angular_velocity') serve the fallback through rclpy.
    """

    def __init__(self, msg_type: Any, field: str, n_doubles: int, first: int = 0,
                 count: int = 3) -> None:
        """Describe the message: its type, the field read, its layout."""
        self.msg_type = msg_type
        self.type_name = f'{msg_type.__module__.split(".")[0]}/{msg_type.__name__}'
        self.path = field.split('.')
        self.n_doubles, self.first, self.count = n_doubles, first, count
        self._values = {order: struct.Struct(f'{order}{count}d') for order in '<>'}
        self._names = ('x', 'y', 'z', 'w')[:count]

    def __call__(self, data: bytes) -> tuple[int, str, tuple]:
        """Return (stamp_ns, frame_id, values) of a serialised message."""
        order = _byte_order(data, self.type_name)
        if order is None:
            return self._fallback(data)
        if len(data) < 16:
            raise CdrError(f'{self.type_name}: {len(data)} bytes, too short for a header')
        sec, nanosec, length = _HEADER[order].unpack_from(data, 4)
        end = 16 + length
        if length == 0 or end > len(data) or data[end - 1] != 0:
            raise CdrError(f'{self.type_name}: header.frame_id is not a NUL-terminated '
                           f'string within the {len(data)} bytes (length field {length})')
        try:
            frame_id = data[16:end - 1].decode('utf-8')
        except UnicodeDecodeError:
            raise CdrError(f'{self.type_name}: header.frame_id is not UTF-8') from None
        doubles_at = end + (-(end - 4) % 8)
        if doubles_at + 8 * self.n_doubles > len(data):
            raise CdrError(f'{self.type_name}: {len(data)} bytes, expected '
                           f'{doubles_at + 8 * self.n_doubles} for frame_id {frame_id!r}')
        values = self._values[order].unpack_from(data, doubles_at + 8 * self.first)
        return sec * _NS + nanosec, frame_id, values

    def _fallback(self, data: bytes) -> tuple[int, str, tuple]:
        msg = deserialize(data, self.msg_type, self.type_name)
        part = msg
        for name in self.path:
            part = getattr(part, name)
        stamp = msg.header.stamp
        return (stamp.sec * _NS + stamp.nanosec, msg.header.frame_id,
                tuple(float(getattr(part, n)) for n in self._names))


def _string(data: bytes, start: int, length: int, type_name: str, field: str
            ) -> tuple[str, int]:
    """
    Return (text, end) of the string whose `length` field (NUL included) ends at start.

    The same checks and messages as :class:`StampedReader` makes inline (its hot path
    saves the call).
    """
    end = start + length
    if length == 0 or end > len(data) or data[end - 1] != 0:
        raise CdrError(f'{type_name}: {field} is not a NUL-terminated string within the '
                       f'{len(data)} bytes (length field {length})')
    try:
        return data[start:end - 1].decode('utf-8'), end
    except UnicodeDecodeError:
        raise CdrError(f'{type_name}: {field} is not UTF-8') from None


class FieldReader:
    """
    Read the stamp, frame_id and chosen float64 fields (any indices) of a stamped message.

    ``reader(data)`` returns (stamp_ns, frame_id, values) with the values in the order of
    `fields`, or, for a message with a child_frame_id (nav_msgs/Odometry, child_frame
    True), (stamp_ns, frame_id, values, child_frame_id): the first three items as every
    reader's.  Raises CdrError naming the type and the fault if the payload is malformed.

    fields: (index, path) per value, in increasing index: index among the n_doubles
    float64 fields after the header (and child_frame_id), path the dotted attribute path
    the rclpy fallback reads (an integer part indexes an array, e.g.
    'orientation_covariance.0').  The fields between two read ones are skipped by the
    struct format, so a read costs one unpack whatever the spacing.
    """

    def __init__(self, msg_type: Any, n_doubles: int, fields: Sequence[tuple[int, str]],
                 child_frame: bool = False) -> None:
        """Describe the message: its type, its float64 fields, the ones read."""
        indices = [index for index, _ in fields]
        if not fields or indices != sorted(set(indices)) or not 0 <= indices[0] \
                or indices[-1] >= n_doubles:
            raise ValueError(f'fields {indices}: increasing indices within 0..{n_doubles - 1}')
        self.msg_type = msg_type
        self.type_name = f'{msg_type.__module__.split(".")[0]}/{msg_type.__name__}'
        self.n_doubles, self.child_frame = n_doubles, child_frame
        self.paths = [path.split('.') for _, path in fields]
        self.first = indices[0]
        fmt = 'd'
        for before, index in zip(indices, indices[1:]):
            fmt += f'{8 * (index - before - 1)}xd' if index > before + 1 else 'd'
        self._values = {order: struct.Struct(order + fmt) for order in '<>'}

    def __call__(self, data: bytes) -> tuple:
        """Return (stamp_ns, frame_id, values[, child_frame_id]) of a serialised message."""
        order = _byte_order(data, self.type_name)
        if order is None:
            return self._fallback(data)
        size = len(data)
        if size < 16:
            raise CdrError(f'{self.type_name}: {size} bytes, too short for a header')
        sec, nanosec, length = _HEADER[order].unpack_from(data, 4)
        frame_id, end = _string(data, 16, length, self.type_name, 'header.frame_id')
        if self.child_frame:
            at = end + (-(end - 4) % 4)
            if at + 4 > size:
                raise CdrError(f'{self.type_name}: {size} bytes, too short for '
                               f'child_frame_id after frame_id {frame_id!r}')
            child, end = _string(data, at + 4, _UINT32[order].unpack_from(data, at)[0],
                                 self.type_name, 'child_frame_id')
        doubles_at = end + (-(end - 4) % 8)
        if doubles_at + 8 * self.n_doubles > size:
            raise CdrError(f'{self.type_name}: {size} bytes, expected '
                           f'{doubles_at + 8 * self.n_doubles} for frame_id {frame_id!r}')
        values = self._values[order].unpack_from(data, doubles_at + 8 * self.first)
        if self.child_frame:
            return sec * _NS + nanosec, frame_id, values, child
        return sec * _NS + nanosec, frame_id, values

    def _fallback(self, data: bytes) -> tuple:
        msg = deserialize(data, self.msg_type, self.type_name)
        values = []
        for path in self.paths:
            part = msg
            for name in path:
                part = part[int(name)] if name.isdigit() else getattr(part, name)
            values.append(float(part))
        stamp = msg.header.stamp
        head = (stamp.sec * _NS + stamp.nanosec, msg.header.frame_id, tuple(values))
        return head + (msg.child_frame_id,) if self.child_frame else head


def read_clock(data: bytes) -> int:
    """Return the time (integer nanoseconds) of a serialised rosgraph_msgs/Clock."""
    order = _byte_order(data, 'rosgraph_msgs/Clock')
    if order is None:
        clock = deserialize(data, Clock, 'rosgraph_msgs/Clock').clock
        return clock.sec * _NS + clock.nanosec
    if len(data) < 12:
        raise CdrError(f'rosgraph_msgs/Clock: {len(data)} bytes, expected 12')
    sec, nanosec = (_STAMP_LE if order == '<' else _STAMP_BE).unpack_from(data, 4)
    return sec * _NS + nanosec


def deserialize(data: bytes, msg_type: Any, type_name: str) -> Any:
    """Deserialise through rclpy (the rmw's own CDR); CdrError if it refuses."""
    try:
        return deserialize_message(data, msg_type)
    except Exception as err:  # noqa: B902 - the rmw raises its own error types
        raise CdrError(f'{type_name}: not deserialisable ({type(err).__name__}: '
                       f'{err})') from None


# ------------------------------------------------------------------- the loop's messages
def vector3_writer(frame_id: str) -> StampedWriter:
    """Return a geometry_msgs/Vector3Stamped writer (values: x, y, z)."""
    return StampedWriter(frame_id, 3)


def quaternion_writer(frame_id: str) -> StampedWriter:
    """Return a geometry_msgs/QuaternionStamped writer (values: x, y, z, w)."""
    return StampedWriter(frame_id, 4, 0, 4)


def imu_rate_writer(frame_id: str, rate_variance: float) -> StampedWriter:
    """
    Return a sensor_msgs/Imu writer of the angular velocity only (values: its x, y, z).

    No orientation and no linear acceleration (their covariance[0] = -1, REP 145); the
    angular velocity covariance is rate_variance on the diagonal.
    """
    # orientation (0, 0, 0, 1): the message default, as rclpy's Imu() sends it
    fixed = {3: 1.0, IMU_ORIENTATION_COVARIANCE: -1.0, IMU_LINEAR_ACCELERATION_COVARIANCE: -1.0}
    for j in (0, 4, 8):
        fixed[IMU_ANGULAR_VELOCITY_COVARIANCE + j] = rate_variance
    return StampedWriter(frame_id, IMU_DOUBLES, IMU_ANGULAR_VELOCITY, 3, fixed)


def pose_writer(frame_id: str) -> StampedWriter:
    """
    Return a geometry_msgs/PoseStamped writer of the orientation (values: x, y, z, w).

    The position stays (0, 0, 0): a drop-in beside :func:`quaternion_writer` for an
    attitude that RViz2 and Foxglove display as a pose without configuration.
    """
    return StampedWriter(frame_id, POSE_DOUBLES, POSE_ORIENTATION, 4)


class _ImuEstimateWriter(StampedWriter):
    """An Imu writer of orientation and angular velocity (values: qx, qy, qz, qw, wx, wy, wz)."""

    def __init__(self, frame_id: str, orientation_variance: float,
                 rate_variance: float) -> None:
        """Build the template: both covariances diagonal, no linear acceleration."""
        fixed = {IMU_LINEAR_ACCELERATION_COVARIANCE: -1.0}
        for j in (0, 4, 8):
            fixed[IMU_ORIENTATION_COVARIANCE + j] = orientation_variance
            fixed[IMU_ANGULAR_VELOCITY_COVARIANCE + j] = rate_variance
        super().__init__(frame_id, IMU_DOUBLES, 0, 4, fixed)
        self._rate = struct.Struct('<3d')
        self._rate_at = self._values_at + 8 * IMU_ANGULAR_VELOCITY

    def encode(self, sec: int, nanosec: int, values: Sequence[float]) -> bytes:
        """Return the payload with this stamp, orientation values[0:4], rate values[4:7]."""
        buf = self._buf
        _STAMP_LE.pack_into(buf, 4, sec, nanosec)
        self._values.pack_into(buf, self._values_at, *values[0:4])
        self._rate.pack_into(buf, self._rate_at, *values[4:7])
        return bytes(buf)


def imu_estimate_writer(frame_id: str, orientation_variance: float,
                        rate_variance: float) -> StampedWriter:
    """
    Return a sensor_msgs/Imu writer of an estimator's output (orientation and rate).

    As MAVROS ``imu/data``: the orientation (REP 145: the body in the world frame) with a
    diagonal covariance, the bias-corrected angular velocity, no linear acceleration
    (covariance[0] = -1).  Values: qx, qy, qz, qw, wx, wy, wz.
    """
    return _ImuEstimateWriter(frame_id, orientation_variance, rate_variance)


def command_writer(msg_type: Any, frame_id: str) -> StampedWriter:
    """Return a WrenchStamped (torque) or TwistStamped (angular) writer (values: x, y, z)."""
    if msg_type not in (WrenchStamped, TwistStamped):
        raise ValueError(f'command type {msg_type.__name__}: WrenchStamped or TwistStamped')
    return StampedWriter(frame_id, 6, 3, 3)


#: Readers of the loop's inputs (stamp_ns, frame_id, (x, y, z)).
READ_VECTOR3 = StampedReader(Vector3Stamped, 'vector', 3)
READ_IMU_RATE = StampedReader(Imu, 'angular_velocity', IMU_DOUBLES, IMU_ANGULAR_VELOCITY)
READ_TORQUE = StampedReader(WrenchStamped, 'wrench.torque', 6, 3)
READ_BODY_RATE = StampedReader(TwistStamped, 'twist.angular', 6, 3)

#: Readers of a vehicle estimator's attitude (direction_sensor_node).
#: geometry_msgs/QuaternionStamped: (stamp_ns, frame_id, (x, y, z, w)).
READ_QUATERNION = StampedReader(QuaternionStamped, 'quaternion', 4, 0, 4)
#: sensor_msgs/Imu: (stamp_ns, frame_id, (orientation x, y, z, w,
#: orientation_covariance[0], angular_velocity x, y, z)); covariance[0] = -1: no
#: orientation (REP 145).
READ_IMU_ESTIMATE = FieldReader(
    Imu, IMU_DOUBLES,
    [(j, f'orientation.{name}') for j, name in enumerate('xyzw')]
    + [(IMU_ORIENTATION_COVARIANCE, 'orientation_covariance.0')]
    + [(IMU_ANGULAR_VELOCITY + j, f'angular_velocity.{name}') for j, name in enumerate('xyz')])
#: nav_msgs/Odometry: (stamp_ns, frame_id, (pose.pose.orientation x, y, z, w,
#: twist.twist.angular x, y, z), child_frame_id).
READ_ODOMETRY = FieldReader(
    Odometry, ODOMETRY_DOUBLES,
    [(ODOMETRY_ORIENTATION + j, f'pose.pose.orientation.{name}')
     for j, name in enumerate('xyzw')]
    + [(ODOMETRY_ANGULAR_VELOCITY + j, f'twist.twist.angular.{name}')
       for j, name in enumerate('xyz')],
    child_frame=True)
