"""
nodes.common helpers of the executables: spin_until and the real-time RealtimeTicker.

spin_until runs the executor's own loop between checks of done() (every `poll` s or when
the `wake` future completes), with both executors.  RealtimeTicker is fed tick times with
known latencies: a tick less late than the first is one period on, not a repeat; a tick
whole periods behind the least late grid counts those periods as missed.
"""

import time

import pytest
import rclpy
from rclpy.task import Future

from lie_regulator_ros.nodes.common import make_executor
from lie_regulator_ros.nodes.common import RealtimeTicker
from lie_regulator_ros.nodes.common import spin_until


@pytest.mark.parametrize('kind', ['events', 'single'])
def test_spin_until_runs_callbacks_stops_on_wake_and_times_out(ros_context, kind):
    node = rclpy.create_node('spin_until_probe', context=ros_context)
    executor = make_executor(ros_context, kind)
    executor.add_node(node)
    ticks = []
    wake = Future()

    def on_tick():
        ticks.append(time.monotonic())
        if len(ticks) == 5:
            wake.set_result(True)

    node.create_timer(0.01, on_tick)
    try:
        start = time.monotonic()
        # poll 10 s: only the completed future can end the spin this early.
        assert spin_until(executor, lambda: wake.done(), timeout=20.0, poll=10.0, wake=wake)
        assert len(ticks) >= 5 and time.monotonic() - start < 5.0
        start = time.monotonic()
        assert not spin_until(executor, lambda: False, timeout=0.3, poll=0.1)
        assert 0.3 <= time.monotonic() - start < 3.0
        assert len(ticks) > 10                  # the timer kept running meanwhile
    finally:
        executor.shutdown(timeout_sec=1.0)
        node.destroy_node()


@pytest.mark.parametrize('kind', ['events', 'single'])
def test_spin_until_returns_while_the_executor_stays_busy(ros_context, kind):
    # A message that re-publishes itself keeps the executor busy without a pause; rclpy
    # 7.1's EventsExecutor then never returns at a spin_until_future_complete timeout.
    from std_msgs.msg import Int64
    node = rclpy.create_node('spin_until_busy', context=ros_context)
    pub = node.create_publisher(Int64, 'ping', 10)
    count = [0]

    def echo(msg):
        count[0] += 1
        pub.publish(msg)

    node.create_subscription(Int64, 'ping', echo, 10)
    executor = make_executor(ros_context, kind)
    executor.add_node(node)
    try:
        assert spin_until(executor, lambda: pub.get_subscription_count() == 1, timeout=10.0)
        pub.publish(Int64())
        start = time.monotonic()
        assert not spin_until(executor, lambda: False, timeout=0.3, poll=0.05)
        assert 0.3 <= time.monotonic() - start < 5.0 and count[0] > 10
        stop = [False]
        node.create_timer(0.2, lambda: stop.__setitem__(0, True))
        start = time.monotonic()
        assert spin_until(executor, lambda: stop[0], poll=0.05)    # no timeout: done() only
        assert time.monotonic() - start < 5.0
    finally:
        executor.shutdown(timeout_sec=1.0)
        node.destroy_node()


def test_realtime_ticker_anchors_the_grid_at_the_least_late_tick():
    dt = 1_000_000
    ticker = RealtimeTicker(dt)
    # A first tick 0.3 ms late, then ticks 0.1-0.2 ms late: one period each, none missed.
    lat = [300_000, 100_000, 200_000, 150_000, 900_000, 120_000]
    ks = []
    k = 0
    for j, late in enumerate(lat):
        k = ticker.due(j * dt + late, k)
        ks.append(k)
    assert ks == [0, 1, 2, 3, 4, 5] and ticker.missed == 0
    # The grid is now the 0.1 ms-late one: a tick 2.5 periods behind it skipped 2 periods.
    k = ticker.due(6 * dt + 100_000 + 2 * dt + 500_000, k)
    assert k == 8 and ticker.missed == 2
    assert ticker.ticks == 7
    assert abs(ticker.max_late_s - 0.0008) < 1e-9       # the 0.9 ms tick, 0.8 ms past grid
