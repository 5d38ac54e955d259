"""Subscribed recordings from another process: rclpy's bytes, in log-time order."""

import subprocess
import sys

from diagnostic_msgs.msg import DiagnosticArray
from lie_regulator_ros.bag.info import bag_info
from lie_regulator_ros.bag.reader import BagReader
from lie_regulator_ros.nodes.recorder_node import Recorder
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
import pytest
from rclpy.serialization import deserialize_message
from rclpy.serialization import serialize_message
from rosbags.rosbag2 import Reader as RosbagsReader
from rosbags.typesys import get_typestore
from rosbags.typesys import Stores
from std_msgs.msg import Float64
from std_msgs.msg import String

pytestmark = pytest.mark.slow
NS = '/lie_regulator'

# Another process, so that Fast DDS sends the samples over its transport (in one process it
# delivers them intra-process, unpadded).  It publishes once the test writes a line.
PUBLISHER = f"""
import sys
import rclpy
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from lie_regulator_ros.nodes.cdr import encode_diagnostic_array
from rclpy.qos import QoSProfile
from rclpy.serialization import serialize_message
from std_msgs.msg import String
context = rclpy.Context()
rclpy.init(context=context)
node = rclpy.create_node('padded_publisher', context=context)
strings = node.create_publisher(String, '{NS}/string', QoSProfile(depth=100))
raw = node.create_publisher(String, '{NS}/string_raw', QoSProfile(depth=100))
diagnostics = node.create_publisher(DiagnosticArray, '{NS}/diagnostics', QoSProfile(depth=100))
print('ready', flush=True)
sys.stdin.readline()
import time
while min(p.get_subscription_count() for p in (strings, raw, diagnostics)) < 1:
    time.sleep(0.02)                 # the recorder matched by this side too
for n in range(8):
    strings.publish(String(data='x' * n))           # a message object
    raw.publish(serialize_message(String(data='y' * n)))      # serialised bytes
for n in range(4):
    status = DiagnosticStatus(level=bytes([n]), name='n' * n, message='m' * (n + 1),
                              hardware_id='h' * (3 - n),
                              values=[KeyValue(key='k' * n, value='v')])
    data = encode_diagnostic_array(DiagnosticArray(status=[status]))
    diagnostics.publish(data)
    print(data.hex(), flush=True)
sys.stdin.readline()
node.destroy_node()
rclpy.try_shutdown(context=context)
"""


def _finish(proc):
    """Tell the publisher process it is done (if it still runs) and wait for it."""
    if proc.poll() is None:
        proc.stdin.write('done\n')
        proc.stdin.flush()
    proc.wait(timeout=30)


def test_subscribed_payloads_are_rclpy_bytes(tmp_path, ros_context, ros_env, executor,
                                             spin_until):
    env = dict(ros_env)
    env.pop('_ROS_WHEELS_BOOTSTRAP_COMPLETE', None)
    proc = subprocess.Popen([sys.executable, '-c', PUBLISHER], env=env, text=True,
                            stdin=subprocess.PIPE, stdout=subprocess.PIPE)
    bag = tmp_path / 'bag'
    recorder = Recorder(bag_path=str(bag), poll_period=0.05, context=ros_context,
                        topics=[f'{NS}/string', f'{NS}/string_raw', f'{NS}/diagnostics'])
    executor.add_node(recorder)
    topics = [f'{NS}/diagnostics', f'{NS}/string', f'{NS}/string_raw']
    try:
        assert proc.stdout.readline().strip() == 'ready'
        assert spin_until(executor, lambda: recorder.subscribed_topics == topics, timeout=30)
        assert spin_until(executor, lambda: all(
            recorder._subs[t].get_publisher_count() == 1 for t in topics), timeout=30)
        proc.stdin.write('go\n')
        proc.stdin.flush()
        sent_diagnostics = [bytes.fromhex(proc.stdout.readline().strip()) for _ in range(4)]
        assert spin_until(executor, lambda: recorder.message_count == 20, timeout=30)
        recorder.close()
    finally:
        recorder.destroy_node()
        _finish(proc)

    messages = {t: [m.data for m in BagReader(bag).messages([t])] for t in topics}
    # Byte for byte what rclpy serialises (a tap stores), at every length modulo 4.
    assert messages[f'{NS}/string'] == [serialize_message(String(data='x' * n))
                                        for n in range(8)]
    assert messages[f'{NS}/string_raw'] == [serialize_message(String(data='y' * n))
                                            for n in range(8)]
    # The published bytes: rclpy serialises these to the same length (its alignment
    # gaps are left unwritten, so only the length and the decoded message are compared).
    assert messages[f'{NS}/diagnostics'] == sent_diagnostics
    assert [len(d) % 4 for d in sent_diagnostics] != [0] * 4
    for data in sent_diagnostics:
        msg = deserialize_message(data, DiagnosticArray)
        assert len(serialize_message(msg)) == len(data)
    assert bag_info(bag)['log_time_order']['backward_steps'] == 0

    # Third-party readers decode every message.
    typestore = get_typestore(Stores.ROS2_JAZZY)
    with RosbagsReader(bag) as reader:
        decoded = [typestore.deserialize_cdr(raw, c.msgtype) for c, _t, raw in reader.messages()]
    assert len(decoded) == 20
    with open(bag / 'bag_0.mcap', 'rb') as stream:
        values = [msg for _s, _c, _m, msg in make_reader(
            stream, decoder_factories=[DecoderFactory()]).iter_decoded_messages()]
    assert sorted(m.data for m in values if hasattr(m, 'data')) == sorted(
        ['x' * n for n in range(8)] + ['y' * n for n in range(8)])


BURST = f"""
import sys, time
import rclpy
from rclpy.qos import HistoryPolicy, QoSProfile
from rclpy.serialization import serialize_message
from std_msgs.msg import Float64
context = rclpy.Context()
rclpy.init(context=context)
node = rclpy.create_node('burst_publisher', context=context)
keep_all = QoSProfile(depth=1, history=HistoryPolicy.KEEP_ALL)
pubs = [node.create_publisher(Float64, f'{NS}/order_{{i}}', keep_all) for i in range(4)]
print('ready', flush=True)
sys.stdin.readline()
while min(p.get_subscription_count() for p in pubs) < 1:
    time.sleep(0.02)
for k in range(int(sys.argv[1])):
    for pub in (pubs if k % 2 == 0 else pubs[::-1]):   # forward, then backward
        pub.publish(serialize_message(Float64(data=float(k))))
print('sent', flush=True)
sys.stdin.readline()
node.destroy_node()
rclpy.try_shutdown(context=context)
"""


def test_several_subscribed_topics_are_written_in_log_time_order(tmp_path, ros_context,
                                                                 ros_env, executor, spin_until):
    """
    Four topics from another process, taken by the SingleThreadedExecutor topic by topic.

    The burst is queued whole before the executor spins; the executor then takes one message
    per topic and round, in the one order it keeps the subscriptions in.  The publisher
    sends the rounds forward and backward in turn, so that whatever that order, every other
    round is taken out of receive order: a recorder without a window (the twin) writes
    backward steps, the one with a window none.  The window (10 s) is thousands of times
    what the rounds span, and the backlog drains in seconds, so a slow machine cannot make
    a message late.  (Spinning during the burst, the executor lets some topics fall seconds
    behind, by an amount that grows with the machine's load: docs/bags.md.)
    """
    env = dict(ros_env)
    env.pop('_ROS_WHEELS_BOOTSTRAP_COMPLETE', None)
    count = 500
    proc = subprocess.Popen([sys.executable, '-c', BURST, str(count)], env=env, text=True,
                            stdin=subprocess.PIPE, stdout=subprocess.PIPE)
    bags = {window: tmp_path / f'bag_{window:g}' for window in (10.0, 0.0)}
    recorders = {window: Recorder(bag_path=str(bag), poll_period=0.05, chunk_size=4096,
                                  reorder_window=window, context=ros_context)
                 for window, bag in bags.items()}
    for recorder in recorders.values():
        executor.add_node(recorder)
    topics = [f'{NS}/order_{i}' for i in range(4)]
    try:
        assert proc.stdout.readline().strip() == 'ready'
        assert spin_until(executor, lambda: all(set(topics) <= set(r.subscribed_topics)
                                                for r in recorders.values()), timeout=30)
        proc.stdin.write('go\n')
        proc.stdin.flush()
        assert proc.stdout.readline().strip() == 'sent'     # all queued, none taken yet
        assert spin_until(executor, lambda: all(r.message_count == 4 * count
                                                for r in recorders.values()), timeout=120)
        for recorder in recorders.values():
            recorder.close()
    finally:
        for recorder in recorders.values():
            recorder.destroy_node()
        _finish(proc)
    unordered = bag_info(bags[0.0])['log_time_order']
    assert unordered['messages'] == 4 * count and unordered['backward_steps'] > 0
    bag = bags[10.0]
    order = bag_info(bag)['log_time_order']
    assert order['messages'] == 4 * count and order['chunks'] > 10
    assert recorders[10.0]._writer.late_messages == 0
    assert order['backward_steps'] == 0 and order['overlapping_chunks'] == 0
    reader = BagReader(bag)
    for topic in topics:
        assert [deserialize_message(m.data, Float64).data for m in reader.messages([topic])] \
            == [float(k) for k in range(count)]
    # Each message's MCAP sequence is its publisher's sequence number: consecutive, none
    # lost (what bench_external_recorder counts losses by).
    sequences = {topic: [] for topic in topics}
    with open(next(bag.glob('*.mcap')), 'rb') as stream:
        for _, channel, message in make_reader(stream).iter_messages(topics=topics):
            sequences[channel.topic].append(message.sequence)
    for topic, values in sequences.items():
        assert sorted(values) == list(range(min(values), min(values) + count)), topic
        assert min(values) >= 1, topic
