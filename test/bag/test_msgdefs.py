"""Complete message definitions, as rosbag2's LocalMessageDefinitionSource builds them."""

from pathlib import Path

from lie_regulator_ros.bag.msgdefs import DELIMITER
from lie_regulator_ros.bag.msgdefs import get_message_definition
from lie_regulator_ros.bag.msgdefs import MessageDefinitionSource
from lie_regulator_ros.bag.msgdefs import parse_msg_dependencies


def _delimited_names(text: str) -> list:
    return [line[5:] for line in text.splitlines() if line.startswith(('MSG: ', 'IDL: '))]


def test_wrench_stamped_dependencies_once_depth_first_sorted():
    definition = get_message_definition('geometry_msgs/msg/WrenchStamped')
    assert definition.encoding == 'ros2msg'
    text = definition.text
    # Root first, without a delimiter; then the set-sorted dependencies, depth-first.
    assert text.startswith('# A wrench with reference coordinate frame and timestamp')
    assert _delimited_names(text) == [
        'geometry_msgs/Wrench', 'geometry_msgs/Vector3', 'std_msgs/Header',
        'builtin_interfaces/Time']
    for name in ('geometry_msgs/Vector3', 'std_msgs/Header', 'builtin_interfaces/Time'):
        assert text.count('MSG: ' + name + '\n') == 1
    assert text.count('\n' + DELIMITER + 'MSG: ') == 4
    assert len(DELIMITER) == 81 and DELIMITER.strip() == '=' * 80


def test_definition_is_the_installed_file_text():
    definition = get_message_definition('std_msgs/msg/Float64')
    share = Path(__import__('sys').prefix) / 'share' / 'std_msgs' / 'msg' / 'Float64.msg'
    assert definition.text == share.read_text()
    assert '\nMSG:' not in definition.text


def test_bare_and_qualified_field_types():
    text = 'Header header\ngeometry_msgs/Vector3[] v\nfloat64[3] x\nstring<=5 s\n# Foo bar\n'
    assert parse_msg_dependencies(text, 'std_msgs') == {'std_msgs/Header',
                                                        'geometry_msgs/Vector3'}


def test_unknown_types_give_empty_definitions():
    assert get_message_definition('no_such_pkg/msg/Thing').encoding == ''
    assert get_message_definition('no_such_pkg/msg/Thing').text == ''
    weird = get_message_definition('not a type')
    assert (weird.encoding, weird.text) == ('unknown', '')


def test_idl_fallback_and_custom_prefix(tmp_path):
    prefix = tmp_path / 'prefix'
    (prefix / 'share' / 'ament_index' / 'resource_index' / 'packages').mkdir(parents=True)
    (prefix / 'share' / 'ament_index' / 'resource_index' / 'packages' / 'my_msgs').touch()
    msg_dir = prefix / 'share' / 'my_msgs' / 'msg'
    msg_dir.mkdir(parents=True)
    (msg_dir / 'Basic.idl').write_text('module my_msgs { module msg { struct Basic {'
                                       ' float x; }; }; };\n')
    (msg_dir / 'Complex.idl').write_text('#include "my_msgs/msg/Basic.idl"\n'
                                         'module my_msgs {};\n')
    (msg_dir / 'Plain.msg').write_text('Basic b\n')
    source = MessageDefinitionSource(prefixes=[prefix])
    complex_def = source.get('my_msgs/msg/Complex')
    assert complex_def.encoding == 'ros2idl'
    assert _delimited_names(complex_def.text) == ['my_msgs/msg/Complex', 'my_msgs/msg/Basic']
    assert complex_def.text.startswith(DELIMITER + 'IDL: my_msgs/msg/Complex\n')
    # Plain.msg depends on Basic, which has no .msg: the whole definition falls back to IDL,
    # which Plain does not have either, so the definition is empty.
    assert source.get('my_msgs/msg/Plain').encoding == ''
