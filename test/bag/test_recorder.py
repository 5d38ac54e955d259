"""In-process Recorder on one executor with publishers of several QoS and types."""

from geometry_msgs.msg import Vector3Stamped
from lie_regulator_ros.bag import qos as qos_mod
from lie_regulator_ros.bag.reader import BagReader
from lie_regulator_ros.bag.recording import RecorderConfigError
from lie_regulator_ros.nodes.recorder_node import Recorder
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
import pytest
import rclpy
from rclpy.qos import DurabilityPolicy
from rclpy.qos import qos_profile_sensor_data
from rclpy.qos import QoSProfile
from rclpy.qos import ReliabilityPolicy
from rclpy.serialization import deserialize_message
from rclpy.serialization import serialize_message
from rosbags.rosbag2 import Reader as RosbagsReader
from rosbags.typesys import get_typestore
from rosbags.typesys import Stores
from sensor_msgs.msg import Imu
from std_msgs.msg import Float64
from std_msgs.msg import String

N = 100
NS = '/lie_regulator'


def _publish_all(pubs, executor):
    """Publish N messages per topic (Imu alternating between its two publishers)."""
    sent = {f'{NS}/f': [], f'{NS}/v': [], f'{NS}/imu': []}
    for i in range(N):
        f = Float64(data=float(i))
        v = Vector3Stamped()
        v.header.frame_id = 'base'
        v.header.stamp.sec = i
        v.vector.z = float(i)
        imu = Imu()
        imu.linear_acceleration.x = float(i)
        pubs['f'].publish(f)
        sent[f'{NS}/f'].append(serialize_message(f))
        # Serialised publish: the recorder must store exactly these bytes (padding included).
        for topic, pub, msg in ((f'{NS}/v', pubs['v'], v),
                                (f'{NS}/imu', pubs['imu_be' if i % 2 else 'imu_rel'], imu)):
            data = serialize_message(msg)
            pub.publish(data)
            sent[topic].append(data)
        executor.spin_once(timeout_sec=0)
    return sent


def test_recorder_in_process(tmp_path, ros_context, executor, spin_until):
    node = rclpy.create_node('publishers', context=ros_context)
    reliable = QoSProfile(depth=N)
    latched = QoSProfile(depth=1, durability=DurabilityPolicy.TRANSIENT_LOCAL)
    pubs = {
        'f': node.create_publisher(Float64, f'{NS}/f', qos_profile_sensor_data),
        'v': node.create_publisher(Vector3Stamped, f'{NS}/v', reliable),
        'imu_be': node.create_publisher(Imu, f'{NS}/imu', qos_profile_sensor_data),
        'imu_rel': node.create_publisher(Imu, f'{NS}/imu', reliable),
        'latched': node.create_publisher(String, f'{NS}/latched', latched),
    }
    pubs['latched'].publish(String(data='published before the recorder started'))
    bag = tmp_path / 'run'
    recorder = Recorder(bag_path=str(bag), poll_period=0.05, context=ros_context)
    executor.add_node(node)
    executor.add_node(recorder)
    topics = {f'{NS}/f', f'{NS}/v', f'{NS}/imu', f'{NS}/latched'}
    try:
        assert spin_until(executor, lambda: topics <= set(recorder.subscribed_topics))
        assert spin_until(executor, lambda: all(
            p.get_subscription_count() >= 1 for p in pubs.values()))
        assert spin_until(executor, lambda: recorder.topic_counts()[f'{NS}/latched'] == 1)
        sent = _publish_all(pubs, executor)
        assert spin_until(executor, lambda: recorder.message_count >= 3 * N + 1)
        meta = recorder.close()
    finally:
        recorder.destroy_node()
        node.destroy_node()
    assert '/rosout' not in recorder.subscribed_topics
    assert meta.message_count == 3 * N + 1

    # rosbags opens the directory and deserialises every message with its type.
    typestore = get_typestore(Stores.ROS2_JAZZY)
    counts, recorded = {}, {}
    with RosbagsReader(bag) as reader:
        for connection, _timestamp, raw in reader.messages():
            assert typestore.deserialize_cdr(raw, connection.msgtype) is not None
            counts[connection.topic] = counts.get(connection.topic, 0) + 1
            recorded.setdefault(connection.topic, []).append(bytes(raw))
        qos_by_topic = {c.topic: c.ext.offered_qos_profiles for c in reader.connections}
        digests = {c.topic: c.digest for c in reader.connections}
    assert counts == {f'{NS}/f': N, f'{NS}/v': N, f'{NS}/imu': N, f'{NS}/latched': 1}
    for topic, payloads in sent.items():
        assert recorded[topic] == payloads, topic  # raw bytes, unchanged
    assert len(qos_by_topic[f'{NS}/imu']) == 2
    assert all(d.startswith('RIHS01_') for d in digests.values())

    # mcap_ros2 decodes every message from the stored schema text alone.
    decoded = {}
    with open(bag / 'run_0.mcap', 'rb') as stream:
        reader = make_reader(stream, decoder_factories=[DecoderFactory()])
        for _schema, channel, _message, msg in reader.iter_decoded_messages():
            decoded.setdefault(channel.topic, []).append(msg)
    assert [m.vector.z for m in decoded[f'{NS}/v']] == [float(i) for i in range(N)]
    assert decoded[f'{NS}/latched'][0].data == 'published before the recorder started'

    # The bare .mcap file opens too, and carries the offered QoS per topic.
    bare = BagReader(bag / 'run_0.mcap')
    assert {t: i.message_count for t, i in bare.topics.items()} == counts
    offers = bare.topics[f'{NS}/f'].offered_qos_profiles
    assert [o['reliability'] for o in offers] == ['best_effort']
    assert sorted(o['reliability'] for o in bare.topics[f'{NS}/imu'].offered_qos_profiles) == \
        ['best_effort', 'reliable']
    assert [o['durability'] for o in bare.topics[f'{NS}/latched'].offered_qos_profiles] == \
        ['transient_local']
    for message in bare.messages():
        assert message.log_time >= message.publish_time > 0


def test_topic_list_selects_topics(tmp_path, ros_context, executor, spin_until):
    node = rclpy.create_node('publishers', context=ros_context)
    keep = node.create_publisher(Float64, f'{NS}/keep', 10)
    node.create_publisher(Float64, f'{NS}/skip', 10)
    recorder = Recorder(bag_path=str(tmp_path / 'b'), topics=[f'{NS}/keep'], poll_period=0.05,
                        compression='none', context=ros_context)
    executor.add_node(node)
    executor.add_node(recorder)
    try:
        assert spin_until(executor, lambda: recorder.subscribed_topics == [f'{NS}/keep'])
        assert spin_until(executor, lambda: keep.get_subscription_count() == 1)
        keep.publish(Float64(data=1.0))
        assert spin_until(executor, lambda: recorder.message_count == 1)
        executor.spin_once(timeout_sec=0.2)
        assert recorder.subscribed_topics == [f'{NS}/keep']
        assert recorder.wants('/clock') and recorder.wants('/diagnostics')
    finally:
        recorder.destroy_node()
        node.destroy_node()
    assert BagReader(tmp_path / 'b').metadata.message_count == 1


@pytest.mark.parametrize('kwargs, name, allowed', [
    ({'compression': 'gzip'}, 'compression', 'lz4, none, zstd'),
    ({'chunk_size': 10}, 'chunk_size', '1024'),
    ({'zstd_level': 0}, 'zstd_level', '[1, 22]'),
    ({'poll_period': 0.0}, 'poll_period', '0.01'),
    ({'topics': ['not/absolute']}, 'topics', 'absolute topic name'),
    ({'start_paused': 'yes'}, 'start_paused', 'true or false'),
])
def test_bad_parameter_refuses_to_start(tmp_path, ros_context, kwargs, name, allowed):
    with pytest.raises(RecorderConfigError) as info:
        Recorder(bag_path=str(tmp_path / 'x'), context=ros_context, **kwargs)
    assert f"'{name}'" in str(info.value) and allowed in str(info.value)
    assert not (tmp_path / 'x').exists()


def test_profile_round_trip_to_rclpy():
    profile = qos_mod.make_profile(reliability='best_effort', durability='transient_local',
                                   depth=5, deadline_ns=qos_mod.INFINITE_NS)
    qos = qos_mod.profile_to_rclpy(profile)
    assert qos.reliability == ReliabilityPolicy.BEST_EFFORT
    assert qos.durability == DurabilityPolicy.TRANSIENT_LOCAL and qos.depth == 5
    back = qos_mod.profile_from_rclpy(qos)
    assert back['reliability'] == 'best_effort' and back['deadline'] == {'sec': 0, 'nsec': 0}


def test_bad_types_never_crash(tmp_path, ros_context, executor, spin_until, monkeypatch):
    from lie_regulator_ros.bag import recording
    from lie_regulator_ros.bag.msgdefs import MessageDefinition
    from lie_regulator_ros.nodes import recorder_node
    real_import = recorder_node.import_message_type
    monkeypatch.setattr(recorder_node, 'import_message_type',
                        lambda t: None if t == 'std_msgs/msg/String' else real_import(t))
    monkeypatch.setattr(recording, 'get_message_definition',
                        lambda t: MessageDefinition(t, '', ''))
    node = rclpy.create_node('publishers', context=ros_context)
    no_bindings = node.create_publisher(String, f'{NS}/no_bindings', 10)
    no_msg_file = node.create_publisher(Float64, f'{NS}/no_msg_file', 10)
    recorder = Recorder(bag_path=str(tmp_path / 'b'), poll_period=0.05, context=ros_context)
    executor.add_node(node)
    executor.add_node(recorder)
    try:
        assert spin_until(executor, lambda: recorder.subscribed_topics == [f'{NS}/no_msg_file'])
        assert spin_until(executor, lambda: no_msg_file.get_subscription_count() == 1)
        no_bindings.publish(String(data='x'))
        no_msg_file.publish(Float64(data=2.0))
        assert spin_until(executor, lambda: recorder.message_count == 1)
        executor.spin_once(timeout_sec=0.1)
    finally:
        recorder.destroy_node()
        node.destroy_node()
    reader = BagReader(tmp_path / 'b')
    assert reader.schema_texts() == {'std_msgs/msg/Float64': ('', '')}
    assert [m.topic for m in reader.messages()] == [f'{NS}/no_msg_file']
    with RosbagsReader(tmp_path / 'b') as rosbags_reader:
        assert [c.msgtype for c in rosbags_reader.connections] == ['std_msgs/msg/Float64']


@pytest.mark.parametrize('kind', ['events', 'multi'])
def test_other_executors(tmp_path, ros_context, spin_until, kind):
    from rclpy.executors import MultiThreadedExecutor
    from rclpy.experimental import EventsExecutor
    executor = (EventsExecutor if kind == 'events' else MultiThreadedExecutor)(
        context=ros_context)
    node = rclpy.create_node('publishers', context=ros_context)
    pub = node.create_publisher(Float64, f'{NS}/f', QoSProfile(depth=500))
    recorder = Recorder(bag_path=str(tmp_path / 'b'), poll_period=0.05, context=ros_context)
    executor.add_node(node)
    executor.add_node(recorder)
    try:
        assert spin_until(executor, lambda: pub.get_subscription_count() == 1)
        for i in range(500):  # the EventsExecutor calls callback((msg, info))
            pub.publish(Float64(data=float(i)))
        assert spin_until(executor, lambda: recorder.message_count == 500)
        recorder.close()
    finally:
        executor.shutdown(timeout_sec=1.0)
        recorder.destroy_node()
        node.destroy_node()
    values = [m.data for m in BagReader(tmp_path / 'b').messages()]
    assert values == [serialize_message(Float64(data=float(i))) for i in range(500)]


@pytest.mark.parametrize('kind', ['single', 'events'])
def test_a_queued_burst_is_recorded_whole_and_in_order(tmp_path, ros_context, spin_until,
                                                       kind):
    """Messages queued while nobody spins are all taken later, one callback per message."""
    from lie_regulator_ros.nodes.process import make_executor
    from rclpy.qos import HistoryPolicy
    executor = make_executor(ros_context, kind)
    node = rclpy.create_node('publishers', context=ros_context)
    keep_all = QoSProfile(depth=1, history=HistoryPolicy.KEEP_ALL)
    pubs = {name: node.create_publisher(Float64, f'{NS}/{name}', keep_all)
            for name in ('a', 'b')}
    recorder = Recorder(bag_path=str(tmp_path / 'b'), poll_period=0.05, context=ros_context)
    executor.add_node(node)
    executor.add_node(recorder)
    count = 2000          # per topic: below Fast DDS's default 5000 unread samples per reader
    sent = {f'{NS}/{name}': [] for name in pubs}
    try:
        assert spin_until(executor, lambda: all(
            p.get_subscription_count() == 1 for p in pubs.values()))
        for i in range(count):                # nothing is taken meanwhile
            for name, pub in pubs.items():
                data = serialize_message(Float64(data=float(i)))
                pub.publish(data)
                sent[f'{NS}/{name}'].append(data)
        assert recorder.message_count == 0
        assert spin_until(executor, lambda: recorder.message_count == 2 * count, timeout=60.0)
        recorder.close()
    finally:
        executor.shutdown(timeout_sec=1.0)
        recorder.destroy_node()
        node.destroy_node()
    reader = BagReader(tmp_path / 'b')
    for topic, payloads in sent.items():
        assert [m.data for m in reader.messages(topics=[topic])] == payloads, topic


def test_tapped_publishers_are_recorded_and_a_foreign_publisher_switches_to_a_subscription(
        tmp_path, ros_context, executor, spin_until):
    """tap=[node]: its topics are recorded in publish; another publisher -> subscription."""
    own = rclpy.create_node('own', context=ros_context)
    other = None
    pub = own.create_publisher(Vector3Stamped, f'{NS}/tapped', QoSProfile(depth=N))
    typed = own.create_publisher(String, f'{NS}/typed', QoSProfile(depth=N))
    recorder = Recorder(bag_path=str(tmp_path / 'bag'), context=ros_context, tap=[own],
                        poll_period=0.05)
    executor.add_node(own)
    executor.add_node(recorder)
    sent = []
    try:
        assert spin_until(executor, lambda: f'{NS}/tapped' in recorder.tapped_topics)
        assert recorder.subscribed_topics == [] and f'{NS}/typed' in recorder.tapped_topics
        for i in range(10):
            v = Vector3Stamped()
            v.vector.x = float(i)
            data = serialize_message(v)
            pub.publish(data)
            sent.append(data)
            typed.publish(String(data=f's{i}'))      # a message object: serialised
        assert recorder.topic_counts() == {f'{NS}/tapped': 10, f'{NS}/typed': 10}
        other = rclpy.create_node('other', context=ros_context)
        pub2 = other.create_publisher(Vector3Stamped, f'{NS}/tapped', QoSProfile(depth=N))
        executor.add_node(other)
        assert spin_until(executor, lambda: f'{NS}/tapped' in recorder.subscribed_topics)
        assert recorder.tapped_topics == [f'{NS}/typed']
        assert spin_until(executor, lambda: recorder._subs[f'{NS}/tapped']
                          .get_publisher_count() == 2)
        for i in range(10, 20):
            v = Vector3Stamped()
            v.vector.x = float(i)
            data = serialize_message(v)
            (pub if i % 2 else pub2).publish(data)
            sent.append(data)
        assert spin_until(executor, lambda: recorder.topic_counts()[f'{NS}/tapped'] == 20)
    finally:
        recorder.close()
        for node in (recorder, own, other):
            if node is not None:
                node.destroy_node()
    recorded = [m.data for m in BagReader(tmp_path / 'bag').messages(topics=[f'{NS}/tapped'])]
    assert sorted(recorded) == sorted(sent)
    strings = [m.data for m in BagReader(tmp_path / 'bag').messages(topics=[f'{NS}/typed'])]
    assert [deserialize_message(d, String).data for d in strings] == [f's{i}' for i in range(10)]
    assert 'publish' not in vars(typed)            # the tap is removed on close


def test_pause_and_resume_write_nothing_while_paused(tmp_path, ros_context, executor,
                                                     spin_until):
    """pause(): taps are removed and subscriptions drop; resume() records again."""
    own = rclpy.create_node('own', context=ros_context)
    other = rclpy.create_node('other', context=ros_context)
    tapped = own.create_publisher(Vector3Stamped, f'{NS}/tapped', QoSProfile(depth=N))
    foreign = other.create_publisher(Vector3Stamped, f'{NS}/subscribed', QoSProfile(depth=N))
    recorder = Recorder(bag_path=str(tmp_path / 'bag'), context=ros_context, tap=[own],
                        poll_period=0.05)
    for node in (own, other, recorder):
        executor.add_node(node)
    topics = (f'{NS}/tapped', f'{NS}/subscribed')

    def send(first: int, last: int) -> None:
        for i in range(first, last):
            v = Vector3Stamped()
            v.vector.x = float(i)
            tapped.publish(serialize_message(v))
            foreign.publish(serialize_message(v))

    try:
        assert spin_until(executor, lambda: recorder.tapped_topics == [topics[0]]
                          and topics[1] in recorder.subscribed_topics)
        assert spin_until(executor, lambda: recorder._subs[topics[1]].get_publisher_count())
        send(0, 5)
        assert spin_until(executor, lambda: recorder.topic_counts().get(topics[1]) == 5)
        recorder.pause()
        assert recorder.paused and 'publish' not in vars(tapped)    # the plain publish
        send(5, 10)
        assert spin_until(executor, lambda: recorder.skipped_while_paused == 5)
        recorder.resume()
        assert not recorder.paused and 'publish' in vars(tapped)
        send(10, 15)
        assert spin_until(executor, lambda: recorder.topic_counts().get(topics[1]) == 10)
        assert recorder.topic_counts() == {topics[0]: 10, topics[1]: 10}
    finally:
        recorder.close()
        recorder.resume()                   # once closed: nothing to resume
        assert 'publish' not in vars(tapped)
        for node in (recorder, own, other):
            node.destroy_node()
    for topic in topics:
        xs = [deserialize_message(m.data, Vector3Stamped).vector.x
              for m in BagReader(tmp_path / 'bag').messages(topics=[topic])]
        assert xs == [float(i) for i in list(range(5)) + list(range(10, 15))], topic


def test_start_paused_and_the_set_paused_service(tmp_path, ros_context, executor, spin_until):
    """start_paused: nothing is written until ~/set_paused (std_srvs/SetBool) resumes."""
    from std_srvs.srv import SetBool
    own = rclpy.create_node('own', context=ros_context)
    pub = own.create_publisher(Vector3Stamped, f'{NS}/tapped', QoSProfile(depth=N))
    recorder = Recorder(bag_path=str(tmp_path / 'bag'), context=ros_context, tap=[own],
                        poll_period=0.05, start_paused=True)
    client = own.create_client(SetBool, '/recorder/set_paused')
    for node in (own, recorder):
        executor.add_node(node)

    def call(data: bool):
        future = client.call_async(SetBool.Request(data=data))
        assert spin_until(executor, future.done)
        return future.result()

    try:
        assert recorder.paused
        assert spin_until(executor, lambda: recorder.tapped_topics == [f'{NS}/tapped'])
        assert 'publish' not in vars(pub)               # tapped, but paused from the start
        assert spin_until(executor, lambda: client.wait_for_service(timeout_sec=0.0))
        pub.publish(serialize_message(Vector3Stamped()))
        reply = call(False)
        assert (reply.success, reply.message) == (True, 'recording') and not recorder.paused
        pub.publish(serialize_message(Vector3Stamped()))
        reply = call(True)
        assert (reply.success, reply.message) == (True, 'paused') and recorder.paused
        pub.publish(serialize_message(Vector3Stamped()))
        assert recorder.topic_counts() == {f'{NS}/tapped': 1}
        recorder.close()
        reply = call(False)
        assert (reply.success, reply.message) == (False, 'the bag is closed')
    finally:
        recorder.close()
        own.destroy_client(client)
        for node in (recorder, own):
            node.destroy_node()
