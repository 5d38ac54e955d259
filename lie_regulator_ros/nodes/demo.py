"""
``lie-regulator demo``: the closed loop over ROS 2 in one process, in lockstep.

The exosystem, plant and regulator nodes (and the bag recorder, unless ``--no-record``) run
in one process on one executor; the plant owns /clock and the loop advances one control
period per command, as fast as the machine allows.  A small :class:`LoopMonitor` node
subscribes to the ground-truth topics and the regulator's monitoring topics; at the end
the demo prints a summary (final attitude error tr(I - R_e) from the ground-truth topics,
|Omega~|, steps, steps/s, real-time factor, bag path) and writes the error plots into the
run directory (default ``runs/<UTC timestamp>/``; the bag is its ``bag/`` subdirectory).

Recording: the Fast DDS reader limits are raised before ``rclpy.init``
(:func:`lie_regulator_ros.bag.recording.configure_fastdds_reader_limits`) so that the
in-process recorder loses nothing, and the scenario (params file text, path and
overrides) goes into the bag's
``custom_data`` (:mod:`lie_regulator_ros.bag.loopbag`) for ``lie-regulator plot`` and
``lie-regulator replay-regulator``.  SIGINT and SIGTERM stop the loop between two steps
and close the bag properly (exit code 130 or 143).
"""

import argparse
import inspect
import os
from pathlib import Path
import signal
import sys
import threading
import time
from typing import Any, Callable, Iterable, Optional, Sequence

from geometry_msgs.msg import QuaternionStamped
from geometry_msgs.msg import TwistStamped
from geometry_msgs.msg import Vector3Stamped
from geometry_msgs.msg import WrenchStamped
import numpy as np
import rclpy
from rclpy.context import Context
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.signals import SignalHandlerOptions
from rclpy.subscription import Subscription
from sensor_msgs.msg import Imu
from std_msgs.msg import Float64MultiArray

from .. import config
from ..bag.loopbag import scenario_custom_data
from ..bag.recording import configure_fastdds_reader_limits, default_bag_path
from ..lie.so3 import quaternion_to_matrix
from ..scenario_files import default_demo_config
from .exosystem_node import ExosystemNode
from .messages import direction_topic
from .messages import MessageInfoCallback
from .messages import vector3
from .parameters import NodeConfigError
from .plant_node import PlantNode
from .process import close
from .process import DEFAULT_EXECUTOR
from .process import EXECUTORS
from .process import make_executor
from .process import SignalStop
from .process import spin_until
from .qos import observer_qos
from .recorder_node import Recorder
from .regulator_node import RegulatorNode
from .timing import StepClock


_IGNORED_TOPICS = ('/rosout', '/parameter_events')


class LoopMonitor(Node):
    """
    Collect the loop's evaluation topics per step (lockstep; for the demo and the tests).

    Always: ground_truth/attitude (R), reference/attitude (R_d), regulator/metrics and
    regulator/internal_model (in arrival order: one message per step).  full=True also:
    imu (rate), the command topic, measurements/direction_<i> (y).  Everything keyed by
    the step index of the stamp (t_k = start_time + k dt).  Its reader histories
    (:func:`~lie_regulator_ros.nodes.qos.observer_qos`) let it fall 5000 messages per topic
    behind the loop, a stall of seconds, without losing a step.
    """

    def __init__(self, steps: StepClock, *, context: Context, nu: int = 2,
                 mode: str = 'backstepping', full: bool = False, node_name: str = 'monitor',
                 namespace: Optional[str] = None) -> None:
        """Subscribe to the topics (relative names: same namespace as the loop)."""
        super().__init__(node_name, context=context, namespace=namespace,
                         start_parameter_services=False)
        self.steps = steps
        self.truth: dict[int, np.ndarray] = {}
        self.reference: dict[int, np.ndarray] = {}
        self.rate: dict[int, np.ndarray] = {}
        self.command: dict[int, np.ndarray] = {}
        self.y: dict[int, dict[int, np.ndarray]] = {}
        self.metrics: list[list[float]] = []
        self.delta: list[np.ndarray] = []
        qos = observer_qos()     # falls behind a burst or a stall without losing a step
        self.create_subscription(QuaternionStamped, 'ground_truth/attitude',
                                 self._quat(self.truth), qos)
        self.create_subscription(QuaternionStamped, 'reference/attitude',
                                 self._quat(self.reference), qos)
        self.create_subscription(Float64MultiArray, 'regulator/metrics',
                                 lambda m: self.metrics.append(list(m.data)), qos)
        self.create_subscription(Float64MultiArray, 'regulator/internal_model',
                                 lambda m: self.delta.append(np.array(m.data)), qos)
        if full:
            self.create_subscription(Imu, 'imu', self._vec(self.rate, 'angular_velocity'), qos)
            if mode == 'backstepping':
                self.create_subscription(WrenchStamped, 'command/torque',
                                         self._command(lambda m: m.wrench.torque), qos)
            else:
                self.create_subscription(TwistStamped, 'command/body_rate',
                                         self._command(lambda m: m.twist.angular), qos)
            for i in range(nu):
                self.create_subscription(Vector3Stamped, direction_topic('measurements', i),
                                         self._direction(i), qos)

    def _quat(self, store: dict) -> Callable[[QuaternionStamped], None]:
        def callback(msg: QuaternionStamped) -> None:
            q = msg.quaternion
            store[self.steps.step_of(msg.header.stamp)] = quaternion_to_matrix(
                q.x, q.y, q.z, q.w)
        return callback

    def _vec(self, store: dict, field: str) -> Callable[[Any], None]:
        def callback(msg: Any) -> None:
            store[self.steps.step_of(msg.header.stamp)] = vector3(getattr(msg, field))
        return callback

    def _command(self, get: Callable[[Any], Any]) -> Callable[[Any], None]:
        def callback(msg: Any) -> None:
            self.command[self.steps.step_of(msg.header.stamp)] = vector3(get(msg))
        return callback

    def _direction(self, i: int) -> Callable[[Vector3Stamped], None]:
        def callback(msg: Vector3Stamped) -> None:
            k = self.steps.step_of(msg.header.stamp)
            self.y.setdefault(k, {})[i] = vector3(msg.vector)
        return callback

    def attitude_error(self, X_r: Optional[np.ndarray] = None) -> tuple[np.ndarray, np.ndarray]:
        """Return (steps, tr(I - R_e)) with R_e = R^T R_d X_r^-1, for steps with both topics."""
        ks = np.array(sorted(set(self.truth) & set(self.reference)), dtype=int)
        X_r_inv = np.eye(3) if X_r is None else np.linalg.inv(X_r)
        err = np.array([3.0 - np.trace(self.truth[k].T @ self.reference[k] @ X_r_inv)
                        for k in ks])
        return ks, err


def publishers_matched(nodes: Iterable[Node]) -> bool:
    """Return True if each publisher of `nodes` is matched to every subscription in the graph."""
    for node in nodes:
        for pub in node.publishers:
            if pub.topic_name in _IGNORED_TOPICS:
                continue
            graph = len(node.get_subscriptions_info_by_topic(pub.topic_name))
            if pub.get_subscription_count() < graph:
                return False
    return True


def default_run_dir(root: str = 'runs') -> Path:
    """Return ``<root>/<UTC timestamp>`` (``YYYYmmddTHHMMSSZ``), suffixed if it exists."""
    return Path(default_bag_path(root))


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the demo's options (the CLI adds the positional CONFIG if this does not)."""
    parser.add_argument('--duration', type=float, default=None, metavar='S',
                        help='simulated time in s (default: the scenario\'s '
                             'simulation.duration)')
    parser.add_argument('--out', default=None, metavar='DIR',
                        help='run directory for the bag and the plots '
                             '(default runs/<UTC timestamp>)')
    parser.add_argument('--no-record', action='store_true',
                        help='do not record a bag (plots are still written)')
    parser.add_argument('--executor', choices=EXECUTORS, default=DEFAULT_EXECUTOR,
                        help=f'rclpy executor (default {DEFAULT_EXECUTOR}: '
                             'rclpy.experimental.EventsExecutor; single: '
                             'SingleThreadedExecutor)')
    parser.add_argument('--domain-id', type=int, default=None,
                        help='ROS domain id (default: $ROS_DOMAIN_ID or 0); discovery is '
                             'limited to localhost unless ROS_AUTOMATIC_DISCOVERY_RANGE is set')
    parser.add_argument('--no-plots', action='store_true', help='do not write plots')


def _print(text: str) -> None:
    print(text, flush=True)


def run(args: argparse.Namespace) -> int:
    """Run the demo; return the exit code (0 ok, 2 bad scenario, 1 loop failure)."""
    path = getattr(args, 'config', None)
    if path is None:
        path = default_demo_config()
    try:
        scenario = config.load_scenario(path)
    except ValueError as err:
        print(f'demo: error: {err}', file=sys.stderr)
        return 2
    if scenario.group.name != 'SO3' or scenario.regulator.mode == 'general':
        print(f'demo: error: {path}: /**.group: the ROS nodes support group SO3 with mode '
              f'backstepping or kinematic (got {scenario.group.name}, '
              f'{scenario.regulator.mode}); use lie-regulator simulate', file=sys.stderr)
        return 2
    duration = scenario.duration if args.duration is None else float(args.duration)
    if not duration > 0.0:
        print(f'demo: error: --duration: must be > 0 s, got {duration}', file=sys.stderr)
        return 2
    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    run_dir = Path(args.out) if args.out else default_run_dir()
    record = not getattr(args, 'no_record', False)
    result = run_lockstep(path, duration, run_dir=run_dir, record=record,
                          executor_kind=getattr(args, 'executor', DEFAULT_EXECUTOR),
                          domain_id=getattr(args, 'domain_id', None), progress=_print)
    if result is None:
        return 2
    summary = result['summary']
    _print('\n'.join(f'  {key:<26} {value}' for key, value in summary.items()))
    if not getattr(args, 'no_plots', False):
        _plots(result, scenario, run_dir)
    if result.get('signal'):
        return 128 + int(result['signal'])
    return 0 if result['completed'] else 1


def _plots(result: dict, scenario: config.Scenario, run_dir: Path) -> None:
    try:
        # matplotlib: imported only when plots are drawn
        from ..sim.plots import plot_errors
    except ImportError as err:
        _print(f'demo: plots skipped (lie_regulator_ros.sim.plots not available: {err})')
        return
    try:
        paths = plot_errors(result['t'], result['metrics'], run_dir, f'{scenario.name}_ros',
                            zoom_after=260.0, title=f'{scenario.name} over ROS 2 (lockstep)')
    except Exception as err:  # noqa: B902 - plotting must not fail the demo
        _print(f'demo: plots failed: {err}')
        return
    for p in paths:
        _print(f'  plot                       {p}')


def run_lockstep(path: str, duration: float, *, run_dir: Optional[Path] = None,
                 record: bool = False, executor_kind: str = DEFAULT_EXECUTOR,
                 domain_id: Optional[int] = None, full_monitor: bool = False,
                 extra_ros_args: Iterable[str] = (), namespace: Optional[str] = None,
                 overrides: Optional[dict[str, list[Parameter]]] = None,
                 progress: Optional[Callable[[str], None]] = None,
                 timeout: Optional[float] = None) -> Optional[dict]:
    """
    Run the three nodes (plus recorder) on one executor in lockstep for `duration` s.

    Returns a dict with 'summary' (printable), 't' and 'metrics' (for plot_errors),
    'monitor' (the LoopMonitor, destroyed but with its data), 'plant_state',
    'regulator_state', 'steps', 'wall_s', 'completed', 'bag' (path or None), 'signal'
    (the number of a SIGINT/SIGTERM that stopped the run, or None); None if a node refused
    its parameters (the reason is printed).  `namespace` puts the loop (and
    the monitor) in a namespace; `overrides` maps a node section to extra parameters
    (recorded in the bag's custom_data with the scenario).
    """
    if record:
        configure_fastdds_reader_limits()   # before the first rclpy.init of the process
    with SignalStop() as stop:
        return _run_lockstep(path, duration, stop, run_dir=run_dir, record=record,
                             executor_kind=executor_kind, domain_id=domain_id,
                             full_monitor=full_monitor, extra_ros_args=extra_ros_args,
                             namespace=namespace, overrides=overrides, progress=progress,
                             timeout=timeout)


def _run_lockstep(path: str, duration: float, stop: SignalStop, *, run_dir: Optional[Path],
                  record: bool, executor_kind: str, domain_id: Optional[int],
                  full_monitor: bool, extra_ros_args: Iterable[str], namespace: Optional[str],
                  overrides: Optional[dict[str, list[Parameter]]],
                  progress: Optional[Callable[[str], None]],
                  timeout: Optional[float]) -> Optional[dict]:
    scenario = config.load_scenario(path)
    say = progress or (lambda text: None)
    context = Context()
    signals = (SignalHandlerOptions.NO if threading.current_thread() is threading.main_thread()
               else SignalHandlerOptions.ALL)
    rclpy.init(context=context, domain_id=domain_id, signal_handler_options=signals)
    ros_args = ['--ros-args', '--params-file', str(path), *extra_ros_args]
    # Explicit overrides win over the params file (a -p value would lose to a node section).
    lockstep = [Parameter('timing', value='lockstep')]
    nodes: list[Node] = []
    recorder = None
    executor = None
    bag_note = 'not recorded (--no-record)'
    try:
        try:
            extra = overrides or {}
            exo = ExosystemNode(context=context, cli_args=list(ros_args), namespace=namespace,
                                parameter_overrides=lockstep + extra.get('exosystem', []))
            nodes.append(exo)
            plant = PlantNode(context=context, autostart=False, cli_args=list(ros_args),
                              namespace=namespace, parameter_overrides=lockstep + [
                                  Parameter('duration', value=float(duration))]
                              + extra.get('plant', []))
            nodes.append(plant)
            reg = RegulatorNode(context=context, cli_args=list(ros_args), namespace=namespace,
                                parameter_overrides=lockstep + extra.get('regulator', []))
            nodes.append(reg)
        except NodeConfigError as err:
            print(f'demo: error: {err}', file=sys.stderr)
            return None
        monitor = LoopMonitor(plant.steps, context=context, nu=plant.nu, mode=reg.mode,
                              full=full_monitor, namespace=namespace)
        nodes.append(monitor)
        if record:
            recorded = {'plant': {'duration': float(duration)}}
            for section, params in (overrides or {}).items():
                recorded.setdefault(section, {}).update({p.name: p.value for p in params})
            # The loop's topics are tapped: no in-process subscriptions (recorder_node).
            recorder, bag_note = _make_recorder(context, run_dir, path, recorded,
                                                tap=[exo, plant, reg])
            if recorder is not None:
                nodes.append(recorder)
        executor = make_executor(context, executor_kind)
        for node in nodes:
            executor.add_node(node)
        loop_nodes = [exo, plant, reg, monitor]
        published = {p.topic_name for n in loop_nodes for p in n.publishers} \
            - set(_IGNORED_TOPICS)

        def ready() -> bool:
            if recorder is not None and not published <= set(recorder.recorded_topics):
                return False
            return plant.endpoints_matched() and publishers_matched(loop_nodes)

        if not spin_until(executor, lambda: ready() or stop.signum is not None,
                          timeout=20.0, poll=0.01, wake=stop.future):
            say('demo: warning: endpoints not all matched after 20 s; starting anyway '
                '(the watchdog re-publishes lost steps)')
        n_steps = plant.last_step
        say(f'demo: {scenario.name}: {n_steps} steps of {plant.steps.dt} s '
            f'({duration:g} s simulated), executor {executor_kind}, '
            f'bag {"on" if recorder is not None else "off"}')
        start = time.perf_counter()
        if stop.signum is None:
            plant.start()
        next_report = 0.1
        deadline = None if timeout is None else start + timeout
        interrupted = False
        try:
            while not plant.finished:
                if stop.signum is not None:
                    interrupted = True
                    say(f'demo: {signal.Signals(stop.signum).name} received; closing')
                    break
                spin_until(executor, lambda: (
                    plant.finished or stop.signum is not None
                    or plant.k >= next_report * n_steps
                    or (deadline is not None and time.perf_counter() > deadline)),
                    poll=0.05, wake=(plant.finished_future, stop.future))
                if plant.k >= next_report * n_steps:
                    wall = time.perf_counter() - start
                    say(f'demo: t = {plant.steps.time_of(plant.k):8.2f} s  '
                        f'({plant.k / max(wall, 1e-9):6.0f} steps/s)')
                    while plant.k >= next_report * n_steps:
                        next_report += 0.1
                if deadline is not None and time.perf_counter() > deadline:
                    break
        except KeyboardInterrupt:
            interrupted = True
            say('demo: interrupted; closing')
        wall = time.perf_counter() - start
        # Let the last step's outputs reach the monitor and the recorder.
        last = plant.k
        spin_until(executor, lambda: len(monitor.metrics) > last and last in monitor.truth,
                   timeout=2.0, poll=0.01)
        spin_until(executor, lambda: False, timeout=0.05)
        bag_path = None
        if recorder is not None:
            meta = recorder.close()
            bag_path = recorder.bag_path
            count = meta.message_count if meta is not None else recorder.message_count
            bag_note = f'{bag_path} ({count} messages)'
        steps = plant.k
        ks, att = monitor.attitude_error(scenario.regulator.measurements.X_r)
        metrics_arr = np.array(monitor.metrics) if monitor.metrics else np.zeros((0, 3))
        t = np.array([plant.steps.time_of(int(k)) for k in ks])
        rate_err = None
        if reg.mode == 'backstepping' and len(metrics_arr) >= len(ks):
            rate_err = metrics_arr[ks, 1]
        im_err = None
        if monitor.delta and scenario.values['regulator']['internal_model'] == 'full' \
                and scenario.regulator.internal_model.state_dim == \
                scenario.exosystem.state_dim and len(monitor.delta) >= len(ks):
            w = _exosystem_states(scenario, ks, plant.steps.dt)
            im_err = np.linalg.norm(w - np.stack([monitor.delta[k] for k in ks]), axis=1)
        sim_time = plant.steps.time_of(steps)
        summary = {
            'scenario': f'{scenario.name} ({path})',
            'steps': f'{steps} of {n_steps}' + (' (interrupted)' if interrupted else ''),
            'simulated time': f'{sim_time:.2f} s',
            'wall time': f'{wall:.2f} s',
            'steps/s': f'{steps / max(wall, 1e-9):.0f}',
            'real-time factor': f'{sim_time / max(wall, 1e-9):.2f}',
            'executor': executor_kind,
            'final tr(I - R_e)': f'{att[-1]:.3e}' if len(att) else 'n/a',
            'final |Omega~| (rad/s)': (f'{rate_err[-1]:.3e}' if rate_err is not None
                                       and len(rate_err) else 'n/a'),
            'final |w - delta|': f'{im_err[-1]:.3e}' if im_err is not None else 'n/a',
            'regulator rejected': str(reg.rejected),
            'watchdog re-publications': str(plant.watchdog_republished),
            'bag': bag_note,
        }
        return {
            'summary': summary, 't': t,
            'metrics': {'attitude_error': att, 'rate_error': rate_err,
                        'internal_model_error': im_err},
            'monitor': monitor, 'plant_state': plant.state, 'regulator_state': reg.state,
            'steps': steps, 'wall_s': wall, 'completed': plant.finished and not interrupted,
            'signal': stop.signum,
            'bag': bag_path, 'steps_per_s': steps / max(wall, 1e-9),
            'graph': {node.get_name(): node.get_subscriber_names_and_types_by_node(
                node.get_name(), node.get_namespace()) for node in (exo, plant, reg)},
            'published': sorted(published),
        }
    finally:
        close(executor, nodes, context)


def message_info_compat(node: Node) -> None:
    """Make `node`'s with-message-info subscriptions (now and later) work on any executor."""
    def wrap(sub: Subscription) -> Subscription:
        # (msg, info) callbacks: two parameters, as rclpy tells the callback types apart
        if len(inspect.signature(sub.callback).parameters) == 2 \
                and not isinstance(sub.callback, MessageInfoCallback):
            sub.callback = MessageInfoCallback(sub.callback)
        return sub

    for sub in node.subscriptions:
        wrap(sub)
    create = node.create_subscription
    node.create_subscription = lambda *a, **kw: wrap(create(*a, **kw))


def _exosystem_states(scenario: config.Scenario, ks: np.ndarray, dt: float) -> np.ndarray:
    """Return w(k dt) for the steps ks: expm(S dt) powers, re-synchronised every 1000 steps."""
    exo = scenario.exosystem
    phi = exo.transition(dt)
    out = np.empty((len(ks), exo.state_dim))
    w, at = exo.w0.copy(), 0
    for j, k in enumerate(ks):
        if k - at > 1000 or k < at:
            at = int(k) - int(k) % 1000
            w = exo.state_at(at * dt)
        while at < k:
            w = phi @ w
            at += 1
        out[j] = w
    return out


def _make_recorder(context: Context, run_dir: Optional[Path], scenario_path: str,
                   overrides: dict[str, dict[str, Any]], tap: Sequence[Node] = ()
                   ) -> tuple[Any, str]:
    bag_dir = Path(run_dir or default_run_dir()) / 'bag'
    bag_dir.parent.mkdir(parents=True, exist_ok=True)
    try:
        recorder = Recorder(bag_path=str(bag_dir), context=context, tap=tap,
                            custom_data=scenario_custom_data(scenario_path, overrides))
    except Exception as err:  # noqa: B902 - the demo runs without a bag if it must
        return None, f'not recorded ({err})'
    message_info_compat(recorder)
    return recorder, str(bag_dir)


def main(argv: Optional[list[str]] = None) -> int:
    """Run the demo as ``python -m lie_regulator_ros.nodes.demo [CONFIG] [options]``."""
    parser = argparse.ArgumentParser(prog='lie-regulator demo', description=__doc__.split(
        '\n\n')[0].strip())
    add_arguments(parser)
    parser.add_argument('config', nargs='?', default=default_demo_config(), metavar='CONFIG',
                        help='scenario file (default config/paper_so3_backstepping.yaml)')
    return run(parser.parse_args(argv))


if __name__ == '__main__':
    sys.exit(main())
