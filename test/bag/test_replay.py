"""Replay: same bytes and counts as recorded, /clock from the log times, rate scaling."""

import argparse
import threading

from geometry_msgs.msg import Vector3Stamped
from lie_regulator_ros.bag import qos as qos_mod
from lie_regulator_ros.bag.writer import BagWriter
from lie_regulator_ros.nodes.recorder_node import Recorder
from lie_regulator_ros.tools.bag_cli import add_subcommands
from lie_regulator_ros.tools.bag_cli import main as cli_main
from lie_regulator_ros.tools.replay import BagPlayer
from lie_regulator_ros.tools.replay import replay
import pytest
import rclpy
from rclpy.parameter import Parameter
from rclpy.qos import qos_profile_sensor_data
from rclpy.qos import QoSProfile
from rclpy.qos import ReliabilityPolicy
from rclpy.serialization import serialize_message
from rosgraph_msgs.msg import Clock
from std_msgs.msg import Float64

NS = '/lie_regulator'
T0 = 1_700_000_000_000_000_000


class Sink:
    """Raw subscriptions on some topics plus /clock, collecting what arrives."""

    def __init__(self, node, topics):
        self.data = {t: [] for t in topics}
        self.clock = []
        # Best effort matches both reliable and best-effort replay publishers.
        deep = QoSProfile(depth=1000, reliability=ReliabilityPolicy.BEST_EFFORT)
        for topic, msg_type in topics.items():
            node.create_subscription(msg_type, topic, self._make(topic), deep, raw=True)
        node.create_subscription(
            Clock, '/clock', lambda m: self.clock.append(m.clock.sec * 10**9 + m.clock.nanosec),
            QoSProfile(depth=1000, reliability=ReliabilityPolicy.BEST_EFFORT))

    def _make(self, topic):
        def callback(data):
            self.data[topic].append(data)
        return callback

    def count(self):
        return sum(len(v) for v in self.data.values())


def _synthetic_bag(path, count=21, period_ns=20_000_000):
    profile = qos_mod.make_profile(reliability='reliable', depth=10)
    payloads = []
    with BagWriter(path) as bag:
        bag.add_topic(f'{NS}/f', 'std_msgs/msg/Float64', [profile])
        for i in range(count):
            data = serialize_message(Float64(data=float(i)))
            bag.write(f'{NS}/f', data, T0 + i * period_ns)
            payloads.append(data)
    return payloads


def test_record_then_replay_same_bytes(tmp_path, ros_context, executor, spin_until):
    source = rclpy.create_node('source', context=ros_context)
    pub_f = source.create_publisher(Float64, f'{NS}/f', qos_profile_sensor_data)
    pub_v = source.create_publisher(Vector3Stamped, f'{NS}/v', 10)
    recorder = Recorder(bag_path=str(tmp_path / 'rec'), poll_period=0.05, context=ros_context)
    executor.add_node(source)
    executor.add_node(recorder)
    assert spin_until(executor, lambda: len(recorder.subscribed_topics) == 2)
    assert spin_until(executor, lambda: pub_f.get_subscription_count() == 1
                      and pub_v.get_subscription_count() == 1)
    sent = {f'{NS}/f': [], f'{NS}/v': []}
    for i in range(40):
        for topic, pub, msg in ((f'{NS}/f', pub_f, Float64(data=float(i))),
                                (f'{NS}/v', pub_v, Vector3Stamped())):
            data = serialize_message(msg)
            pub.publish(data)
            sent[topic].append(data)
        executor.spin_once(timeout_sec=0.002)
    assert spin_until(executor, lambda: recorder.message_count == 80)
    meta = recorder.close()
    executor.remove_node(recorder)
    recorder.destroy_node()
    source.destroy_node()

    sink_node = rclpy.create_node('sink', context=ros_context)
    sink = Sink(sink_node, {f'{NS}/f': Float64, f'{NS}/v': Vector3Stamped})
    player_node = rclpy.create_node('player', context=ros_context)
    player = BagPlayer(player_node, tmp_path / 'rec', rate=4.0)
    sim_node = rclpy.create_node('sim', context=ros_context, parameter_overrides=[
        Parameter('use_sim_time', value=True)])
    executor.add_node(sink_node)
    executor.add_node(player_node)
    executor.add_node(sim_node)
    start, end = meta.starting_time, meta.starting_time + meta.duration
    try:
        assert player.wait_for_subscribers(5.0, executor=executor)
        assert spin_until(executor, lambda: all(
            p.get_subscription_count() for p in player.publishers.values()))
        player.run(timeout=10.0, executor=executor)
        assert player.done and player.published == 80
        assert spin_until(executor, lambda: sink.count() == 80)
        # A use_sim_time node follows the replayed /clock.
        assert spin_until(executor, lambda: sim_node.get_clock().now().nanoseconds == end)
    finally:
        player.close()
        player_node.destroy_node()
        sink_node.destroy_node()
        sim_node.destroy_node()
    assert sink.data == sent
    assert sink.clock, 'no /clock received'
    assert all(start <= c <= end for c in sink.clock)
    assert sink.clock == sorted(sink.clock)


class FakeWall:
    """A wall clock the test advances by hand (exact binary fractions of a second)."""

    def __init__(self):
        self.now = 0.0

    def __call__(self):
        return self.now


def test_replay_rate_scales_the_bag_time(tmp_path, ros_context):
    """At rate R a message is due once R x (wall time since the start) reaches its offset."""
    _synthetic_bag(tmp_path / 'syn')  # 21 messages, 20 ms apart
    offsets = [i * 20_000_000 for i in range(21)]
    node = rclpy.create_node('player', context=ros_context)
    try:
        for rate in (1.0, 2.0, 0.5):
            wall = FakeWall()
            player = BagPlayer(node, tmp_path / 'syn', rate=rate, clock_frequency=0.0,
                               wall_clock=wall)
            counts, expected = [], []
            for k in range(0, 129):
                wall.now = k / 256                  # 3.90625 ms steps, 0.5 s in all
                player.step()
                counts.append(player.published)
                bag_ns = k * 3_906_250 * rate       # exact: 1e9 / 256 = 3906250
                expected.append(sum(1 for o in offsets if o <= bag_ns))
            assert counts == expected, rate
            assert player.bag_time() == T0 + int(0.5 * rate * 1e9)
            assert player.done is (rate >= 1.0)     # 0.4 s of bag time in 0.5 s of wall
            player.close()
    finally:
        node.destroy_node()


def test_replay_delivers_bytes_and_clock_in_order(tmp_path, ros_context, executor,
                                                  spin_until):
    """At rate 2 a subscriber gets every recorded byte string, and /clock never goes back."""
    payloads = _synthetic_bag(tmp_path / 'syn')
    sink_node = rclpy.create_node('sink', context=ros_context)
    sink = Sink(sink_node, {f'{NS}/f': Float64})
    node = rclpy.create_node('player', context=ros_context)
    player = BagPlayer(node, tmp_path / 'syn', rate=2.0, clock_frequency=0.0)
    executor.add_node(sink_node)
    executor.add_node(node)
    last = T0 + 20 * 20_000_000
    try:
        assert player.wait_for_subscribers(5.0, executor=executor)
        player.start_timer(0.001)
        assert spin_until(executor, lambda: player.done and sink.count() == 21, timeout=5.0,
                          step=0.001)
        assert spin_until(executor, lambda: sink.clock and sink.clock[-1] == last, timeout=1.0)
    finally:
        player.close()
        node.destroy_node()
        sink_node.destroy_node()
    assert sink.data[f'{NS}/f'] == payloads
    # One /clock per batch of due messages, at the latest log time of the batch.
    assert sink.clock == sorted(sink.clock)
    assert set(sink.clock) <= {T0 + i * 20_000_000 for i in range(21)}


def test_topic_filter_and_loop(tmp_path, ros_context, executor):
    _synthetic_bag(tmp_path / 'syn', count=5, period_ns=1_000_000)
    node = rclpy.create_node('player', context=ros_context)
    executor.add_node(node)
    try:
        none = BagPlayer(node, tmp_path / 'syn', topics=['/other'], publish_clock=False)
        assert none.publishers == {} and none.run(timeout=1.0) == 0
        none.close()
        looping = BagPlayer(node, tmp_path / 'syn', loop=True, rate=10.0)
        looping.run(timeout=0.3, executor=executor)
        assert looping.loops >= 2 and looping.published >= 10 and not looping.done
        looping.close()
    finally:
        node.destroy_node()


def test_replay_function_own_context(tmp_path, ros_context, ros_domain_id, executor,
                                     spin_until):
    payloads = _synthetic_bag(tmp_path / 'syn', count=10, period_ns=5_000_000)
    sink_node = rclpy.create_node('sink', context=ros_context)
    sink = Sink(sink_node, {f'{NS}/f': Float64})
    executor.add_node(sink_node)
    result = {}
    thread = threading.Thread(target=lambda: result.update(count=replay(
        tmp_path / 'syn', rate=2.0, domain_id=ros_domain_id, wait_for_subscribers=10.0,
        timeout=20.0)))
    thread.start()
    try:
        spin_until(executor, lambda: not thread.is_alive() and sink.count() == 10,
                   timeout=25.0)
    finally:
        thread.join(timeout=25.0)
        sink_node.destroy_node()
    assert result.get('count') == 10
    assert sink.data[f'{NS}/f'] == payloads


def test_cli_replay_and_arguments(tmp_path, ros_domain_id, capsys):
    _synthetic_bag(tmp_path / 'syn', count=5, period_ns=1_000_000)
    assert cli_main(['replay', str(tmp_path / 'syn'), '--rate', '4', '--wait', '0',
                     '--topics', f'{NS}/f']) == 0
    assert 'replayed 5 messages' in capsys.readouterr().out
    parser = argparse.ArgumentParser()
    add_subcommands(parser.add_subparsers(dest='command'))
    args = parser.parse_args(['replay', 'b', '--rate', '2', '--loop'])
    assert (args.rate, args.loop, args.topics, args.handler.__name__) == (
        2.0, True, None, 'cmd_replay')
    for bad in (['replay', 'b', '--rate', '0'], ['bag-recover', 'b', '--compression', 'x']):
        with pytest.raises(SystemExit):
            parser.parse_args(bad)
