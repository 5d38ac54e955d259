"""
The loop's QoS: what a reader that falls behind may lose.

Two bounds, one per side.  In one process (Fast DDS delivers into the reader's history at
once) the reader's own depth bounds it: a burst published before any callback runs reaches
an :func:`observer_qos` reader as its last :data:`OBSERVER_DEPTH` messages (Fast DDS's
default reader ``max_samples``), a reader of depth 10 as its last ten, whatever the
publisher's depth.  A reader in another process gets the samples through its
shared-memory port, whose queue overflows while the process is stopped: what overflowed
comes back by retransmission from the publisher's history, :data:`LOOP_DEPTH` deep
(with depth 10 the stopped reader got 521 of 900).
"""

import signal
import subprocess
import sys
import time

from lie_regulator_ros.nodes.process import spin_until
from lie_regulator_ros.nodes.qos import lockstep_qos
from lie_regulator_ros.nodes.qos import LOOP_DEPTH
from lie_regulator_ros.nodes.qos import OBSERVER_DEPTH
from lie_regulator_ros.nodes.qos import observer_qos
import pytest
from rclpy.node import Node
from rclpy.qos import QoSProfile
from rclpy.qos import ReliabilityPolicy
from std_msgs.msg import Float64

EXTRA = 500


def _wait_matched(publisher, count):
    """Wait (30 s at most) until `publisher` has `count` subscriptions matched."""
    deadline = time.monotonic() + 30.0
    while publisher.get_subscription_count() < count and time.monotonic() < deadline:
        time.sleep(0.01)
    assert publisher.get_subscription_count() == count


def test_a_starved_observer_keeps_a_burst_up_to_its_depth(ros_context, executor):
    publisher_node = Node('burst', context=ros_context, start_parameter_services=False)
    observer = Node('observer', context=ros_context, start_parameter_services=False)
    deep, shallow = [], []
    observer.create_subscription(Float64, 'burst', lambda m: deep.append(m.data),
                                 observer_qos())
    observer.create_subscription(Float64, 'burst', lambda m: shallow.append(m.data),
                                 QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE))
    publisher = publisher_node.create_publisher(Float64, 'burst', lockstep_qos())
    try:
        _wait_matched(publisher, 2)
        for k in range(OBSERVER_DEPTH + EXTRA):      # nothing spins: no callback runs
            publisher.publish(Float64(data=float(k)))
        executor.add_node(observer)
        assert spin_until(executor, lambda: len(deep) >= OBSERVER_DEPTH and len(shallow) >= 10,
                          timeout=60.0)
        spin_until(executor, lambda: False, timeout=0.5)     # anything still to come
    finally:
        executor.remove_node(observer)
        observer.destroy_node()
        publisher_node.destroy_node()
    last = [float(k) for k in range(OBSERVER_DEPTH + EXTRA)]
    assert deep == last[-OBSERVER_DEPTH:]
    assert shallow == last[-10:]


# The reader in another process: keep_all, as a recorder subscribes.
READER = """
import sys
import time
import rclpy
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from std_msgs.msg import Float64
context = rclpy.Context()
rclpy.init(context=context)
node = rclpy.create_node('stopped_reader', context=context)
got = []
node.create_subscription(Float64, 'stall', lambda m: got.append(m.data), QoSProfile(
    history=HistoryPolicy.KEEP_ALL, reliability=ReliabilityPolicy.RELIABLE))
print('ready', flush=True)
count = int(sys.argv[1])
executor = rclpy.executors.SingleThreadedExecutor(context=context)
executor.add_node(node)
last, seen = time.monotonic(), 0
while len(got) < count and time.monotonic() - last < 20.0:    # until 20 s bring nothing
    executor.spin_once(timeout_sec=0.1)
    if len(got) != seen:
        last, seen = time.monotonic(), len(got)
print(len(got), flush=True)
"""


@pytest.mark.slow
def test_a_stopped_reader_in_another_process_gets_what_the_publisher_history_holds(
        ros_context, ros_env):
    count = LOOP_DEPTH - 100
    env = dict(ros_env)
    env.pop('_ROS_WHEELS_BOOTSTRAP_COMPLETE', None)
    node = Node('stall_publisher', context=ros_context, start_parameter_services=False)
    publisher = node.create_publisher(Float64, 'stall', lockstep_qos())
    with subprocess.Popen([sys.executable, '-c', READER, str(count)], env=env, text=True,
                          stdout=subprocess.PIPE) as proc:
        try:
            assert proc.stdout.readline().strip() == 'ready'
            _wait_matched(publisher, 1)
            time.sleep(0.5)             # the reader's side matched too
            proc.send_signal(signal.SIGSTOP)
            try:
                for k in range(count):
                    publisher.publish(Float64(data=float(k)))
                time.sleep(0.5)
            finally:
                proc.send_signal(signal.SIGCONT)
            out = proc.communicate(timeout=60)[0]
        except BaseException:
            proc.kill()                 # the with block then waits for it
            raise
        finally:
            node.destroy_node()
    assert int(out.split()[-1]) == count, out
