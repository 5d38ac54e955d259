"""
The executables' helpers: nodes.process.spin_until and nodes.timing.RealtimeTicker.

spin_until runs the executor's own loop between checks of done() (every `poll` s or when
the `wake` future completes), with both executors.  Its timeout is read from the monotonic
clock, which these tests replace by a stepped clock that moves only in the test's callbacks
(1/128 s per timer tick, 1/1024 s per echoed message): a timeout then means so many
callbacks, however loaded the machine, and the tests check which callbacks ran before the
spin returned, never how long it took (bench/bench_spin_until.py measures that).
SignalStop's handler is interrupted by further SIGINTs at every line it runs and must still
complete its future.
RealtimeTicker is fed tick times with known latencies: a tick less late than the first is
one period on, not a repeat; a tick whole periods behind the least late grid counts those
periods as missed.
"""

import os
import signal
import subprocess
import sys
import threading
import time

import pytest
import rclpy
from rclpy.task import Future
from std_msgs.msg import Int64

from lie_regulator_ros.nodes.process import close
from lie_regulator_ros.nodes.process import make_executor
from lie_regulator_ros.nodes.process import SignalStop
from lie_regulator_ros.nodes.process import spin_until
from lie_regulator_ros.nodes.timing import RealtimeTicker

TICK = 2.0 ** -7        # s of the stepped clock per timer tick (binary fractions: exact sums)
ECHO = 2.0 ** -10       # s of the stepped clock per echoed message


class SteppedClock:
    """Stand-in for the ``time`` module of spin_until: monotonic() moves only when stepped."""

    def __init__(self) -> None:
        self.now = 0.0
        self.reads = 0

    def monotonic(self) -> float:
        self.reads += 1
        return self.now


def _use_stepped_clock(monkeypatch, clock: SteppedClock) -> None:
    # spin_until's own module globals: whichever module it lives in after a refactor.
    assert 'time' in spin_until.__globals__, 'spin_until no longer reads time.monotonic'
    monkeypatch.setitem(spin_until.__globals__, 'time', clock)


@pytest.mark.parametrize('kind', ['events', 'single'])
def test_spin_until_runs_callbacks_stops_on_wake_and_times_out(ros_context, kind, monkeypatch):
    clock = SteppedClock()
    _use_stepped_clock(monkeypatch, clock)
    node = rclpy.create_node('spin_until_probe', context=ros_context)
    executor = make_executor(ros_context, kind)
    executor.add_node(node)
    ticks = []
    wake = Future()

    def on_tick():
        clock.now += TICK
        ticks.append(clock.now)
        if len(ticks) == 5:
            wake.set_result(True)

    node.create_timer(TICK, on_tick)
    checks = []

    def woken():
        checks.append(len(ticks))
        return wake.done()

    try:
        # poll 10 s, timeout 20 s: done() is checked on entry and on return only, so the
        # completed future ended the spin, right after the tick that completed it.
        assert spin_until(executor, woken, timeout=20.0, poll=10.0, wake=wake)
        assert checks == [0, 5] and len(ticks) == 5, (checks, len(ticks))
        # The timeout: False once 0.25 s of the clock (32 ticks) passed, not before; the
        # timer kept running meanwhile (it is what moves the clock).
        start = len(ticks)
        assert not spin_until(executor, lambda: False, timeout=0.25, poll=0.1)
        assert len(ticks) - start >= 32, len(ticks) - start
        assert clock.reads
    finally:
        executor.shutdown(timeout_sec=1.0)
        node.destroy_node()


@pytest.mark.parametrize('kind', ['events', 'single'])
def test_spin_until_returns_while_the_executor_stays_busy(ros_context, kind, monkeypatch):
    # A message that re-publishes itself keeps the executor busy without a pause; rclpy
    # 7.1's EventsExecutor then never returns at a spin_until_future_complete timeout.
    node = rclpy.create_node('spin_until_busy', context=ros_context)
    pub = node.create_publisher(Int64, 'ping', 10)
    count = [0]
    clock = SteppedClock()

    def echo(msg):
        count[0] += 1
        clock.now += ECHO
        pub.publish(msg)

    node.create_subscription(Int64, 'ping', echo, 10)
    executor = make_executor(ros_context, kind)
    executor.add_node(node)
    try:
        assert spin_until(executor, lambda: pub.get_subscription_count() == 1, timeout=10.0)
        _use_stepped_clock(monkeypatch, clock)
        pub.publish(Int64())
        start = count[0]
        # spin_until's poll timer still gets its turn among the echoes: False once 0.25 s
        # of the clock (256 echoes) passed, not before.
        assert not spin_until(executor, lambda: False, timeout=0.25, poll=0.05)
        assert count[0] - start >= 256, count[0] - start
        # No timeout: done() alone ends the spin, set by a timer's callback amid the echoes.
        stop = [False]
        node.create_timer(0.2, lambda: stop.__setitem__(0, True))
        start = count[0]
        assert spin_until(executor, lambda: stop[0], poll=0.05)
        assert count[0] > start                 # the echoes went on meanwhile
        assert clock.reads
    finally:
        executor.shutdown(timeout_sec=1.0)
        node.destroy_node()


@pytest.mark.parametrize('kind', ['events', 'single'])
def test_a_signal_ends_the_spin_without_the_poll_timer(ros_context, kind):
    # The EventsExecutor queues the event of spin_until's poll timer behind every event
    # already waiting, so under a backlog a check of the signal flag there comes late.  Here
    # the timer never fires (poll 1 h) while a message that re-publishes itself keeps the
    # executor busy; the signal, sent from the 100th echo, must end the spin through
    # SignalStop.future.  The guard future ends it after 60 s if it does not (a failure).
    node = rclpy.create_node('spin_until_signal', context=ros_context)
    pub = node.create_publisher(Int64, 'echo', 10)
    echoes = [0]

    def echo(msg):
        echoes[0] += 1
        if echoes[0] == 100:
            os.kill(os.getpid(), signal.SIGINT)
        pub.publish(msg)

    node.create_subscription(Int64, 'echo', echo, 10)
    executor = make_executor(ros_context, kind)
    executor.add_node(node)
    guard = Future()
    timer = threading.Timer(60.0, lambda: guard.set_result(True))
    try:
        assert spin_until(executor, lambda: pub.get_subscription_count() == 1, timeout=10.0)
        pub.publish(Int64())
        timer.start()
        with SignalStop() as stop:
            assert spin_until(executor, stop.is_set, poll=3600.0, wake=[stop.future, guard])
        assert not guard.done(), 'the signal did not end the spin'
        assert stop.signum == signal.SIGINT and stop.future.result() == signal.SIGINT
        assert echoes[0] >= 100
    finally:
        timer.cancel()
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


HUNG_TEARDOWN = '''
import threading
import rclpy
from rclpy.context import Context
from rclpy.node import Node
from lie_regulator_ros.nodes.process import close


class Stuck(Node):
    def destroy_node(self):
        threading.Event().wait()        # blocks forever, as the rcl teardown once did
        super().destroy_node()


context = Context()
rclpy.init(context=context)
close(None, [Stuck('stuck', context=context)], context, print, grace=1.0)
print('close returned')
'''


def test_close_watchdog_ends_a_hung_teardown_with_stacks(ros_env):
    # A teardown that never returns: past `grace` the process prints every thread's stack
    # and exits with status 1 instead of hanging.
    done = subprocess.run([sys.executable, '-c', HUNG_TEARDOWN], env=ros_env, timeout=120,
                          stdin=subprocess.DEVNULL, capture_output=True, text=True)
    assert done.returncode == 1, (done.returncode, done.stdout, done.stderr)
    assert 'close returned' not in done.stdout and 'nodes destroyed' not in done.stdout
    assert 'Timeout' in done.stderr and 'in destroy_node' in done.stderr, done.stderr


NESTED_SIGNALS = '''
import os
import signal
import sys
import time

from lie_regulator_ros.nodes.process import SignalStop

handler = SignalStop._on_signal
sent = [0]
running = [0]
nested = [0]


def counted(self, signum, frame):
    # The installed handler, counting how many of its runs overlap.
    running[0] += 1
    nested[0] = max(nested[0], running[0])
    try:
        handler(self, signum, frame)
    finally:
        running[0] -= 1


def inside_handler(frame):
    while frame is not None:
        if frame.f_code is handler.__code__:
            return True
        frame = frame.f_back
    return False


def trace(frame, event, arg):
    # Every line the handler runs, or what it calls, sends one more SIGINT (20 at most);
    # Python runs it as a nested handler at its next check, inside the one running.
    if not inside_handler(frame):
        return None
    if event == 'line' and sent[0] < 20:
        sent[0] += 1
        os.kill(os.getpid(), signal.SIGINT)
    return trace


SignalStop._on_signal = counted
with SignalStop() as stop:
    sys.settrace(trace)
    os.kill(os.getpid(), signal.SIGINT)
    for _ in range(1000):
        pass
    sys.settrace(None)
    end = time.monotonic() + 30.0
    while not stop.future.done() and time.monotonic() < end:
        time.sleep(0.01)
print('signum', stop.signum, 'future', stop.future.done() and stop.future.result(),
      'sent', sent[0], 'nested', nested[0])
'''


def test_a_second_signal_inside_the_handler_does_not_deadlock(ros_env):
    # Ctrl-C under `ros2 launch` sends a node two SIGINTs (the terminal's, then launch's), so
    # the handler can be interrupted by itself.  Here every line the handler runs (and what
    # it calls) sends another SIGINT.  A handler that took a lock (threading.Event.set did)
    # blocked the main thread forever on the lock it held; the subprocess's timeout is the
    # failure.
    try:
        done = subprocess.run([sys.executable, '-c', NESTED_SIGNALS], env=ros_env, timeout=60,
                              stdin=subprocess.DEVNULL, capture_output=True, text=True)
    except subprocess.TimeoutExpired as err:
        raise AssertionError('the signal handler deadlocked on a nested SIGINT') from err
    assert done.returncode == 0, (done.returncode, done.stdout, done.stderr)
    words = done.stdout.split()
    got = dict(zip(words[::2], words[1::2]))
    assert got['signum'] == str(int(signal.SIGINT)), done.stdout
    assert got['future'] == str(int(signal.SIGINT)), done.stdout
    assert int(got['nested']) >= 2, f'no handler ran inside another: {done.stdout}'


def test_close_without_a_hang_reports_every_stage(ros_context):
    # The watchdog is cancelled on return: this process (pytest) lives on.
    node = rclpy.create_node('close_probe', context=ros_context)
    stages = []
    close(make_executor(ros_context, 'single'), [node], ros_context, stages.append, grace=1.0)
    assert stages == ['executor shut down', 'nodes destroyed', 'context shut down']
    time.sleep(1.5)         # past the grace: the cancelled watchdog must not fire
