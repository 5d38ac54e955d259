"""BagWriter, metadata.yaml, reader, info and crash recovery (ROS-free)."""

import json
import os
from pathlib import Path

from lie_regulator_ros.bag import qos as qos_mod
from lie_regulator_ros.bag import yamlfmt
from lie_regulator_ros.bag.cli import main as cli_main
from lie_regulator_ros.bag.info import bag_info
from lie_regulator_ros.bag.info import format_bag_info
from lie_regulator_ros.bag.metadata import BagMetadata
from lie_regulator_ros.bag.reader import BagError
from lie_regulator_ros.bag.reader import BagReader
from lie_regulator_ros.bag.reader import read_messages
from lie_regulator_ros.bag.recover import recover_bag
from lie_regulator_ros.bag.writer import BagWriter
from lie_regulator_ros.bag.writer import BATCH_MESSAGES
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
import pytest
from rosbags.rosbag2 import Reader as RosbagsReader
from rosbags.typesys import get_typestore
from rosbags.typesys import Stores
import yaml

TYPESTORE = get_typestore(Stores.ROS2_JAZZY)
T0 = 1_700_000_000_000_000_000
HASH = 'RIHS01_' + '0' * 64
BEST_EFFORT = qos_mod.make_profile(
    history='unknown', depth=0, reliability='best_effort', deadline_ns=qos_mod.INFINITE_NS,
    lifespan_ns=qos_mod.INFINITE_NS, liveliness='automatic',
    liveliness_lease_duration_ns=qos_mod.INFINITE_NS)
RELIABLE = dict(BEST_EFFORT, reliability='reliable')


def _cdr(type_name: str, **fields) -> bytes:
    cls = TYPESTORE.types[type_name]
    return bytes(TYPESTORE.serialize_cdr(_build(type_name, cls, fields), type_name))


def _build(type_name, cls, fields):
    defaults = {
        'std_msgs/msg/Float64': lambda: cls(data=0.0),
        'geometry_msgs/msg/Vector3Stamped': lambda: cls(header=_header(), vector=_vec()),
        'geometry_msgs/msg/WrenchStamped': lambda: cls(
            header=_header(), wrench=TYPESTORE.types['geometry_msgs/msg/Wrench'](
                force=_vec(), torque=_vec())),
    }
    msg = defaults[type_name]()
    for key, value in fields.items():
        setattr(msg, key, value)
    return msg


def _header(sec=1, frame='base'):
    return TYPESTORE.types['std_msgs/msg/Header'](
        stamp=TYPESTORE.types['builtin_interfaces/msg/Time'](sec=sec, nanosec=2), frame_id=frame)


def _vec(x=1.0, y=2.0, z=3.0):
    return TYPESTORE.types['geometry_msgs/msg/Vector3'](x=x, y=y, z=z)


def _write_bag(path: Path, count: int = 50, **kwargs) -> dict:
    """Write /f (Float64), /v (Vector3Stamped), /w (WrenchStamped); return the payloads."""
    payloads = {'/f': [], '/v': [], '/w': []}
    with BagWriter(path, **kwargs) as bag:
        bag.add_topic('/f', 'std_msgs/msg/Float64', [BEST_EFFORT], HASH)
        bag.add_topic('/v', 'geometry_msgs/msg/Vector3Stamped', [RELIABLE, RELIABLE])
        bag.add_topic('/w', 'geometry_msgs/msg/WrenchStamped', [])
        for i in range(count):
            t = T0 + i * 10_000_000
            items = [('/f', _cdr('std_msgs/msg/Float64', data=float(i))),
                     ('/v', _cdr('geometry_msgs/msg/Vector3Stamped', vector=_vec(z=i))),
                     ('/w', _cdr('geometry_msgs/msg/WrenchStamped'))]
            for k, (topic, data) in enumerate(items):
                bag.write(topic, data, log_time=t + k, publish_time=t - 1000)
                payloads[topic].append(data)
    return payloads


def test_metadata_yaml_layout(tmp_path):
    bag = tmp_path / 'demo'
    _write_bag(bag, count=10)
    assert sorted(os.listdir(bag)) == ['demo_0.mcap', 'metadata.yaml']
    text = (bag / 'metadata.yaml').read_text()
    data = yaml.safe_load(text)
    assert list(data) == ['rosbag2_bagfile_information']
    info = data['rosbag2_bagfile_information']
    assert list(info) == [
        'version', 'storage_identifier', 'duration', 'starting_time', 'message_count',
        'topics_with_message_count', 'compression_format', 'compression_mode',
        'relative_file_paths', 'files', 'custom_data', 'ros_distro']
    assert info['version'] == 9
    assert info['storage_identifier'] == 'mcap'
    assert info['starting_time'] == {'nanoseconds_since_epoch': T0}
    assert info['duration'] == {'nanoseconds': 9 * 10_000_000 + 2}
    assert info['message_count'] == 30
    assert (info['compression_format'], info['compression_mode']) == ('', '')
    assert info['relative_file_paths'] == ['demo_0.mcap']
    assert info['files'] == [{'path': 'demo_0.mcap',
                              'starting_time': {'nanoseconds_since_epoch': T0},
                              'duration': {'nanoseconds': 9 * 10_000_000 + 2},
                              'message_count': 30}]
    assert info['custom_data'] is None and info['ros_distro'] == 'jazzy'
    topic = info['topics_with_message_count'][0]
    assert list(topic) == ['topic_metadata', 'message_count']
    assert list(topic['topic_metadata']) == [
        'name', 'type', 'serialization_format', 'offered_qos_profiles', 'type_description_hash']
    assert topic['topic_metadata']['offered_qos_profiles'] == [BEST_EFFORT]
    assert topic['topic_metadata']['type_description_hash'] == HASH
    assert topic['message_count'] == 10
    # yaml-cpp's block style: sequences indented under their key, no trailing newline.
    assert '  topics_with_message_count:\n    - topic_metadata:\n        name: /f\n' in text
    assert '        offered_qos_profiles:\n          - history: unknown\n' in text
    assert '  custom_data: ~\n  ros_distro: jazzy' in text and not text.endswith('\n')
    assert '  compression_format: ""\n' in text
    assert BagMetadata.from_yaml(text).to_yaml() == text


def test_qos_strings_match_rosbag2():
    text = qos_mod.dump_profiles([BEST_EFFORT])
    assert text == (
        '- history: unknown\n  depth: 0\n  reliability: best_effort\n  durability: volatile\n'
        '  deadline:\n    sec: 9223372036\n    nsec: 854775807\n'
        '  lifespan:\n    sec: 9223372036\n    nsec: 854775807\n'
        '  liveliness: automatic\n'
        '  liveliness_lease_duration:\n    sec: 9223372036\n    nsec: 854775807\n'
        '  avoid_ros_namespace_conventions: false')
    assert qos_mod.dump_profiles([]) == '[]'
    assert qos_mod.parse_profiles(text) == [BEST_EFFORT]
    # Metadata version <= 8 stored the policies as integers.
    old = text.replace('unknown', '3').replace('best_effort', '2').replace(
        'volatile', '2').replace('automatic', '1')
    assert qos_mod.parse_profiles(old) == [BEST_EFFORT]
    assert yamlfmt.scalar('') == '""' and yamlfmt.scalar('true') == '"true"'
    assert yamlfmt.scalar('a: b') == '"a: b"' and yamlfmt.scalar('/a/b_c') == '/a/b_c'


def test_qos_adaptation_rules():
    adapted = qos_mod.adapt_request_to_offers([BEST_EFFORT, RELIABLE])
    assert adapted['reliability'] == 'best_effort'
    assert qos_mod.adapt_request_to_offers([RELIABLE])['reliability'] == 'reliable'
    latched = dict(RELIABLE, durability='transient_local')
    assert qos_mod.adapt_request_to_offers([latched])['durability'] == 'transient_local'
    assert qos_mod.adapt_request_to_offers([latched, RELIABLE])['durability'] == 'volatile'
    assert qos_mod.adapt_request_to_offers([], depth=None)['history'] == 'keep_all'
    offer = qos_mod.adapt_offer_to_recorded_offers([latched, latched])
    assert (offer['durability'], offer['history'], offer['depth']) == (
        'transient_local', 'keep_last', 10)
    assert qos_mod.adapt_offer_to_recorded_offers([latched, BEST_EFFORT]) == \
        qos_mod.make_profile()


def test_mcap_records_as_rosbag2_writes_them(tmp_path):
    bag = tmp_path / 'demo'
    _write_bag(bag, count=5)
    with open(bag / 'demo_0.mcap', 'rb') as stream:
        reader = make_reader(stream)
        assert reader.get_header().profile == 'ros2'
        summary = reader.get_summary()
        schemas = {s.name: s for s in summary.schemas.values()}
        assert set(schemas) == {'std_msgs/msg/Float64', 'geometry_msgs/msg/Vector3Stamped',
                                'geometry_msgs/msg/WrenchStamped'}
        assert {s.encoding for s in schemas.values()} == {'ros2msg'}
        wrench = schemas['geometry_msgs/msg/WrenchStamped'].data.decode()
        assert 'MSG: geometry_msgs/Vector3\n' in wrench and 'MSG: std_msgs/Header\n' in wrench
        channels = {c.topic: c for c in summary.channels.values()}
        assert {c.message_encoding for c in channels.values()} == {'cdr'}
        assert set(channels['/f'].metadata) == {'offered_qos_profiles', 'topic_type_hash'}
        assert channels['/f'].metadata['topic_type_hash'] == HASH
        assert qos_mod.parse_profiles(channels['/v'].metadata['offered_qos_profiles']) == \
            [RELIABLE, RELIABLE]
        assert {c.compression for c in summary.chunk_indexes} == {'zstd'}
        assert summary.statistics.message_count == 15
        records = [m for m in reader.iter_metadata() if m.name == 'rosbag2']
        # rosbag2's SequentialWriter calls update_metadata at open and at close.
        assert len(records) == 2
        first = BagMetadata.from_yaml(records[0].metadata['serialized_metadata'])
        last = BagMetadata.from_yaml(records[-1].metadata['serialized_metadata'])
        assert first.message_count == 0 and last.message_count == 15
        assert 'rosbag2_bagfile_information' not in records[-1].metadata['serialized_metadata']
        assert last.to_dict() == BagMetadata.from_yaml(
            (bag / 'metadata.yaml').read_text()).to_dict()


def test_other_tools_read_the_bag(tmp_path):
    bag = tmp_path / 'demo'
    payloads = _write_bag(bag, count=20, compression='lz4', chunk_size=2048)
    counts = {}
    with RosbagsReader(bag) as reader:
        for connection, timestamp, raw in reader.messages():
            msg = TYPESTORE.deserialize_cdr(raw, connection.msgtype)
            assert msg is not None and timestamp >= T0
            counts[connection.topic] = counts.get(connection.topic, 0) + 1
    assert counts == {'/f': 20, '/v': 20, '/w': 20}
    decoded = 0
    with open(bag / 'demo_0.mcap', 'rb') as stream:
        reader = make_reader(stream, decoder_factories=[DecoderFactory()])
        for _schema, channel, _message, msg in reader.iter_decoded_messages():
            if channel.topic == '/v':
                assert msg.vector.z == float(decoded // 1)
                decoded += 1
    assert decoded == 20
    messages = list(read_messages(bag / 'demo_0.mcap', topics=['/w']))
    assert [m.data for m in messages] == payloads['/w']
    assert all(m.publish_time == m.log_time - 1002 for m in messages)


def test_bare_mcap_and_info(tmp_path, capsys):
    bag = tmp_path / 'demo'
    _write_bag(bag, count=7)
    from_dir = bag_info(bag)
    from_file = bag_info(bag / 'demo_0.mcap')
    assert from_dir['metadata_source'] == 'metadata.yaml'
    assert from_file['metadata_source'] == 'mcap'
    for key in ('message_count', 'start_ns', 'end_ns', 'duration_ns', 'topics', 'files',
                'ros_distro', 'storage_identifier'):
        assert from_dir[key] == from_file[key], key
    assert from_file['message_count'] == 21 and from_file['complete']
    text = format_bag_info(from_file)
    assert 'Storage id:        mcap\n' in text and 'Messages:          21\n' in text
    assert 'Topic information: Topic: /f | Type: std_msgs/msg/Float64 | Count: 7 | ' \
        'Serialization Format: cdr\n' in text
    (bag / 'metadata.yaml').unlink()
    assert BagReader(bag).metadata.message_count == 21
    assert cli_main(['bag-info', str(bag), '--json']) == 0
    assert json.loads(capsys.readouterr().out)['message_count'] == 21
    assert cli_main(['bag-info', str(tmp_path / 'missing')]) == 1
    with pytest.raises(BagError):
        BagReader(tmp_path)


def test_unknown_type_recorded_with_empty_schema(tmp_path):
    bag = tmp_path / 'odd'
    with BagWriter(bag) as writer:
        writer.add_topic('/odd', 'no_such_pkg/msg/Thing', [RELIABLE])
        writer.write('/odd', b'\x00\x01\x00\x00\x01\x02', T0)
    schemas = BagReader(bag).schema_texts()
    assert schemas == {'no_such_pkg/msg/Thing': ('', '')}
    with RosbagsReader(bag) as reader:
        assert [c.msgtype for c in reader.connections] == ['no_such_pkg/msg/Thing']
        assert [raw for _c, _t, raw in reader.messages()] == [b'\x00\x01\x00\x00\x01\x02']


def test_writer_refuses_bad_arguments(tmp_path):
    with pytest.raises(ValueError, match='compression'):
        BagWriter(tmp_path / 'a', compression='gzip')
    with pytest.raises(ValueError, match='chunk_size'):
        BagWriter(tmp_path / 'b', chunk_size=10)
    for level in (0, 23, 1.0, True):
        with pytest.raises(ValueError, match=r'zstd_level must be an integer in \[1, 22\]'):
            BagWriter(tmp_path / 'b', zstd_level=level)
    assert not (tmp_path / 'b').exists()
    _write_bag(tmp_path / 'c', count=1)
    with pytest.raises(FileExistsError):
        BagWriter(tmp_path / 'c')
    with BagWriter(tmp_path / 'd') as writer:
        with pytest.raises(KeyError):
            writer.write('/nope', b'', T0)
    with pytest.raises(ValueError, match='closed'):
        writer.write('/nope', b'', T0)


class FakeClock:
    """Monotonic clock that advances only when told."""

    def __init__(self):
        self.now = 0.0

    def __call__(self):
        return self.now


def test_flush_period_bounds_the_loss_and_recover_restores(tmp_path):
    clock = FakeClock()
    bag = tmp_path / 'crash'
    writer = BagWriter(bag, flush_period=1.0, clock=clock, chunk_size=64 * 1024)
    writer.add_topic('/f', 'std_msgs/msg/Float64', [BEST_EFFORT], HASH)
    writer.add_topic('/v', 'geometry_msgs/msg/Vector3Stamped', [RELIABLE])
    payloads = []
    for i in range(30):
        data = _cdr('std_msgs/msg/Float64', data=float(i))
        writer.write('/f', data, T0 + i)
        writer.write('/v', _cdr('geometry_msgs/msg/Vector3Stamped'), T0 + i)
        payloads.append(data)
        if i % 10 == 9:
            clock.now += 1.5
            assert writer.maybe_flush()
    writer.write('/f', b'lost', T0 + 99)  # in memory only: lost with the process
    # Simulate kill -9: the process dies without close(); keep what reached the OS.
    data = (bag / 'crash_0.mcap').read_bytes()
    crashed = tmp_path / 'copy'
    crashed.mkdir()
    (crashed / 'crash_0.mcap').write_bytes(data)
    reader = BagReader(crashed)
    assert not reader.complete
    assert reader.metadata.message_count == 60
    assert [m.data for m in reader.messages(['/f'])] == payloads
    # A torn write in the middle of the last chunk: everything before it is kept.
    (crashed / 'crash_0.mcap').write_bytes(data + b'\x06' + b'\xff' * 20)
    report = recover_bag(crashed)
    assert report.files[0].rewritten and report.files[0].error
    assert report.metadata.message_count == 60
    assert BagReader(crashed).complete
    with RosbagsReader(crashed) as rosbags_reader:
        topics = [c.topic for c, _t, _raw in rosbags_reader.messages()]
        assert topics.count('/f') == 30 and topics.count('/v') == 30
        qos_f = [c for c in rosbags_reader.connections if c.topic == '/f'][0]
        assert qos_f.digest == HASH
    info = yaml.safe_load((crashed / 'metadata.yaml').read_text())
    assert info['rosbag2_bagfile_information']['ros_distro'] == 'jazzy'
    writer.close()


def test_recover_intact_bag_only_reindexes(tmp_path, capsys):
    bag = tmp_path / 'fine'
    _write_bag(bag, count=3)
    before = (bag / 'fine_0.mcap').read_bytes()
    (bag / 'metadata.yaml').unlink()
    assert cli_main(['bag-recover', str(bag)]) == 0
    assert 'intact' in capsys.readouterr().out
    assert (bag / 'fine_0.mcap').read_bytes() == before
    assert BagReader(bag).metadata_source == 'metadata.yaml'
    assert BagReader(bag).metadata.message_count == 9


def test_any_truncation_reads_a_prefix(tmp_path):
    bag = tmp_path / 'cut'
    _write_bag(bag, count=40, chunk_size=1024, flush_period=1e-9)
    data = (bag / 'cut_0.mcap').read_bytes()
    previous = -1
    for cut in range(100, len(data), max(1, len(data) // 37)):
        target = tmp_path / f'at{cut}'
        target.mkdir()
        (target / 'cut_0.mcap').write_bytes(data[:cut])
        count = sum(1 for _ in read_messages(target))
        assert count >= previous
        previous = count
        if cut % 3 == 0:
            assert recover_bag(target).metadata.message_count == count
    assert previous > 100


def _random_messages(n: int = 3000) -> list:
    import random

    rng = random.Random(7)
    messages = []
    for k in range(n):
        topic = rng.choice(['/a', '/b', '/c'])
        log_time = 10**9 + k * 1000 + rng.randint(-5000, 5000)   # not always in order
        data = bytes(rng.randrange(256) for _ in range(rng.randint(0, 300)))
        messages.append((topic, data, log_time, log_time - rng.randint(0, 50), k % 7))
    return messages


def _operations(messages: list) -> list:
    """Return the calls of a run: topics (one added mid-chunk), messages, flushes."""
    ops = [('topic', '/a', 'std_msgs/msg/String'), ('topic', '/b', 'std_msgs/msg/String')]
    for k, (topic, data, log_time, publish_time, seq) in enumerate(messages):
        if k == len(messages) // 2:        # a new topic and a new type in the middle of a chunk
            ops.append(('topic', '/c', 'std_msgs/msg/Float64'))
        if topic == '/c' and k < len(messages) // 2:
            topic = '/a'
        ops.append(('message', topic, data, log_time, publish_time, seq))
    ops.append(('flush',))                 # a flush in the middle of the run
    first = [op for op in ops if op[0] == 'message'][:100]
    ops += [('message', topic, data, log_time + 10**8, publish_time, seq)
            for _, topic, data, log_time, publish_time, seq in first]
    return ops


def _write_ops(bag: Path, ops: list, compression: str, **options) -> BagWriter:
    ticks = iter(range(10**6))
    writer = BagWriter(bag, chunk_size=4096, compression=compression,
                       clock=lambda: float(next(ticks)), flush_period=1e9,
                       mcap_name='run.mcap', **options)
    for op in ops:
        if op[0] == 'topic':
            writer.add_topic(op[1], op[2], [RELIABLE], type_description_hash=HASH)
        elif op[0] == 'message':
            writer.write(*op[1:])
        else:
            writer.flush()
    return writer


def _replay_with_mcap_writer(path: Path, ops: list, compression: str, reference: bytes) -> bytes:
    """Make the same calls on mcap's own Writer (schemas, channels and metadata as stored)."""
    import io
    from mcap.writer import CompressionType
    from mcap.writer import IndexType
    from mcap.writer import Writer

    reader = make_reader(io.BytesIO(reference))
    header, summary = reader.get_header(), reader.get_summary()
    schemas = {s.name: s for s in summary.schemas.values()}
    channels = {c.topic: c for c in summary.channels.values()}
    metadata = [m.metadata for m in reader.iter_metadata()]
    assert len(metadata) == 2                      # at open and at close
    with open(path, 'wb') as stream:
        mcap = Writer(stream, chunk_size=4096, compression={
            'zstd': CompressionType.ZSTD, 'lz4': CompressionType.LZ4,
            'none': CompressionType.NONE}[compression], index_types=IndexType.ALL)
        mcap.start(profile=header.profile, library=header.library)
        mcap.add_metadata('rosbag2', metadata[0])
        schema_ids, channel_ids = {}, {}
        for op in ops:
            if op[0] == 'topic':
                if op[2] not in schema_ids:
                    s = schemas[op[2]]
                    schema_ids[op[2]] = mcap.register_schema(s.name, s.encoding, s.data)
                c = channels[op[1]]
                channel_ids[op[1]] = mcap.register_channel(
                    c.topic, c.message_encoding, schema_ids[op[2]], c.metadata)
            elif op[0] == 'message':
                _, topic, data, log_time, publish_time, seq = op
                mcap.add_message(channel_ids[topic], log_time, data, publish_time, seq)
            else:
                mcap.flush()
        mcap.flush()
        mcap.add_metadata('rosbag2', metadata[1])
        mcap.finish()
    return path.read_bytes()


@pytest.mark.parametrize('compression', ['zstd', 'lz4', 'none'])
def test_the_file_is_mcap_writers_byte_for_byte_at_zstd_level_3(tmp_path, compression):
    """At mcap-python's zstd level the file is what mcap's Writer writes for the same calls."""
    ops = _operations(_random_messages())
    writer = _write_ops(tmp_path / 'ours', ops, compression, zstd_level=3)
    sent = [op for op in ops if op[0] == 'message']
    assert writer.message_count == len(sent) == 3100
    assert writer.topic_counts() == {t: sum(1 for op in sent if op[1] == t)
                                     for t in ('/a', '/b', '/c')}
    writer.close()
    ours = (tmp_path / 'ours' / 'run.mcap').read_bytes()
    assert _replay_with_mcap_writer(tmp_path / 'mcap.mcap', ops, compression, ours) == ours
    with open(tmp_path / 'ours' / 'run.mcap', 'rb') as stream:
        reader = make_reader(stream)
        read = [(c.topic, m.data, m.log_time, m.publish_time, m.sequence)
                for _, c, m in reader.iter_messages(log_time_order=False)]
        assert len(reader.get_summary().chunk_indexes) > 100     # many chunks closed
    assert read == [op[1:] for op in sent]


@pytest.mark.parametrize('compression', ['zstd', 'none'])
def test_zstd_level_1_writes_the_same_records(tmp_path, compression):
    """The default level 1 (rosbag2's) changes only the compressed chunk bytes."""
    import io

    ops = _operations(_random_messages(2000))
    level3 = _write_ops(tmp_path / 'ours3', ops, compression, zstd_level=3)
    level1 = _write_ops(tmp_path / 'ours1', ops, compression)
    assert (level1.zstd_level, level3.zstd_level) == (1, 3)
    files = []
    for writer in (level1, level3):
        writer.close()
        files.append(writer.mcap_path.read_bytes())

    def records(data):
        reader = make_reader(io.BytesIO(data))
        return [(c.topic, m.data, m.log_time, m.publish_time, m.sequence)
                for _, c, m in reader.iter_messages(log_time_order=False)]
    assert (files[0] == files[1]) is (compression == 'none')
    assert records(files[0]) == records(files[1]) and len(records(files[0])) == 2100
    if compression == 'zstd':
        assert len(files[0]) < 1.1 * len(files[1])      # about the same ratio


def test_tap_records_what_is_published(tmp_path):
    """BagWriter.tap: publish is called first, bytes are recorded, the rest goes to fallback."""
    import time

    published, fallback = [], []
    writer = BagWriter(tmp_path / 'bag', chunk_size=2048)
    writer.add_topic('/t', 'std_msgs/msg/String')
    tap = writer.tap('/t', published.append, fallback.append)
    t0 = time.time_ns()
    payloads = [bytes([i % 256]) * (i % 97) for i in range(500)]
    for i, data in enumerate(payloads):
        tap(data)
        if i % 100 == 0:
            tap(str(i))                         # not bytes: fallback only
    t1 = time.time_ns()
    assert published[:2] == [payloads[0], '0'] and len(published) == 505
    assert fallback == ['0', '100', '200', '300', '400']
    assert writer.message_count == 500
    writer.close()
    tap(b'after close')                         # published, not recorded
    assert published[-1] == b'after close' and writer.message_count == 500
    with open(tmp_path / 'bag' / 'bag_0.mcap', 'rb') as stream:
        read = [(m.data, m.log_time, m.publish_time)
                for _, _, m in make_reader(stream).iter_messages(log_time_order=False)]
    assert [d for d, _, _ in read] == payloads
    assert all(t0 <= lt == pt <= t1 for _, lt, pt in read)
    assert [lt for _, lt, _ in read] == sorted(lt for _, lt, _ in read)


def test_out_of_range_fields_are_refused_at_write(tmp_path):
    """A time or sequence the Message record cannot hold raises in write, nothing is queued."""
    with BagWriter(tmp_path / 'bag') as writer:
        writer.add_topic('/t', 'std_msgs/msg/String')
        for kwargs in ({'log_time': 2**64}, {'log_time': T0, 'publish_time': 2**64},
                       {'log_time': T0, 'sequence': 2**32}, {'log_time': T0, 'sequence': -1}):
            with pytest.raises(ValueError, match='uint64 ns and sequence uint32'):
                writer.write('/t', b'x', **kwargs)
        writer.write('/t', b'x', T0, sequence=2**32 - 1)
        assert writer.message_count == 1
    with open(tmp_path / 'bag' / 'bag_0.mcap', 'rb') as stream:
        assert [m.sequence for _, _, m in make_reader(stream).iter_messages()] == [2**32 - 1]


def test_the_flush_period_is_checked_while_writing(tmp_path):
    """Without maybe_flush calls, a chunk reaches the file once flush_period has passed."""
    clock = FakeClock()
    writer = BagWriter(tmp_path / 'bag', flush_period=1.0, clock=clock)
    writer.add_topic('/t', 'std_msgs/msg/String')
    path = writer.mcap_path
    for i in range(BATCH_MESSAGES):
        writer.write('/t', b'early', T0 + i)
    assert sum(1 for _ in read_messages(path)) == 0      # the open chunk is in memory
    clock.now = 1.5
    for i in range(BATCH_MESSAGES):
        writer.write('/t', b'late', T0 + 10**6 + i)
    assert sum(1 for _ in read_messages(path)) == 2 * BATCH_MESSAGES
    writer.close()


def test_concurrent_writers_lose_nothing(tmp_path):
    """Taps, write and channel_writer from several threads, with reads and flushes meanwhile."""
    import threading

    count, threads = 3000, []
    writer = BagWriter(tmp_path / 'bag', chunk_size=4096)
    topics = [f'/t{k}' for k in range(4)]
    for topic in topics:
        writer.add_topic(topic, 'std_msgs/msg/String')
    start = threading.Barrier(len(topics) + 1)

    def produce(k: int) -> None:
        topic = topics[k]
        send = (writer.tap(topic, lambda msg: None, None) if k == 0 else
                writer.channel_writer(topic) if k == 1 else None)
        start.wait()
        for i in range(count):
            data = f'{topic} {i}'.encode()
            if k == 0:
                send(data)
            elif k == 1:
                send(data, T0 + i)
            else:
                writer.write(topic, data, T0 + i)

    for k in range(len(topics)):
        threads.append(threading.Thread(target=produce, args=(k,)))
        threads[-1].start()
    start.wait()
    while any(t.is_alive() for t in threads):
        assert writer.message_count <= len(topics) * count
        writer.flush()
    for thread in threads:
        thread.join()
    assert writer.topic_counts() == {topic: count for topic in topics}
    writer.close()
    for topic in topics:
        payloads = [m.data for m in BagReader(tmp_path / 'bag').messages(topics=[topic])]
        assert payloads == [f'{topic} {i}'.encode() for i in range(count)], topic
