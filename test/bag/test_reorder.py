"""The bag writer's reorder window: log-time order in the file, late messages kept."""

import json

from hypothesis import given, settings
from hypothesis import strategies as st
from lie_regulator_ros.bag.cli import main as cli_main
from lie_regulator_ros.bag.info import bag_info
from lie_regulator_ros.bag.info import format_bag_info
from lie_regulator_ros.bag.reader import BagReader
from lie_regulator_ros.bag.reader import log_time_order
from lie_regulator_ros.bag.recording import RecorderConfigError
from lie_regulator_ros.bag.recording import validate_options
from lie_regulator_ros.bag.writer import BagWriter
from lie_regulator_ros.bag.writer import ReorderWindow
from mcap.reader import make_reader
import pytest

WINDOW = 1000
MS = 1_000_000


def _message(log_time, index):
    return (1 + index % 3, log_time, log_time, 0, b'%d' % index)


@settings(max_examples=300, deadline=None)
@given(st.lists(st.tuples(st.integers(0, 5000), st.integers(0, WINDOW - 1)), max_size=200),
       st.lists(st.integers(1, 40), min_size=1, max_size=20))
def test_any_arrival_within_the_window_comes_out_sorted(items, batch_sizes):
    """Message i (log time t_i) arrives at t_i + d_i, d_i < window: the output is sorted."""
    messages = [_message(t, i) for i, (t, _d) in enumerate(items)]
    arrival = [m for _k, m in sorted(zip([t + d for t, d in items], messages),
                                     key=lambda pair: pair[0])]
    window = ReorderWindow(WINDOW)
    out, at, k = [], 0, 0
    while at < len(arrival):
        batch = arrival[at:at + batch_sizes[k % len(batch_sizes)]]
        window.push(batch)
        out += window.release()
        at, k = at + len(batch), k + 1
        assert window.held + len(out) == at
    out += window.release_all()
    assert [m[1] for m in out] == sorted(m[1] for m in messages)
    assert sorted(out) == sorted(messages)
    assert window.late == 0 and window.held == 0


@settings(max_examples=200, deadline=None)
@given(st.lists(st.integers(0, 20 * WINDOW), max_size=150),
       st.lists(st.integers(1, 30), min_size=1, max_size=10))
def test_any_arrival_keeps_every_message_and_counts_the_late_ones(times, batch_sizes):
    """Arbitrary arrival order: nothing lost; backward steps only where a late one came."""
    messages = [_message(t, i) for i, t in enumerate(times)]
    window = ReorderWindow(WINDOW)
    out, at, k, late = [], 0, 0, 0
    while at < len(messages):
        batch = messages[at:at + batch_sizes[k % len(batch_sizes)]]
        late += sum(1 for m in batch if m[1] < window.released_until)
        window.push(list(batch))
        out += window.release()
        at, k = at + len(batch), k + 1
    out += window.release_all()
    assert sorted(out) == sorted(messages)
    assert window.late == late
    back = sum(1 for a, b in zip(out, out[1:]) if b[1] < a[1])
    assert back <= window.late


def test_a_late_message_is_written_counted_and_measured():
    window = ReorderWindow(WINDOW)
    window.push([_message(t, t) for t in (0, 3000, 500, 2500)])
    assert [m[1] for m in window.release()] == [0, 500]       # newest 3000 - window
    window.push([_message(100, 9)])                          # older than 500: late
    assert window.late == 1 and window.worst_late_ns == 400
    assert [m[1] for m in window.release()] == [100]
    assert [m[1] for m in window.release_all()] == [2500, 3000]
    assert window.release_all() == [] and window.held == 0


def test_release_by_the_clock_and_ties_in_arrival_order():
    window = ReorderWindow(WINDOW)
    window.push([_message(10, 0), _message(10, 1)])
    assert window.release() == []                         # only 10 seen: within the window
    assert window.release(now_ns=10 + WINDOW - 1) == []
    assert [m[4] for m in window.release(now_ns=10 + WINDOW)] == [b'0', b'1']
    with pytest.raises(ValueError, match='window_ns'):
        ReorderWindow(-1)


def _unordered_bag(path, reorder_window, **kwargs):
    """Two topics whose messages arrive up to 200 ms late (one is 2 s late)."""
    writer = BagWriter(path, chunk_size=1024, compression='none',
                       reorder_window=reorder_window, **kwargs)
    writer.add_topic('/a', 'std_msgs/msg/Float64')
    writer.add_topic('/b', 'std_msgs/msg/Float64')
    sent = {'/a': [], '/b': []}
    for k in range(300):
        for topic, delay in (('/a', 0), ('/b', 200 * MS)):
            t = 1_000_000 * MS + k * 10 * MS - delay
            data = bytes(8) + k.to_bytes(4, 'little')
            writer.write(topic, data, t)
            sent[topic].append((t, data))
    writer.write('/a', bytes(12), 1_000_000 * MS)      # 3 s behind the newest: late
    sent['/a'].append((1_000_000 * MS, bytes(12)))
    return writer, sent


def test_writer_puts_the_file_in_log_time_order(tmp_path, capsys):
    writer, sent = _unordered_bag(tmp_path / 'w', 0.5)
    assert writer.message_count == 601                  # held ones are counted
    assert writer.topic_counts() == {'/a': 301, '/b': 300}
    writer.close()
    # Late by what was already written when it came (batches of 256 reach the window).
    assert writer.late_messages == 1 and 0 < writer.worst_late_ns <= 2990 * MS
    assert 'late' in writer.late_report()
    order = bag_info(tmp_path / 'w')['log_time_order']
    assert order['messages'] == 601 and order['chunks'] > 5
    assert order['backward_steps'] == 1                  # the late message, nothing else
    assert order['worst_step_back_ns'] == writer.worst_late_ns
    assert order['overlapping_chunks'] <= 1
    reader = BagReader(tmp_path / 'w')
    for topic, items in sent.items():                    # every message kept
        assert sorted((m.log_time, m.data) for m in reader.messages([topic])) == sorted(items)
    with open(tmp_path / 'w' / 'w_0.mcap', 'rb') as stream:   # mcap's own reader agrees
        summary = make_reader(stream).get_summary()
    assert summary.statistics.message_count == 601

    unordered, _ = _unordered_bag(tmp_path / 'u', 0.0)
    unordered.close()
    info = bag_info(tmp_path / 'u')
    assert info['log_time_order']['backward_steps'] >= 299
    assert info['log_time_order']['overlapping_chunks'] >= 5
    text = format_bag_info(info)
    assert 'Log-time order:    ' in text and 'chunks overlap an earlier one' in text
    assert cli_main(['bag-info', str(tmp_path / 'u'), '--json']) == 0
    assert json.loads(capsys.readouterr().out)['log_time_order']['chunks'] == \
        info['log_time_order']['chunks']
    assert bag_info(tmp_path / 'u', order=False)['log_time_order'] is None


def test_an_idle_recording_reaches_the_file_through_the_log_clock(tmp_path):
    """maybe_flush: when nothing newer arrives, the log clock releases the held messages."""
    now = {'mono': 0.0, 'log': 5 * 10**9}
    writer = BagWriter(tmp_path / 'i', flush_period=1.0, reorder_window=0.5,
                       clock=lambda: now['mono'], log_clock=lambda: now['log'])
    writer.add_topic('/x', 'std_msgs/msg/Float64')
    writer.write('/x', bytes(12), 5 * 10**9)
    assert writer.held_messages == 1
    now['mono'] = 1.0
    assert writer.maybe_flush()                 # busy: the newest log time just advanced
    assert writer.held_messages == 1
    now['mono'], now['log'] = 2.0, 5 * 10**9 + 6 * 10**8
    assert writer.maybe_flush()                 # idle: the clock is the window past it
    assert writer.held_messages == 0
    assert len(list(BagReader(tmp_path / 'i').messages())) == 1     # in the file, unclosed
    writer.close()


def test_explicit_flush_writes_what_the_window_holds(tmp_path):
    writer = BagWriter(tmp_path / 'f', reorder_window=10.0)
    writer.add_topic('/x', 'std_msgs/msg/Float64')
    writer.write('/x', bytes(12), 10**9)
    writer.flush()
    assert writer.held_messages == 0
    assert len(list(BagReader(tmp_path / 'f').messages())) == 1
    writer.close()


@pytest.mark.parametrize('value', [-0.1, 10.5, True, 'x'])
def test_bad_reorder_window_is_refused(tmp_path, value):
    with pytest.raises(ValueError, match=r'reorder_window must be in \[0, 10\] s'):
        BagWriter(tmp_path / 'x', reorder_window=value)
    assert not (tmp_path / 'x').exists()


def test_reorder_window_option_range():
    assert validate_options({})['reorder_window'] == 0.5
    assert validate_options({'reorder_window': 0.0})['reorder_window'] == 0.0
    with pytest.raises(RecorderConfigError, match=r"'reorder_window'.*\[0.0, 10.0\]"):
        validate_options({'reorder_window': 11.0})


def test_order_of_a_cut_file_is_read_up_to_the_cut(tmp_path):
    writer, _ = _unordered_bag(tmp_path / 'c', 0.0)
    writer.flush()
    path = tmp_path / 'c' / 'c_0.mcap'
    data = path.read_bytes()
    path.write_bytes(data[:len(data) - 300])      # unclosed and cut inside the last chunk
    order = log_time_order(path)
    assert 0 < order.messages < 601 and order.backward_steps > 0
