"""
Plumbing shared by the loop nodes (exosystem, plant, regulator).

* Parameters: every node declares the shared section '/**' plus its own section of
  :data:`lie_regulator_ros.config.PARAMETERS`, each with a ParameterDescriptor, and resolves
  them through :func:`lie_regulator_ros.config.resolve` (the simulator's validation), so a
  node and the simulator reject the same bad value with the same message.
* Timing: :class:`StepClock` maps step k to the ROS time t_k = start_time + k dt (integer
  nanoseconds) and back; in lockstep every message of step k carries the stamp t_k.
* QoS profiles for lockstep and real-time topics, message helpers, and :func:`run_node`,
  the ``main()`` of the three executables (``--help`` without ROS, clean SIGINT/SIGTERM).
"""

import argparse
import array
import inspect
import math
import signal
import sys
import threading
import time
from typing import Any, Callable, Optional, Sequence, Union

from builtin_interfaces.msg import Time as TimeMsg
import numpy as np
from rcl_interfaces.msg import FloatingPointRange
from rcl_interfaces.msg import IntegerRange
from rcl_interfaces.msg import ParameterDescriptor
from rcl_interfaces.msg import SetParametersResult
import rclpy
from rclpy.clock import Clock
from rclpy.clock import ClockType
from rclpy.context import Context
from rclpy.exceptions import ParameterException
from rclpy.executors import Executor
from rclpy.experimental import EventsExecutor
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy
from rclpy.qos import HistoryPolicy
from rclpy.qos import qos_profile_sensor_data
from rclpy.qos import QoSProfile
from rclpy.qos import ReliabilityPolicy
from rclpy.signals import SignalHandlerOptions
from rclpy.task import Future

from .. import config

LOCKSTEP = 'lockstep'
REALTIME = 'realtime'
EXECUTORS = ('events', 'single')
#: Executor used by the executables and the demo (the faster one, see docs/nodes.md).
DEFAULT_EXECUTOR = 'events'
#: Parameters that may change at run time (validated by the set-parameters callback).
RUNTIME_PARAMETERS = frozenset({'k_p', 'k_i', 'k_d', 'diagnostics_period', 'torque_limit',
                                'rate_limit', 'anti_windup', 'input_timeout',
                                'normalize_tolerance', 'max_rate', 'lockstep_deadline',
                                'k_gamma', 'disturbance_limit', 'estimator_gain'})
WORLD_FRAME = 'world'
BODY_FRAME = 'base_link'
_DBL_MAX = sys.float_info.max
_NS = 1_000_000_000


class NodeConfigError(ValueError):
    """A node parameter is invalid; the message names the parameter and the allowed values."""


# ------------------------------------------------------------------------------- parameters
def descriptor(item: config.ParamSpec, read_only: bool) -> ParameterDescriptor:
    """
    Build the ParameterDescriptor of one table entry.

    The type is given in the description and enforced by :func:`config.check_value`
    (dynamic typing, so that '2' is accepted for a double as the simulator does and empty
    arrays can be given); the range and choices go into the description and
    additional_constraints.  A read-only parameter also gets its range as
    FloatingPointRange/IntegerRange; a run-time one does not, so that rclpy's descriptor
    check lets every change through to the set-parameters callback
    (:func:`runtime_parameter_check`), whose refusal names '<section>.<name>' and the
    allowed values, open bounds included.
    """
    kind = {'double_array': 'double[]'}.get(item.kind, item.kind)
    text = f'{item.description} [{kind}; {item.range_text()}; default {item.default!r}]'
    desc = ParameterDescriptor(name=item.name, description=text, read_only=read_only,
                               dynamic_typing=True, additional_constraints=item.range_text())
    if not read_only:
        return desc
    if item.kind == 'double' and (item.low > -math.inf or item.high < math.inf):
        desc.floating_point_range = [FloatingPointRange(
            from_value=max(item.low, -_DBL_MAX), to_value=min(item.high, _DBL_MAX), step=0.0)]
    if item.kind == 'integer':
        desc.integer_range = [IntegerRange(
            from_value=int(max(item.low, -2**63)), to_value=int(min(item.high, 2**63 - 1)),
            step=0)]
    return desc


def declare_table_parameters(node: Node, section: str) -> dict[str, Any]:
    """
    Declare the '/**' and `section` parameters on `node`; return the resolved values.

    Each value (parameter override or table default) is validated by config.check_value
    and the whole set by config.resolve; the parameter is then declared with its full
    descriptor (ranges, read_only) and the normalised value.  Raises NodeConfigError
    ('section.name: must be ..., got ...') for a bad value.
    """
    given: dict[str, Any] = {}
    items = config.node_parameters(section)
    for item in items:
        # Pass 1: read the override (dynamic typing, no range, so nothing is refused here).
        probe = ParameterDescriptor(name=item.name, dynamic_typing=True)
        try:
            value = node.declare_parameter(item.name, None, probe).value
            node.undeclare_parameter(item.name)
        except ParameterException as err:
            raise NodeConfigError(f'{section}.{item.name}: {err}') from None
        if value is not None:
            given[item.name] = _plain(value)
    try:
        values = config.resolve(section, given)
    except ValueError as err:
        raise NodeConfigError(str(err)) from None
    for item in items:
        # Pass 2: the validated value with the full descriptor (overrides already applied).
        desc = descriptor(item, read_only=item.name not in RUNTIME_PARAMETERS)
        try:
            node.declare_parameter(item.name, _ros_value(item, values[item.name]), desc,
                                   ignore_override=True)
        except ParameterException as err:
            raise NodeConfigError(f'{section}.{item.name}: {err}') from None
    return values


def _ros_value(item: config.ParamSpec, value: Any) -> Any:
    """Return a value rclpy can store for `item` (None for an empty array: not set)."""
    if item.kind == 'double_array':
        return [float(v) for v in value] or None
    return value


def _plain(value: Any) -> Any:
    """Return a parameter value with arrays (array.array, tuple) as lists."""
    if isinstance(value, (list, tuple, array.array)):
        return list(value)
    return value


def runtime_parameter_check(section: str, accept: Callable[[dict[str, Any]], None]
                            ) -> Callable[[list[Parameter]], SetParametersResult]:
    """
    Return an on-set-parameters callback validating changes through config.check_value.

    `accept(changes)` is called with the normalised values of a valid change; it may raise
    ValueError to refuse it (e.g. when a builder rejects the combination).
    """
    def callback(params: list[Parameter]) -> SetParametersResult:
        try:
            changes = check_parameter_changes(section, params)
            if changes:
                accept(changes)
        except ValueError as err:
            return SetParametersResult(successful=False, reason=str(err))
        return SetParametersResult(successful=True)

    return callback


def check_parameter_changes(section: str, params: list[Parameter]) -> dict[str, Any]:
    """
    Validate a run-time change of table parameters; return {name: normalised value}.

    Raises ValueError '<section>.<name>: read-only at run time' or the table's message
    ('<section>.<name>: must be ..., got ...'); parameters outside the table (use_sim_time)
    are skipped.
    """
    specs = {item.name: item for item in config.node_parameters(section)}
    changes = {}
    for param in params:
        item = specs.get(param.name)
        if item is None:
            continue  # use_sim_time and other rclpy parameters
        if param.name not in RUNTIME_PARAMETERS:
            raise ValueError(f'{section}.{param.name}: read-only at run time')
        changes[param.name] = config.check_value(section, item, _plain(param.value))
    return changes


# ------------------------------------------------------------------------------------ time
class StepClock:
    """Step index <-> ROS time: t_k = start_time + k dt, in integer nanoseconds."""

    def __init__(self, start_time: float, dt: float) -> None:
        """Build from start_time (s, > 0) and the control period dt (s)."""
        self.dt = float(dt)
        self.t0_ns = int(round(start_time * _NS))
        self.dt_ns = int(round(dt * _NS))
        if self.dt_ns <= 0:
            raise NodeConfigError(f'/**.control_period: {dt} s is shorter than 1 ns')

    def ns(self, k: int) -> int:
        """Return the ROS time of step k in nanoseconds."""
        return self.t0_ns + k * self.dt_ns

    def stamp(self, k: int) -> TimeMsg:
        """Return the ROS time of step k as a builtin_interfaces/Time."""
        return ns_to_stamp(self.ns(k))

    def step_of(self, stamp: TimeMsg) -> Optional[int]:
        """Return the step index of a stamp, or None if it is not on the step grid."""
        return self.step_of_ns(stamp.sec * _NS + stamp.nanosec)

    def step_of_ns(self, stamp_ns: int) -> Optional[int]:
        """Return the step index of a time (integer ns), or None if not on the step grid."""
        k, rest = divmod(stamp_ns - self.t0_ns, self.dt_ns)
        if rest or k < 0:
            return None
        return k

    def time_of(self, k: int) -> float:
        """Return the simulator time k dt (s) of step k (ROS time minus start_time)."""
        return k * self.dt


def ns_to_stamp(ns: int) -> TimeMsg:
    """Return a builtin_interfaces/Time for integer nanoseconds."""
    sec, nsec = divmod(int(ns), _NS)
    return TimeMsg(sec=sec, nanosec=nsec)


def stamp_to_ns(stamp: TimeMsg) -> int:
    """Return integer nanoseconds of a builtin_interfaces/Time."""
    return stamp.sec * _NS + stamp.nanosec


# ------------------------------------------------------------------------------------- QoS
def lockstep_qos() -> QoSProfile:
    """Return reliable, keep_last 10, volatile: no step is lost once matched."""
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10,
                      reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.VOLATILE)


def sensor_qos(timing: str) -> QoSProfile:
    """Return the measurement/reference QoS: lockstep reliable, real-time sensor data."""
    return lockstep_qos() if timing == LOCKSTEP else qos_profile_sensor_data


def command_qos(timing: str) -> QoSProfile:
    """Return the command QoS: lockstep reliable depth 10, real-time reliable depth 1."""
    if timing == LOCKSTEP:
        return lockstep_qos()
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                      reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.VOLATILE)


def monitor_qos() -> QoSProfile:
    """Return the monitoring QoS (internal model, metrics, diagnostics): reliable, 10."""
    return lockstep_qos()


# -------------------------------------------------------------------------------- messages
def direction_topic(prefix: str, i: int) -> str:
    """Return the relative topic name of direction i, e.g. 'measurements/direction_0'."""
    return f'{prefix}/direction_{i}'


def vector3(msg: Any) -> np.ndarray:
    """Return a geometry_msgs/Vector3 as a (3,) float array."""
    return np.array((msg.x, msg.y, msg.z))


def set_vector3(msg: Any, v: Any) -> None:
    """Write a (3,) array or 3 floats into a geometry_msgs/Vector3 (float64: no rounding)."""
    msg.x, msg.y, msg.z = float(v[0]), float(v[1]), float(v[2])


class MessageInfoCallback:
    """
    A ``(msg, info)`` subscription callback that also accepts one ``(msg, info)`` tuple.

    rclpy picks the with-message-info call form from the callback's two-parameter signature;
    the SingleThreadedExecutor then calls ``callback(msg, info)`` while rclpy 7.1's
    EventsExecutor calls ``callback((msg, info))``. Both work with this wrapper.
    """

    def __init__(self, callback: Callable[[Any, Any], None]) -> None:
        """Wrap `callback(msg, info)`."""
        self.callback = callback
        self.__signature__ = inspect.signature(lambda msg, info: None)

    def __call__(self, *args: Any) -> None:
        """Call the wrapped callback with (msg, info)."""
        if len(args) == 1:
            args = tuple(args[0])
        self.callback(*args)


# ------------------------------------------------------------------------------- throttling
class Throttle:
    """At most one event per `period` seconds of wall time (for logs and re-publication)."""

    def __init__(self, period: float) -> None:
        """Allow the first event immediately."""
        self.period = period
        self._last = -math.inf

    def __call__(self) -> bool:
        """Return True (and restart the period) if an event may happen now."""
        now = time.monotonic()
        if now - self._last >= self.period:
            self._last = now
            return True
        return False


class RealtimeTicker:
    """
    Count the control periods of a real-time timer: which period a tick is for, which missed.

    Each call of :meth:`due` is one timer tick, at least one period after the previous one
    (rcl skips the calls a late timer could not make, keeping its phase).  The period grid
    is anchored at the least late tick seen: a timer's latency is >= 0, so a tick less late
    than the first one is on time (anchored at the first tick, an early tick would look
    like a repeat of the previous period and the next like a missed one).  A tick one or more
    whole periods behind the grid means that many periods were skipped: counted in
    ``missed``.
    """

    def __init__(self, dt_ns: int) -> None:
        """Start at the first call of :meth:`due`."""
        self.dt_ns = dt_ns
        self.start_ns: Optional[int] = None     # the grid: period j starts at start + j dt
        self.missed = 0
        self.ticks = 0
        self.max_late_s = 0.0

    def due(self, now_ns: int, current: int) -> int:
        """Return the step that is due at now_ns (> current after the first tick)."""
        self.ticks += 1
        if self.start_ns is None:
            self.start_ns = now_ns - current * self.dt_ns
            return current
        target = current + 1
        late = now_ns - (self.start_ns + target * self.dt_ns)
        if late < 0:
            self.start_ns += late
            late = 0
        skipped = late // self.dt_ns
        self.missed += int(skipped)
        target += int(skipped)
        self.max_late_s = max(self.max_late_s, (late - skipped * self.dt_ns) / _NS)
        return target


# ------------------------------------------------------------------------------- executors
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
               poll: float = 0.1, wake: Optional[Future] = None) -> bool:
    """
    Spin `executor` until done() or `timeout` seconds (wall) pass; return done().

    The executor runs its own loop (``spin_until_future_complete``) instead of one
    Python-level ``spin_once`` per event, whose cost matters at 1 kHz (docs/nodes.md).  A
    steady-clock timer on the
    executor's first node checks done() every `poll` s, and the future `wake` (if given)
    ends the spin when it completes: rclpy 7.1's EventsExecutor does not return at the
    timeout of ``spin_until_future_complete`` while events keep coming, so neither a
    deadline nor a stop request can rely on that timeout.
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

    nodes = executor.get_nodes()
    timer = (nodes[0].create_timer(poll, check, clock=Clock(clock_type=ClockType.STEADY_TIME))
             if nodes else None)
    if wake is not None:
        wake.add_done_callback(woken)
    try:
        while not finished.done():
            left = poll if deadline is None else min(poll, deadline - time.monotonic())
            if left > 0.0:
                executor.spin_until_future_complete(finished, timeout_sec=left)
            check()
    finally:
        if timer is not None:
            nodes[0].destroy_timer(timer)
        if wake is not None:
            wake.remove_done_callback(woken)
    return done()


def parameter_help(sections: Sequence[str]) -> str:
    """Return the text listing the ROS parameters of `sections` for --help."""
    lines = ['ROS parameters (params-file sections /** and the node name, or -p name:=value):']
    for section in sections:
        for item in config.PARAMETERS[section]:
            lines.append(f'  {item.name} ({section}; {item.range_text()}; default '
                         f'{item.default!r}): {item.description}')
    return '\n'.join(lines)


class SignalStop:
    """
    SIGINT/SIGTERM set :attr:`signum` instead of raising inside a callback (a context manager).

    Installed only in the main thread (signal handlers cannot be set elsewhere); the loop
    checks the flag between two spins, so the last step completes and the bag is closed.
    """

    SIGNALS = (signal.SIGINT, signal.SIGTERM)

    def __init__(self) -> None:
        """Start with no signal received."""
        self.signum: Optional[int] = None
        self._previous: dict[int, Any] = {}

    def _on_signal(self, signum: int, _frame: Any) -> None:
        self.signum = signum

    def __enter__(self) -> 'SignalStop':
        """Install the handlers (main thread only)."""
        if threading.current_thread() is threading.main_thread():
            for sig in self.SIGNALS:
                self._previous[sig] = signal.signal(sig, self._on_signal)
        return self

    def __exit__(self, *exc: object) -> None:
        """Restore the previous handlers."""
        for sig, handler in self._previous.items():
            signal.signal(sig, handler)
        self._previous.clear()

    def is_set(self) -> bool:
        """Return whether SIGINT or SIGTERM has come."""
        return self.signum is not None


def close(executor: Optional[Executor], nodes: Sequence[Node], context: Context,
          say: Optional[Callable[[str], None]] = None) -> None:
    """
    Shut a process's ROS side down: the executor, then the nodes (last first), the context.

    Each stage runs even if an earlier one was skipped (executor None); a node that failed
    in its constructor is not in `nodes`.  say(stage), if given, reports each stage done
    ('executor shut down', 'nodes destroyed', 'context shut down'), so that a shutdown
    that hangs shows where.
    """
    report = say or (lambda stage: None)
    if executor is not None:
        executor.shutdown(timeout_sec=1.0)
        report('executor shut down')
    for node in reversed(list(nodes)):
        node.destroy_node()
    report('nodes destroyed')
    rclpy.try_shutdown(context=context)
    report('context shut down')


def run_node(prog: str, description: str, section: Union[str, Sequence[str]],
             factory: Callable[[Context], Union[Node, Sequence[Node]]],
             args: Optional[Sequence[str]] = None) -> int:
    """
    Run one node (or several on one executor) as an executable until SIGINT/SIGTERM.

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
            spin_until(executor, lambda: stop.is_set() or not context.ok())
            # Stages on stderr, so that a shutdown that hangs shows where.
            print(f'{prog}: stopping', file=sys.stderr, flush=True)
            return 0
        finally:
            close(executor, nodes, context,
                  lambda stage: print(f'{prog}: {stage}', file=sys.stderr, flush=True))


# ------------------------------------------------------------------------------- base node
class LoopNode(Node):
    """
    Base of the loop nodes: parameters from the table, SO(3) check, timing and step clock.

    Subclasses set SECTION (their params-file section, also their default node name) and
    implement :meth:`setup` (all publishers, subscriptions and timers).  A bad parameter
    raises NodeConfigError from the constructor, after destroying the half-built node.
    Lockstep nodes take their time from the message stamps (the plant owns /clock) and do
    not read the ROS clock, so use_sim_time is left as given (default false): rclpy's
    TimeSource would add a /clock subscription and a callback per step to every node
    (docs/nodes.md).
    """

    SECTION = ''

    def __init__(self, node_name: Optional[str] = None, *, context: Optional[Context] = None,
                 namespace: Optional[str] = None, cli_args: Optional[list[str]] = None,
                 parameter_overrides: Optional[list[Parameter]] = None) -> None:
        """Create the node, declare and validate its parameters, then call setup()."""
        super().__init__(node_name or self.SECTION, context=context, namespace=namespace,
                         cli_args=cli_args, parameter_overrides=parameter_overrides)
        try:
            self.values = declare_table_parameters(self, self.SECTION)
            group = self.values['group']
            if group != 'SO3':
                raise NodeConfigError(
                    f"{self.SECTION}.group: the ROS nodes support group SO3 only, got "
                    f"'{group}' (SE2, SE3, SL3 run in the simulator: lie-regulator simulate)")
            self.timing = self.values['timing']
            self.steps = StepClock(self.values['start_time'], self.values['control_period'])
            self.setup()
        except NodeConfigError:
            super().destroy_node()
            raise
        except ValueError as err:   # builders: 'section.name: ...'
            super().destroy_node()
            raise NodeConfigError(str(err)) from None
        except BaseException:
            super().destroy_node()
            raise

    def setup(self) -> None:
        """Create publishers, subscriptions and timers (subclasses)."""
        raise NotImplementedError
