"""Removing the DDS padding of received payloads: the bytes rclpy serialises, nothing lost."""

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import Vector3Stamped
from hypothesis import given, settings
from hypothesis import strategies as st
from lie_regulator_ros.bag.msgdefs import get_message_definition
from lie_regulator_ros.bag.padding import CdrLayout
from lie_regulator_ros.bag.padding import layout_for
from lie_regulator_ros.bag.padding import LayoutError
from lie_regulator_ros.bag.padding import strip_padding
from lie_regulator_ros.bag.recording import topic_entry
from rclpy.serialization import serialize_message
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray, MultiArrayDimension, MultiArrayLayout, String

TEXT = st.text(st.characters(codec='utf-8', exclude_characters='\x00'), max_size=12)


def _layout(type_name):
    return layout_for(type_name, get_message_definition(type_name).text)


LAYOUTS = {name: _layout(name) for name in (
    'std_msgs/msg/String', 'diagnostic_msgs/msg/DiagnosticArray',
    'std_msgs/msg/Float64MultiArray', 'geometry_msgs/msg/Vector3Stamped',
    'sensor_msgs/msg/JointState', 'rosgraph_msgs/msg/Clock')}

STATUS = st.builds(
    DiagnosticStatus, level=st.sampled_from([b'\x00', b'\x01', b'\x02', b'\x03']), name=TEXT,
    message=TEXT, hardware_id=TEXT,
    values=st.lists(st.builds(KeyValue, key=TEXT, value=TEXT), max_size=3))
FLOATS = st.floats(allow_nan=False, width=64)
# rclpy sizes a message from an estimate that aligns empty sequences of 64-bit numbers,
# so the sequences of doubles below are never empty (it would append unwritten bytes).
MESSAGES = st.one_of(
    st.builds(lambda s: ('std_msgs/msg/String', String(data=s)), TEXT),
    st.builds(lambda s: ('diagnostic_msgs/msg/DiagnosticArray', DiagnosticArray(status=s)),
              st.lists(STATUS, max_size=3)),
    st.builds(lambda label, data: ('std_msgs/msg/Float64MultiArray', Float64MultiArray(
        layout=MultiArrayLayout(dim=[MultiArrayDimension(label=label, size=1, stride=1)]),
        data=data)), TEXT, st.lists(FLOATS, min_size=1, max_size=4)),
    st.builds(lambda frame, z: ('geometry_msgs/msg/Vector3Stamped', _vector(frame, z)),
              TEXT, FLOATS),
    st.builds(lambda names, p: ('sensor_msgs/msg/JointState', JointState(
        name=names, position=p, velocity=p, effort=p)),
        st.lists(TEXT, max_size=3), st.lists(FLOATS, min_size=1, max_size=3)),
    st.builds(lambda sec: ('rosgraph_msgs/msg/Clock', _clock(sec)), st.integers(0, 2**31 - 1)),
)


def _vector(frame, z):
    msg = Vector3Stamped()
    msg.header.frame_id = frame
    msg.vector.z = z
    return msg


def _clock(sec):
    msg = Clock()
    msg.clock.sec = sec
    return msg


@settings(max_examples=400, deadline=None)
@given(MESSAGES, st.booleans())
def test_strip_gives_rclpy_bytes_back(case, options_bits):
    """Padded as Fast DDS pads (options 0) or as the spec says (options bits): stripped."""
    type_name, msg = case
    data = serialize_message(msg)
    layout = LAYOUTS[type_name]
    assert layout.end(data) == len(data)
    assert strip_padding(data, layout) is data                 # nothing to strip
    pad = -len(data) % 4
    padded = data + bytes(pad)
    if options_bits:
        padded = padded[:3] + bytes((padded[3] | pad,)) + padded[4:]
        assert strip_padding(padded, None) == data             # no layout needed
    assert strip_padding(padded, layout) == data


@settings(max_examples=400, deadline=None)
@given(st.binary(max_size=80), st.sampled_from(sorted(LAYOUTS)))
def test_strip_never_loses_data(data, type_name):
    """On any bytes: the result is the input or the input less at most 3 zero bytes."""
    out = strip_padding(data, LAYOUTS[type_name])
    if out is data or out == data:
        return
    if data[3] & 3:                                            # the options' count cleared
        assert out[3] == data[3] & ~3 and len(data) - len(out) == data[3] & 3
        assert out[:3] + data[3:4] + out[4:] + bytes(data[3] & 3) == data
    else:
        assert data.startswith(out) and 1 <= len(data) - len(out) <= 3
        assert not any(data[len(out):]) and len(data) % 4 == 0


def test_what_is_left_alone():
    layout = LAYOUTS['std_msgs/msg/String']
    data = serialize_message(String(data='abc'))                   # 12 bytes, ends in NUL
    assert strip_padding(data, layout) is data
    assert strip_padding(data + bytes(4), layout) == data + bytes(4)    # more than padding
    xcdr2 = b'\x00\x07' + data[2:] + bytes(3)
    assert strip_padding(xcdr2[:-3] + b'\x00', layout) == xcdr2[:-3] + b'\x00'
    assert strip_padding(b'\x00\x01', layout) == b'\x00\x01'
    assert strip_padding(b'\x00\x01\x00\x03', None) == b'\x00\x01\x00\x03'   # nothing to cut
    assert layout_for('std_msgs/msg/Empty', '') is None
    assert _layout('std_msgs/msg/Header').fixed is None
    assert LAYOUTS['rosgraph_msgs/msg/Clock'].fixed == 12


def test_layouts_refuse_what_they_cannot_measure():
    bad_section = 'int32 x\n' + '=' * 80 + '\nX: y\n'
    for text, match in (('wstring name\n', 'wstring'), ('Other thing\n', 'no definition'),
                        ('int32\n', 'no field name'), (bad_section, 'MSG')):
        try:
            CdrLayout('pkg/msg/T', text)
        except LayoutError as err:
            assert match in str(err)
        else:
            raise AssertionError(text)
    assert layout_for('pkg/msg/T', 'wstring name\n') is None
    layout = CdrLayout('pkg/msg/T', '# comment\nint32 A=1\nint32 B = 2\nuint8 x 7\n')
    assert layout.fixed == 5                                    # constants are no fields
    assert topic_entry('/s', 'std_msgs/msg/String', []).layout.end(
        serialize_message(String(data='ab'))) == 11
