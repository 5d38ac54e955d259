"""
The demo's bag: third-party readers, per-topic counts, plots and open-loop replay.

One short closed-loop demo (5 s simulated, 500 steps, recorded in process) is shared by
the tests of this module. While it runs every ``Publisher.publish`` call is counted per
topic, so "nothing is lost" is checked against what the nodes actually published, not
against an expectation.
"""

import argparse
import collections
import contextlib
import io
import os
from pathlib import Path
import signal
import subprocess
import sys
import time

from lie_regulator_ros.bag.loopbag import SCENARIO_KEY
from lie_regulator_ros.bag.reader import BagReader
from lie_regulator_ros.bag.writer import BagWriter
from lie_regulator_ros.config import load_scenario
from lie_regulator_ros.nodes import demo
from lie_regulator_ros.sim.closed_loop import simulate
from lie_regulator_ros.tools.bag_cli import main as cli_main
from lie_regulator_ros.tools.bag_plot import bag_metrics
from lie_regulator_ros.tools.bag_plot import plot_bag
from lie_regulator_ros.tools.open_loop import replay_regulator
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
import numpy as np
import pytest
from rclpy.publisher import Publisher
from rosbags.rosbag2 import Reader as RosbagsReader
from rosbags.typesys import get_typestore
from rosbags.typesys import Stores

REPO = Path(__file__).resolve().parents[2]
CONFIG = REPO / 'config' / 'paper_so3_backstepping.yaml'
DURATION = 5.0
STEPS = 500
PER_STEP = ('/clock', '/command/torque', '/ground_truth/attitude', '/imu',
            '/measurements/direction_0', '/measurements/direction_1',
            '/reference/acceleration', '/reference/attitude', '/reference/direction_0',
            '/reference/direction_1', '/reference/velocity', '/regulator/internal_model',
            '/regulator/metrics')
NOT_RECORDED = ('/rosout', '/parameter_events')


@pytest.fixture(scope='module')
def demo_run(tmp_path_factory):
    """Run ``lie-regulator demo --duration 5`` in process; return (bag, published, output)."""
    from conftest import next_domain_id     # test/conftest.py (rootdir conftest module)
    run_dir = tmp_path_factory.mktemp('demo') / 'run'
    published = collections.Counter()
    real_publish = Publisher.publish

    def counting_publish(self, msg):
        published[self.topic_name] += 1
        return real_publish(self, msg)

    args = argparse.Namespace(config=str(CONFIG), duration=DURATION, out=str(run_dir),
                              no_record=False, executor='events', domain_id=next_domain_id(),
                              no_plots=True)
    out = io.StringIO()
    with pytest.MonkeyPatch.context() as mp, contextlib.redirect_stdout(out):
        mp.setattr(Publisher, 'publish', counting_publish)
        code = demo.run(args)
    assert code == 0, out.getvalue()
    for topic in NOT_RECORDED:
        published.pop(topic, None)
    return run_dir / 'bag', dict(published), out.getvalue()


def test_demo_bag_opens_in_third_party_readers_and_loses_nothing(demo_run):
    bag, published, output = demo_run
    assert f'{bag} (' in output                       # the demo prints the bag path
    assert 'watchdog re-publications   0' in output
    # Every per-step topic was published once per step 0..500; /diagnostics once a second.
    assert {t: published[t] for t in PER_STEP} == {t: STEPS + 1 for t in PER_STEP}
    assert published['/diagnostics'] == int(DURATION) + 1

    # rosbags (its rosbag2 reader) opens the directory and deserialises every message.
    typestore = get_typestore(Stores.ROS2_JAZZY)
    counts = collections.Counter()
    stamps = []
    with RosbagsReader(bag) as reader:
        for connection, _timestamp, raw in reader.messages():
            msg = typestore.deserialize_cdr(raw, connection.msgtype)
            counts[connection.topic] += 1
            if connection.topic == '/ground_truth/attitude':
                stamps.append(msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec)
    assert dict(counts) == published          # nothing lost, nothing extra, per topic
    assert stamps == [10**9 + k * 10**7 for k in range(STEPS + 1)]

    # mcap-ros2-support decodes the same file from the schema text alone.
    decoded = collections.Counter()
    with open(bag / 'bag_0.mcap', 'rb') as stream:
        for schema, channel, _message, msg in make_reader(
                stream, decoder_factories=[DecoderFactory()]).iter_decoded_messages():
            assert schema.encoding == 'ros2msg' and channel.message_encoding == 'cdr'
            decoded[channel.topic] += 1
            if channel.topic == '/imu':
                assert msg.orientation_covariance[0] == -1.0
    assert dict(decoded) == published

    meta = BagReader(bag).metadata
    assert meta.message_count == sum(published.values())
    assert meta.custom_data[SCENARIO_KEY] == CONFIG.read_text()


def test_plot_from_the_bag_equals_the_simulator(demo_run, tmp_path, capsys):
    bag, _published, _output = demo_run
    data = bag_metrics(bag)
    sim = simulate(load_scenario(CONFIG), mode='sampled', duration=DURATION)
    np.testing.assert_allclose(data.t, sim.t, atol=1e-12)
    for key in ('attitude_error', 'rate_error', 'internal_model_error'):
        np.testing.assert_allclose(data.metrics[key], sim.metrics[key], atol=1e-9, rtol=0,
                                   err_msg=key)
    paths, _ = plot_bag(bag, tmp_path / 'plots', zoom_after=3.0)
    assert [p.name for p in paths] == ['paper_so3_backstepping_bag_errors.png',
                                       'paper_so3_backstepping_bag_errors_zoom.png']
    assert all(p.stat().st_size > 10_000 for p in paths)
    assert cli_main(['plot', str(bag), '--out', str(tmp_path / 'cli')]) == 0
    out = capsys.readouterr().out
    assert '501 steps' in out and 'bag custom_data' in out
    assert (tmp_path / 'cli' / 'paper_so3_backstepping_bag_errors.png').is_file()


def _topic_bytes(bag, topic):
    return [m.data for m in BagReader(bag).messages([topic])]


def test_open_loop_replay_reproduces_the_recorded_commands(demo_run, ros_domain_id, tmp_path):
    bag, published, _output = demo_run
    report = replay_regulator(bag, domain_id=ros_domain_id, out=tmp_path / 'regenerated')
    assert report.steps_fed == STEPS + 1 and report.missing_commands == 0
    assert report.identical, report.summary()
    for topic in ('/command/torque', '/regulator/internal_model', '/regulator/metrics'):
        assert report.topics[topic].identical == STEPS + 1, report.summary()
    assert report.topics['/diagnostics'].identical == published['/diagnostics']
    assert report.command.max_abs == 0.0
    # Independently of the report: the regenerated bag holds the recorded bytes, step by step.
    for topic in ('/command/torque', '/regulator/metrics', '/regulator/internal_model'):
        assert _topic_bytes(tmp_path / 'regenerated', topic) == _topic_bytes(bag, topic)
    assert _topic_bytes(tmp_path / 'regenerated', '/imu') == _topic_bytes(bag, '/imu')


def test_open_loop_retuning_changes_the_commands(demo_run, ros_domain_id):
    bag, _published, _output = demo_run
    report = replay_regulator(bag, parameters={'k_p': 3.0}, domain_id=ros_domain_id)
    assert not report.identical
    cmd = report.topics['/command/torque']
    assert cmd.compared == STEPS + 1 and cmd.identical < cmd.compared
    d = report.command
    assert d.steps == STEPS + 1 and 0.1 < d.max_abs < 10 * d.recorded_peak
    assert 0 < d.rms <= d.max_abs
    text = report.summary()
    assert 'k_p=3.0' in text and 'command change' in text and 'N m' in text


def test_replay_regulator_cli(demo_run, ros_domain_id, capsys):
    bag, _published, _output = demo_run
    common = ['--domain-id', str(ros_domain_id), '--quiet', '--check']
    assert cli_main(['replay-regulator', str(bag), '--params-file', str(CONFIG)]
                    + common) == 0
    assert 'every regulator output reproduced byte for byte' in capsys.readouterr().out
    assert cli_main(['replay-regulator', str(bag), '-p', 'k_p=3', '--max-steps', '50']
                    + common) == 1
    out = capsys.readouterr().out
    assert '50 steps fed' in out and 'outputs differ' in out
    assert cli_main(['replay-regulator', str(bag), '-p', 'k_p=-1'] + common) == 2
    assert 'k_p' in capsys.readouterr().err


def test_replay_regulator_needs_a_scenario(tmp_path, capsys):
    with BagWriter(tmp_path / 'foreign') as writer:
        writer.add_topic('/imu', 'sensor_msgs/msg/Imu')
    assert cli_main(['replay-regulator', str(tmp_path / 'foreign'), '--quiet']) == 2
    assert '--params-file' in capsys.readouterr().err


def _demo_process(args, cwd, env):
    env = dict(env)
    env.pop('_ROS_WHEELS_BOOTSTRAP_COMPLETE', None)
    return subprocess.Popen([str(Path(sys.executable).parent / 'lie-regulator'), 'demo',
                             str(CONFIG), *args], cwd=cwd, env=env, stdin=subprocess.DEVNULL,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)


def test_demo_records_into_runs_timestamp_by_default(tmp_path, ros_env):
    proc = _demo_process(['--duration', '1', '--no-plots'], tmp_path, ros_env)
    out, _ = proc.communicate(timeout=120)
    assert proc.returncode == 0, out
    bags = list((tmp_path / 'runs').glob('*/bag'))
    assert len(bags) == 1, out
    stamp = bags[0].parent.name
    assert len(stamp) == 16 and stamp.endswith('Z') and stamp[8] == 'T', stamp
    assert f'runs/{stamp}/bag (' in out
    assert BagReader(bags[0]).complete


@pytest.mark.slow
@pytest.mark.parametrize('sig, code', [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
def test_signal_during_demo_recording_leaves_a_complete_bag(tmp_path, ros_env, sig, code):
    proc = _demo_process(['--out', str(tmp_path / 'run'), '--no-plots'], tmp_path, ros_env)
    lines = []
    deadline = time.monotonic() + 60.0
    try:
        for line in proc.stdout:             # the first progress line: 10 % = 4000 steps
            lines.append(line)
            if line.startswith('demo: t =') or time.monotonic() > deadline:
                break
        proc.send_signal(sig)
        out, _ = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(timeout=10)
    out = ''.join(lines) + out
    assert proc.returncode == code, out
    assert '(interrupted)' in out and 'Exception' not in out
    bag = tmp_path / 'run' / 'bag'
    reader = BagReader(bag)
    assert reader.complete and reader.metadata_source == 'metadata.yaml'
    typestore = get_typestore(Stores.ROS2_JAZZY)
    counts = collections.Counter()
    with RosbagsReader(bag) as rosbags_reader:
        for connection, _timestamp, raw in rosbags_reader.messages():
            typestore.deserialize_cdr(raw, connection.msgtype)
            counts[connection.topic] += 1
    assert set(PER_STEP) <= set(counts)
    per_step = [counts[t] for t in PER_STEP]
    assert min(per_step) >= 4000 and max(per_step) - min(per_step) <= 1, counts
    assert sum(counts.values()) == reader.metadata.message_count
    assert os.path.getsize(bag / 'bag_0.mcap') > 100_000


@pytest.mark.slow
def test_kill9_during_demo_recording_then_bag_recover(tmp_path, ros_env, capsys):
    proc = _demo_process(['--out', str(tmp_path / 'run'), '--no-plots'], tmp_path, ros_env)
    try:
        for line in proc.stdout:       # the progress line at 20 % (t >= 80 s), ~ 10 s of bag
            if line.startswith('demo: t =') and float(line.split()[3]) >= 80.0:
                break
        proc.kill()
        proc.wait(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(timeout=10)
    assert proc.returncode == -signal.SIGKILL
    bag = tmp_path / 'run' / 'bag'
    assert not (bag / 'metadata.yaml').exists()
    reader = BagReader(bag)                      # readable as it is: the flushed chunks
    assert not reader.complete
    before = collections.Counter(m.topic for m in reader.messages())
    assert min(before[t] for t in PER_STEP) >= 4000, before
    assert cli_main(['bag-recover', str(bag)]) == 0
    assert 'rewritten' in capsys.readouterr().out
    recovered = BagReader(bag)
    assert recovered.complete and recovered.metadata_source == 'metadata.yaml'
    with RosbagsReader(bag) as rosbags_reader:
        counts = collections.Counter(c.topic for c, _t, _raw in rosbags_reader.messages())
    assert counts == before
    per_step = [counts[t] for t in PER_STEP]
    assert max(per_step) - min(per_step) <= 1, counts
