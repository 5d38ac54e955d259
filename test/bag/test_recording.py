"""
bag.recording without ROS: the recorder's options, topic selection and topic entries.

Every bad option is refused with its name and the allowed values; the selection follows
rosbag2's defaults; the entry of a topic warns once per kind of trouble (conflicting type
hashes, mixed offers, no definition).  Endpoints are plain stand-ins for rclpy's
TopicEndpointInfo (the attributes the recorder reads).
"""

from types import SimpleNamespace

import pytest

from lie_regulator_ros.bag import recording
from lie_regulator_ros.bag.msgdefs import MessageDefinition
from lie_regulator_ros.bag.recording import OPTIONS
from lie_regulator_ros.bag.recording import RecorderConfigError
from lie_regulator_ros.bag.recording import topic_entry
from lie_regulator_ros.bag.recording import TopicSelection
from lie_regulator_ros.bag.recording import validate_options


def test_defaults_validate_and_fill_the_bag_path(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    values = validate_options({})
    assert set(values) == {option.name for option in OPTIONS}
    assert values['bag_path'].startswith('runs/') and values['topics'] == []
    assert values['exclude_topics'] == ['/rosout', '/parameter_events']
    assert validate_options({'bag_path': 'b', 'topics': ('/a',)})['topics'] == ['/a']


@pytest.mark.parametrize('name, value, allowed', [
    ('poll_period', 0.0, '[0.01, 60.0]'), ('flush_period', 61.0, '[0.05, 60.0]'),
    ('chunk_size', 10, '[1024, '), ('zstd_level', 23, '[1, 22]'),
    ('history_depth', -1, '[0, 100000]'), ('compression', 'gzip', 'lz4, none, zstd'),
    ('topics', ['relative'], 'absolute topic name'),
    ('exclude_topics', ['/a//b'], 'absolute topic name')])
def test_a_bad_option_names_itself_and_the_allowed_values(name, value, allowed):
    with pytest.raises(RecorderConfigError) as err:
        validate_options({'bag_path': 'b', name: value})
    assert f"parameter '{name}'" in str(err.value) and allowed in str(err.value), err.value


def test_topic_selection_follows_rosbag2():
    every = TopicSelection([], ['/rosout', '/parameter_events'])
    assert every.wants('/lie_regulator/attitude') and every.wants('/clock')
    assert not every.wants('/rosout') and not every.wants('/a/_hidden/b')
    listed = TopicSelection(['/a'], ['/a'])       # exclude applies to 'every topic' only
    assert listed.wants('/a') and listed.wants('/clock') and listed.wants('/diagnostics')
    assert not listed.wants('/b')


def _endpoint(reliability, type_hash):
    zero = SimpleNamespace(nanoseconds=0)
    qos = SimpleNamespace(history=1, depth=10, reliability=reliability, durability=2,
                          deadline=zero, lifespan=zero, liveliness=1,
                          liveliness_lease_duration=zero, avoid_ros_namespace_conventions=False)
    return SimpleNamespace(qos_profile=qos, topic_type_hash=type_hash)


def test_topic_entry_stores_the_offers_and_warns_once_per_trouble(monkeypatch):
    same = [_endpoint(1, 'RIHS01_aa'), _endpoint(1, 'RIHS01_aa')]
    entry = topic_entry('/x', 'std_msgs/msg/Float64', same)
    assert entry.type_hash == 'RIHS01_aa' and not entry.warnings
    assert [o['reliability'] for o in entry.offers] == ['reliable', 'reliable']
    assert entry.definition.text                      # std_msgs is installed

    monkeypatch.setattr(recording, 'get_message_definition',
                        lambda t: MessageDefinition(t, '', ''))
    mixed = [_endpoint(1, 'RIHS01_aa'), _endpoint(2, 'RIHS01_bb')]
    entry = topic_entry('/x', 'std_msgs/msg/Float64', mixed)
    keys = [key for key, _ in entry.warnings]
    assert keys == ['hash:/x', 'mixed:/x:reliability', 'def:std_msgs/msg/Float64'], keys
    assert entry.type_hash == ''
