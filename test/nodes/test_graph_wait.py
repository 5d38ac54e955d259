"""
nodes.graph_wait.WaitForNodes without ROS, and the plant's wait_for_nodes parameter.

The graph is handed in as plain names: a named node is missing on every loop topic it does
not subscribe to (by name or by full name), /rosout and /parameter_events never count, and
the wait gives up once after its timeout, keeping what was missing for the log.
"""

import pytest

from lie_regulator_ros import config
from lie_regulator_ros.nodes.graph_wait import peer_topics, WaitForNodes

SUBSCRIBERS = {'/clock': [('/', 'recorder'), ('/', 'regulator')],
               'imu': [('/', 'regulator')],
               'command/torque': [('/ns', 'recorder'), ('/', 'plant')],
               '/rosout': []}


def test_missing_names_each_node_and_topic_it_lacks():
    wait = WaitForNodes(['recorder'], timeout=10.0)
    assert wait.missing(SUBSCRIBERS, SUBSCRIBERS.__getitem__) == ['recorder on imu']
    full = WaitForNodes(['/ns/recorder', 'logger'], timeout=10.0)
    assert full.missing(SUBSCRIBERS, SUBSCRIBERS.__getitem__) == [
        '/ns/recorder on /clock', 'logger on /clock', 'logger on command/torque',
        '/ns/recorder on imu', 'logger on imu']
    assert WaitForNodes([], 10.0).missing(SUBSCRIBERS, SUBSCRIBERS.__getitem__) == []


def test_the_wait_gives_up_once_after_its_timeout():
    wait = WaitForNodes(['recorder'], timeout=2.0)
    assert "['recorder']: waiting up to 2 s" in wait.describe()
    assert not wait.expired(100.0, ['recorder on imu'])       # arms the deadline
    assert not wait.expired(101.9, ['recorder on imu'])
    assert not wait.expired(102.5, [])                        # nothing missing: no give-up
    assert wait.expired(102.5, ['recorder on imu'])
    assert wait.gave_up == ['recorder on imu'] and wait.names == []
    assert 'after 2 s: recorder on imu; starting without them' in wait.describe()
    assert not wait.expired(103.0, ['recorder on imu'])       # once only
    assert wait.missing(SUBSCRIBERS, SUBSCRIBERS.__getitem__) == []


@pytest.mark.parametrize('value, where', [
    ('recorder', 'plant.wait_for_nodes'), (['9lives'], 'plant.wait_for_nodes[0]'),
    (['ok', 'bad name'], 'plant.wait_for_nodes[1]'), ([3], 'plant.wait_for_nodes[0]')])
def test_bad_wait_for_nodes_names_the_entry(value, where):
    with pytest.raises(ValueError) as err:
        config.resolve('plant', {'wait_for_nodes': value})
    assert str(err.value).startswith(where + ':') and 'node name' in str(err.value), err.value


def test_good_wait_for_nodes():
    values = config.resolve('plant', {'wait_for_nodes': ['recorder', '/ns/rec_2']})
    assert values['wait_for_nodes'] == ['recorder', '/ns/rec_2']
    with pytest.raises(ValueError, match='plant.wait_for_nodes_timeout: must be > 0'):
        config.resolve('plant', {'wait_for_nodes_timeout': 0.0})


def test_topics_are_listed_only_when_waiting_and_a_half_known_peer_keeps_the_wait():
    def never(*_):
        raise AssertionError('the graph must not be queried without a node to wait for')

    assert WaitForNodes([], 10.0).missing(never, never) == []

    def topics_of(name, namespace):
        if name == 'regulator':
            raise RuntimeError('cannot find node name')     # discovery in progress
        return ['reference/direction_0']

    topics = peer_topics([('exosystem', '/'), ('regulator', '/')], topics_of)
    assert 'reference/direction_0' in topics and len(topics) == 2
    wait = WaitForNodes(['recorder'], 10.0)
    missing = wait.missing(lambda: topics, lambda topic: [('/', 'recorder')]
                           if topic == 'reference/direction_0' else [])
    assert missing == ['recorder on (the topics of /regulator, not listed yet)'], missing
