"""BagReader.messages: log-time order as mcap's own ordered reader gives it, topics filtered."""

import random

from hypothesis import given, settings
from hypothesis import strategies as st
from mcap.reader import make_reader
import pytest

from lie_regulator_ros.bag.reader import BagReader
from lie_regulator_ros.bag.writer import BagWriter

TOPICS = ('/a', '/b', '/c')


def _write(path, times, chunk_size):
    with BagWriter(path, chunk_size=chunk_size, compression='none') as bag:
        for topic in TOPICS:
            bag.add_topic(topic, 'std_msgs/msg/Float64')
        for i, (t, k) in enumerate(times):
            bag.write(TOPICS[k], i.to_bytes(8, 'little'), t, t + 1)


def _mcap_order(path, topics=None):
    (mcap_file,) = path.glob('*.mcap')
    with open(mcap_file, 'rb') as stream:
        return [(c.topic, m.log_time, m.data) for _s, c, m in make_reader(stream).iter_messages(
            topics=topics, log_time_order=True)]


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 2**31), st.integers(0, 3000), st.sampled_from([1024, 4096, 65536]))
def test_order_equals_mcap_ordered_reader(tmp_path_factory, seed, jitter, chunk_size):
    """Messages written out of order (overlapping chunks) come back as mcap orders them."""
    rng = random.Random(seed)
    times = [(1000 * i + rng.randint(-jitter, jitter), rng.randrange(3)) for i in range(600)]
    for _ in range(10):                    # a few equal log times (ties keep file order)
        i, j = rng.randrange(600), rng.randrange(600)
        times[j] = (times[i][0], times[j][1])
    path = tmp_path_factory.mktemp('bag') / 'b'
    _write(path, times, chunk_size)
    reader = BagReader(path)
    ours = [(m.topic, m.log_time, m.data) for m in reader.messages()]
    assert ours == _mcap_order(path)
    assert len(ours) == 600
    some = [(m.topic, m.log_time, m.data) for m in reader.messages(['/a', '/c'])]
    assert some == _mcap_order(path, ['/a', '/c'])


def test_chunk_records_cut_or_too_long_raise_bag_error():
    """A chunk whose records do not fit (no CRC to catch it) is an error naming the chunk."""
    import struct

    from mcap.records import Chunk

    from lie_regulator_ros.bag.reader import _chunk_messages, BagError

    good = b'\x05' + struct.pack('<QHIQQ', 22 + 3, 1, 0, 5, 6) + b'abc'
    out = []
    _chunk_messages(Chunk(compression='', data=good + good, message_start_time=5,
                          message_end_time=5, uncompressed_crc=0,
                          uncompressed_size=2 * len(good)), 77, None, out)
    assert out == [(5, 77, 0, 1, 6, b'abc'), (5, 77, 1, 1, 6, b'abc')]
    for data in (good + good[:5], good[:-1], b'\x05' + struct.pack('<Q', 3) + b'abc'):
        chunk = Chunk(compression='', data=data, message_start_time=0, message_end_time=0,
                      uncompressed_crc=0, uncompressed_size=len(data))
        with pytest.raises(BagError, match='chunk at offset 77'):
            _chunk_messages(chunk, 77, None, [])
