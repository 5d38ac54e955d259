"""
One process's ROS life: its executor, spinning until asked to stop, signals and teardown.

:func:`run_node` is the ``main()`` of the executables (``--help`` without ROS, a clean exit
on SIGINT/SIGTERM); the demo, the recorder and the replay tools use its pieces
(:func:`make_executor`, :func:`spin_until`, :class:`SignalStop`, :func:`close`).
"""

import argparse
import faulthandler
import queue
import signal
import sys
import threading
import time
from typing import Any, Callable, Iterable, Optional, Sequence, Union

import rclpy
from rclpy.clock import Clock
from rclpy.clock import ClockType
from rclpy.context import Context
from rclpy.duration import Duration
from rclpy.executors import Executor
from rclpy.executors import SingleThreadedExecutor
from rclpy.experimental import EventsExecutor
from rclpy.node import Node
from rclpy.publisher import Publisher
from rclpy.signals import SignalHandlerOptions
from rclpy.task import Future

from .. import config
from .parameters import NodeConfigError
from .parameters import parameter_help

EXECUTORS = ('events', 'single')
#: Executor used by the executables and the demo (the faster one, see docs/nodes.md).
DEFAULT_EXECUTOR = 'events'


def make_executor(context: Context, kind: str = DEFAULT_EXECUTOR) -> Executor:
    """Return an 'events' (rclpy.experimental.EventsExecutor) or 'single' executor."""
    if kind == 'events':
        try:
            sys.stderr.fileno()
        except (AttributeError, OSError, ValueError):
            # EventsExecutor() calls faulthandler.enable(), which needs a real stderr file
            # (not so under pytest's capture): give it the process's stderr meanwhile.
            saved, sys.stderr = sys.stderr, sys.__stderr__
            try:
                return EventsExecutor(context=context)
            finally:
                sys.stderr = saved
        return EventsExecutor(context=context)
    if kind == 'single':
        return SingleThreadedExecutor(context=context)
    raise ValueError(f'executor: must be one of {", ".join(EXECUTORS)}, got {kind!r}')


def spin_until(executor: Executor, done: Callable[[], bool], timeout: Optional[float] = None,
               poll: float = 0.1, wake: Union[None, Future, Iterable[Future]] = None) -> bool:
    """
    Spin `executor` until done() or `timeout` seconds (wall) pass; return done().

    The executor runs its own loop (``spin_until_future_complete``) instead of one
    Python-level ``spin_once`` per event, whose cost matters at 1 kHz (docs/nodes.md).  A
    steady-clock timer on the executor's first node checks done() every `poll` s, and the
    future `wake` (or any of several) ends the spin when it completes: rclpy 7.1's
    EventsExecutor does not return at the timeout of ``spin_until_future_complete`` while
    events keep coming, so neither a deadline nor a stop request can rely on that timeout.
    The timer's event also queues behind every event already waiting, so a stop request
    that must not wait for a backlog completes a `wake` future (:attr:`SignalStop.future`).
    """
    deadline = None if timeout is None else time.monotonic() + timeout
    if done():
        return True
    finished = Future()

    def check(*_args: Any) -> None:
        late = deadline is not None and time.monotonic() >= deadline
        if not finished.done() and (late or done()):
            finished.set_result(True)

    def woken(_future: Future) -> None:
        if not finished.done():
            finished.set_result(True)

    wakes = [] if wake is None else [wake] if isinstance(wake, Future) else list(wake)
    nodes = executor.get_nodes()
    timer = (nodes[0].create_timer(poll, check, clock=Clock(clock_type=ClockType.STEADY_TIME))
             if nodes else None)
    for future in wakes:
        future.add_done_callback(woken)
    try:
        while not finished.done():
            left = poll if deadline is None else min(poll, deadline - time.monotonic())
            if left > 0.0:
                executor.spin_until_future_complete(finished, timeout_sec=left)
            check()
    finally:
        if timer is not None:
            nodes[0].destroy_timer(timer)
        for future in wakes:
            future.remove_done_callback(woken)
    return done()


def drain(executor: Executor, count: Callable[[], int], quiet: float = 0.1,
          limit: float = 2.0) -> None:
    """
    Spin until `quiet` s (wall) pass without count() changing, at most `limit` s.

    Takes the messages already delivered before a process closes (the recorder's last
    messages after SIGINT: count is its message count).
    """
    deadline = time.monotonic() + limit
    last_count, last_change = count(), time.monotonic()
    while time.monotonic() < deadline and time.monotonic() - last_change < quiet:
        executor.spin_once(timeout_sec=0.01)
        if count() != last_count:
            last_count, last_change = count(), time.monotonic()


class SignalStop:
    """
    SIGINT/SIGTERM set :attr:`signum` instead of raising inside a callback (a context manager).

    Installed only in the main thread (signal handlers cannot be set elsewhere); the loop
    checks the flag between two spins, so the last step completes and the bag is closed.
    The signal also completes :attr:`future` (result: the signal number), which ends a
    :func:`spin_until` given it as `wake` after the callback running then: a check on a
    timer would wait behind every event already queued (tens of seconds when inputs come
    faster than the node takes them).  Python runs the handler between two bytecodes of
    the main thread, possibly inside rclpy's Future (which holds a lock) or inside the
    handler itself when a second signal follows (Ctrl-C under `ros2 launch`: the terminal's
    SIGINT, then launch's), so the handler takes no lock (the second run would wait for
    ever on the lock the first holds): it puts the signal number on a
    :class:`queue.SimpleQueue`, whose put is reentrant, and a watcher thread completes the
    future.
    """

    SIGNALS = (signal.SIGINT, signal.SIGTERM)

    def __init__(self) -> None:
        """Start with no signal received."""
        self.signum: Optional[int] = None
        self.future = Future()
        self._previous: dict[int, Any] = {}
        self._arrived: queue.SimpleQueue[Optional[int]] = queue.SimpleQueue()
        self._watcher: Optional[threading.Thread] = None

    def _on_signal(self, signum: int, _frame: Any) -> None:
        self.signum = signum
        self._arrived.put(signum)

    def _watch(self) -> None:
        signum = self._arrived.get()
        if signum is not None:
            self.future.set_result(signum)

    def __enter__(self) -> 'SignalStop':
        """Install the handlers and start the watcher (main thread only)."""
        if threading.current_thread() is threading.main_thread():
            self._watcher = threading.Thread(target=self._watch, name='signal-stop',
                                             daemon=True)
            self._watcher.start()
            for sig in self.SIGNALS:
                self._previous[sig] = signal.signal(sig, self._on_signal)
        return self

    def __exit__(self, *exc: object) -> None:
        """Restore the previous handlers, then end the watcher."""
        for sig, handler in self._previous.items():
            signal.signal(sig, handler)
        self._previous.clear()
        if self._watcher is not None:
            self._arrived.put(None)
            self._watcher.join()
            self._watcher = None

    def is_set(self) -> bool:
        """Return whether SIGINT or SIGTERM has come."""
        return self.signum is not None


#: Seconds a process's ROS teardown (executor, nodes, context) may take.  Past them the
#: process prints every thread's stack to stderr and exits with status 1 instead of hanging:
#: Fast DDS 2.14.5 (the PyPI wheel) can spin for ever, holding the GIL, when the deletion of
#: the participant meets a discovery callback (docs/nodes.md, "Signals and exit codes"); a
#: clean teardown takes well under a second.
TEARDOWN_GRACE_S = 20.0


def close(executor: Optional[Executor], nodes: Sequence[Node], context: Context,
          say: Optional[Callable[[str], None]] = None,
          grace: Optional[float] = TEARDOWN_GRACE_S) -> None:
    """
    Shut a process's ROS side down: the executor, then the nodes (last first), the context.

    Each stage runs even if an earlier one was skipped (executor None); a node that failed
    in its constructor is not in `nodes`.  say(stage), if given, reports each stage done
    ('executor shut down', 'nodes destroyed', 'context shut down'), so that a shutdown
    that hangs shows where.  A watchdog (faulthandler) runs meanwhile: if the stages take
    longer than `grace` s (None: no watchdog), every thread's stack goes to the process's
    stderr and the process exits with status 1, so that neither a launch file nor a test
    waits for it forever.
    """
    report = say or (lambda stage: None)
    watched = grace is not None and _arm_watchdog(grace)
    try:
        if executor is not None:
            if not executor.shutdown(timeout_sec=1.0):
                report('executor: callbacks still running after 1 s')
            report('executor shut down')
        for node in reversed(list(nodes)):
            node.destroy_node()
        report('nodes destroyed')
        rclpy.try_shutdown(context=context)
        report('context shut down')
    finally:
        if watched:
            faulthandler.cancel_dump_traceback_later()


def _arm_watchdog(grace: float) -> bool:
    """Start faulthandler's dump-and-exit timer on the process's stderr; False if none."""
    stream = sys.__stderr__
    try:
        stream.fileno()
    except (AttributeError, OSError, ValueError):
        return False
    faulthandler.dump_traceback_later(grace, exit=True, file=stream)
    return True


#: Seconds a finished process waits for its reliable subscribers to acknowledge the last
#: messages (e.g. a recorder's, a monitor's) before it closes its publishers.
FLUSH_TIMEOUT_S = 5.0


def flush_publishers(publishers: Iterable[Publisher], timeout: float) -> list[str]:
    """
    Wait until every reliable publisher's messages are acknowledged, at most `timeout` s.

    Returns the topics still unacknowledged.  Destroying a publisher drops what its
    subscribers have not acknowledged, so a process that ends by itself (a finished
    simulation, the end of a replay) flushes first.
    """
    deadline = time.monotonic() + timeout
    late = []
    for pub in publishers:
        left = max(0.0, deadline - time.monotonic())
        if not pub.wait_for_all_acked(Duration(nanoseconds=int(left * 1e9))):
            late.append(pub.topic_name)
    return late


def run_node(prog: str, description: str, section: Union[str, Sequence[str]],
             factory: Callable[[Context], Union[Node, Sequence[Node]]],
             args: Optional[Sequence[str]] = None) -> int:
    """
    Run one node (or several on one executor) as an executable until it is done.

    Done: SIGINT/SIGTERM, or a node's ``finished_future`` completing (the plant at its
    ``duration``: a finished simulation ends its process, after :func:`flush_publishers`,
    so that a script or launch file can go on).

    Returns the exit code.  `args` are the command-line arguments without the program name
    (default sys.argv[1:]); everything from ``--ros-args`` on goes to ROS (every node of
    the process reads it, each its own params-file section).  ``--help`` prints the usage
    and the parameters of `section` (a section or a list of them) and returns 0 without
    initialising ROS.  A bad parameter prints '<prog>: error: <section.name: reason>' and
    returns 2; a clean shutdown returns 0.
    """
    sections = (section,) if isinstance(section, str) else tuple(section)
    argv = list(sys.argv[1:] if args is None else args)
    ros_start = argv.index('--ros-args') if '--ros-args' in argv else len(argv)
    parser = argparse.ArgumentParser(
        prog=prog, description=description, formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog=parameter_help((config.SHARED, *sections)) + '\n\nExample: ' + prog
        + ' --ros-args --params-file config/paper_so3_backstepping.yaml')
    parser.add_argument('--executor', choices=EXECUTORS, default=DEFAULT_EXECUTOR,
                        help=f'rclpy executor (default {DEFAULT_EXECUTOR})')
    options = parser.parse_args(argv[:ros_start])

    context = Context()
    nodes: list[Node] = []
    executor = None
    with SignalStop() as stop:
        try:
            rclpy.init(args=[prog] + argv[ros_start:], context=context,
                       signal_handler_options=SignalHandlerOptions.NO)
            try:
                made = factory(context)
            except NodeConfigError as err:
                print(f'{prog}: error: {err}', file=sys.stderr)
                return 2
            nodes = [made] if isinstance(made, Node) else list(made)
            executor = make_executor(context, options.executor)
            for node in nodes:
                executor.add_node(node)
            # A node with a finished_future (the plant: its duration) ends the process.
            ends = [n.finished_future for n in nodes
                    if isinstance(getattr(n, 'finished_future', None), Future)]
            spin_until(executor, lambda: stop.is_set() or not context.ok() or any(
                future.done() for future in ends), wake=[stop.future, *ends])
            # Stages on stderr, so that a shutdown that hangs shows where.
            if not stop.is_set() and context.ok():
                unacked = flush_publishers([p for n in nodes for p in n.publishers],
                                           FLUSH_TIMEOUT_S)
                print(f'{prog}: finished' + (f'; not acknowledged within {FLUSH_TIMEOUT_S:g}'
                                             f' s: {", ".join(unacked)}' if unacked else ''),
                      file=sys.stderr, flush=True)
            print(f'{prog}: stopping', file=sys.stderr, flush=True)
            return 0
        finally:
            close(executor, nodes, context,
                  lambda stage: print(f'{prog}: {stage}', file=sys.stderr, flush=True))
