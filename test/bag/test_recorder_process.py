"""recorder_node as a separate process: SIGINT/SIGTERM finalise, kill -9 + bag-recover."""

import os
import queue
import signal
import subprocess
import sys
import threading
import time

from lie_regulator_ros.bag.cli import main as cli_main
from lie_regulator_ros.bag.reader import BagReader
import pytest
import rclpy
from rclpy.qos import QoSProfile
from rclpy.serialization import serialize_message
from rosbags.rosbag2 import Reader as RosbagsReader
from std_msgs.msg import Float64

pytestmark = pytest.mark.slow
TOPIC = '/lie_regulator/proc'
N = 200


class RecorderProcess:
    """``python -m lie_regulator_ros.nodes.recorder_node`` with its stderr lines in a queue."""

    def __init__(self, env, *args):
        env = dict(env)
        # Let the venv's bootstrapper re-execute the interpreter (same pid, via execve), as
        # it does for a console script started from a plain shell.
        env.pop('_ROS_WHEELS_BOOTSTRAP_COMPLETE', None)
        self.proc = subprocess.Popen(
            [sys.executable, '-m', 'lie_regulator_ros.nodes.recorder_node', *args],
            env=env, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
            text=True)
        self.lines = queue.Queue()
        self.log = []
        threading.Thread(target=self._pump, daemon=True).start()

    def _pump(self):
        for line in self.proc.stdout:
            self.lines.put(line)

    def wait_for(self, text, timeout=20.0):
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            try:
                line = self.lines.get(timeout=0.1)
            except queue.Empty:
                if self.proc.poll() is not None and self.lines.empty():
                    break
                continue
            self.log.append(line)
            if text in line:
                return True
        return False

    def stop(self, sig, timeout=15.0):
        self.proc.send_signal(sig)
        try:
            return self.proc.wait(timeout=timeout)
        finally:
            if self.proc.poll() is None:
                self.proc.kill()
                self.proc.wait(timeout=5)

    def output(self):
        while not self.lines.empty():
            self.log.append(self.lines.get())
        return ''.join(self.log)


def _publish(ros_domain_id, proc, bag, count=N):
    """
    Publish ``count`` reliable Float64 once the recorder subscribed; return the bytes.

    The publisher stays alive until the bag being written (chunks flushed every
    flush_period) holds them all: a writer destroyed earlier takes its unsent samples along.
    """
    context = rclpy.Context()
    rclpy.init(context=context, domain_id=ros_domain_id)
    node = rclpy.create_node('proc_publisher', context=context)
    sent = []
    try:
        pub = node.create_publisher(Float64, TOPIC, QoSProfile(depth=count))
        assert proc.wait_for(f"Subscribed to topic '{TOPIC}'"), proc.output()
        deadline = time.monotonic() + 20.0
        while pub.get_subscription_count() < 1 and time.monotonic() < deadline:
            time.sleep(0.02)
        assert pub.get_subscription_count() >= 1
        for i in range(count):
            data = serialize_message(Float64(data=float(i)))
            pub.publish(data)
            sent.append(data)
        seen = _wait_recorded(bag, count)
        assert seen == count, (seen, proc.output())  # readable while being recorded
    finally:
        node.destroy_node()
        rclpy.try_shutdown(context=context)
    return sent


def _wait_recorded(bag, count, timeout=15.0):
    """Poll the bag being written (chunks flushed every flush_period) until it has ``count``."""
    deadline = time.monotonic() + timeout
    seen = -1
    while time.monotonic() < deadline:
        seen = sum(1 for m in BagReader(bag).messages([TOPIC]))
        if seen >= count:
            return seen
        time.sleep(0.05)
    return seen


def _start(tmp_path, ros_env):
    bag = tmp_path / 'bag'
    proc = RecorderProcess(ros_env, '-o', str(bag), '--ros-args', '-p', 'poll_period:=0.05',
                           '-p', 'flush_period:=0.1')
    assert proc.wait_for('Recording to'), proc.output()
    return bag, proc


@pytest.mark.parametrize('sig, count', [(signal.SIGINT, N), (signal.SIGTERM, 2000)])
def test_signal_leaves_a_complete_bag(tmp_path, ros_env, ros_domain_id, sig, count):
    bag, proc = _start(tmp_path, ros_env)
    try:
        sent = _publish(ros_domain_id, proc, bag, count)
    finally:
        code = proc.stop(sig)
    assert code == 0, proc.output()
    assert 'Closed bag' in proc.output()
    assert (bag / 'metadata.yaml').is_file()
    reader = BagReader(bag)
    assert reader.complete and reader.metadata_source == 'metadata.yaml'
    with RosbagsReader(bag) as rosbags_reader:
        recorded = [bytes(raw) for c, _t, raw in rosbags_reader.messages() if c.topic == TOPIC]
    assert recorded == sent


def test_kill9_then_bag_recover(tmp_path, ros_env, ros_domain_id, capsys):
    bag, proc = _start(tmp_path, ros_env)
    try:
        sent = _publish(ros_domain_id, proc, bag)  # waits until flushed chunks hold all N
    finally:
        code = proc.stop(signal.SIGKILL)
    assert code == -signal.SIGKILL
    assert not (bag / 'metadata.yaml').exists()
    reader = BagReader(bag)
    assert not reader.complete
    assert [m.data for m in reader.messages([TOPIC])] == sent
    assert cli_main(['bag-recover', str(bag)]) == 0
    assert 'rewritten' in capsys.readouterr().out
    with RosbagsReader(bag) as rosbags_reader:
        recorded = [bytes(raw) for c, _t, raw in rosbags_reader.messages() if c.topic == TOPIC]
    assert recorded == sent
    assert BagReader(bag).complete


def test_help_and_bad_parameter(tmp_path, ros_env):
    env = dict(ros_env)
    env.pop('_ROS_WHEELS_BOOTSTRAP_COMPLETE', None)
    cmd = [sys.executable, '-m', 'lie_regulator_ros.nodes.recorder_node']
    done = subprocess.run(cmd + ['--help'], env=env, capture_output=True, text=True,
                          timeout=60)
    assert done.returncode == 0 and 'bag_path' in done.stdout and 'Recording' not in done.stderr
    bad = subprocess.run(
        cmd + ['--ros-args', '-p', 'compression:=gzip', '-p', f'bag_path:={tmp_path / "x"}'],
        env=env, capture_output=True, text=True, timeout=60)
    assert bad.returncode == 2
    assert "parameter 'compression'" in bad.stderr and 'zstd' in bad.stderr
    assert not os.path.exists(tmp_path / 'x')


BURST_SCRIPT = """
import sys
from lie_regulator_ros.nodes import recorder_node
from lie_regulator_ros.nodes.process import make_executor
if sys.argv[2] == 'raise':
    recorder_node.configure_fastdds_reader_limits()
import rclpy
from rclpy.qos import QoSProfile
from std_msgs.msg import Float64
context = rclpy.Context()
rclpy.init(context=context)
node = rclpy.create_node('burst', context=context)
pub = node.create_publisher(Float64, '/burst', QoSProfile(depth=10))
recorder = recorder_node.Recorder(bag_path=sys.argv[1], context=context)
executor = make_executor(context)     # recorder_node's default executor
executor.add_node(recorder)
while pub.get_subscription_count() < 1:
    executor.spin_once(timeout_sec=0.05)
for i in range(8000):  # a burst taken by nobody until it is over
    pub.publish(Float64(data=float(i)))
import time
last, quiet = -1, time.monotonic()
while time.monotonic() - quiet < 0.3:
    executor.spin_once(timeout_sec=0.01)
    if recorder.message_count != last:
        last, quiet = recorder.message_count, time.monotonic()
print('recorded', recorder.close().message_count)
recorder.destroy_node()
node.destroy_node()
rclpy.try_shutdown(context=context)
"""


@pytest.mark.parametrize('mode', ['raise', 'default'])
def test_burst_beyond_fastdds_reader_limit(tmp_path, ros_env, mode):
    env = dict(ros_env)
    env.pop('FASTRTPS_DEFAULT_PROFILES_FILE', None)
    done = subprocess.run([sys.executable, '-c', BURST_SCRIPT, str(tmp_path / 'b'), mode],
                          env=env, capture_output=True, text=True, timeout=60)
    assert done.returncode == 0, done.stderr
    recorded = int(done.stdout.split('recorded')[-1])
    # Fast DDS keeps at most 5000 unread samples per reader (its default resource limits,
    # even reliable keep_all) unless recorder_node's profile raises the limit.
    if mode == 'raise':
        assert recorded == 8000
    else:
        assert recorded < 8000
