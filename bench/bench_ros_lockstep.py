"""
Benchmark: the ROS loop in lockstep vs the bare rclpy ping-pong floor; the recorder's cost.

* Loop (``measure('loop', ...)``): the exosystem, plant and regulator nodes of
  ``lie_regulator_ros.nodes`` in one process on one executor, paper backstepping scenario
  (config/paper_so3_backstepping.yaml, timing lockstep, plant duration unlimited), no
  recorder and no monitor: what ``lie-regulator demo`` runs minus its LoopMonitor.  The
  executor is spun with ``spin_until_future_complete``; a probe wrapped around the plant's
  command callback (one extra Python call per step) counts the steps of a wall-time window
  after a warm-up, with the process CPU time, and completes the future.
* Floor (``measure('floor', ...)``): bench/ros_pingpong.py, the same 13 publications per
  step (types, QoS, subscriptions, causality) between three bare nodes that compute
  nothing, same probe, with rclpy message objects; ``'serialized_floor'`` the same
  ping-pong with serialised messages and raw subscriptions (no message conversion, as the
  package's nodes do), on the EventsExecutor.
* Executors: rclpy.experimental.EventsExecutor ('events', the package's default),
  SingleThreadedExecutor ('single'), MultiThreadedExecutor ('multi', 2 threads on this
  machine); loop and floor back to back, alternating order, 3 repetitions.  Judged on the
  rate per CPU-second (1 / process CPU time per step), because the wall rate of a run on
  this shared machine follows the CPU share it got; wall rates are reported next to it.
* Recorder: in a child process (Fast DDS reader limits raised before rclpy.init, as the
  demo does when recording, for both variants) the loop with and without the in-process
  :class:`~lie_regulator_ros.nodes.recorder_node.Recorder` on the EventsExecutor:
  judged in one session, recording and paused (``Recorder.pause``: the taps are removed)
  in turn, ABBA windows (:class:`AlternatingProbe`); also separate sessions, interleaved,
  with the tapping and with the subscribing recorder.
* Three processes: the console scripts ``exosystem_node``, ``plant_node``,
  ``regulator_node`` (EventsExecutor) vs the ping-pong as three processes; steps/s from the
  plant's own start/finish lines (log time stamps), one pair.
* When a target is missed: cProfile of the loop (and of the loop with the recorder) and
  the time of every subscription callback per step, loop and floor.

Every context runs with ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST on its own domain:
90 (in-process), 91 (three processes), 94 (recorder child).
"""

import contextlib
import json
import os
from pathlib import Path
import re
import subprocess
import sys
import tempfile
import time
from typing import Any, Callable, Iterator, Optional

import harness
import numpy as np

NAME = 'ros_lockstep'
DOMAIN_INPROC, DOMAIN_PROCS, DOMAIN_RECORDER = 90, 91, 94
TARGET_FLOOR = 0.70
TARGET_RECORDER_LOSS = 0.10
ALTERNATING_PAIRS, ALTERNATING_WINDOW_S = 40, 0.25
os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
os.environ.pop('ROS_STATIC_PEERS', None)

import ros_pingpong  # noqa: E402 (after the discovery range is set)


def _log(msg: str) -> None:
    print(f'[{NAME}] {msg}', flush=True)


def loop_shape() -> ros_pingpong.LoopShape:
    """Return the floor's shape for the paper scenario (directions, delta size, periods)."""
    from lie_regulator_ros import config
    scenario = config.load_scenario(str(harness.SCENARIO))
    dt = scenario.control_period
    reg = scenario.values['regulator']
    return ros_pingpong.LoopShape(
        nu=scenario.regulator.measurements.y_ring.shape[0],
        delta_size=scenario.regulator.internal_model.state_dim,
        diag_every=int(round(reg['diagnostics_period'] / dt)),
        start_ns=int(round(reg['start_time'] * 1e9)), dt_ns=int(round(dt * 1e9)))


def build_loop(context: Any, steps: int = 0) -> list:
    """Return the loop nodes (exosystem, plant, regulator); `steps` > 0 stops the plant."""
    from rclpy.parameter import Parameter
    from lie_regulator_ros.nodes.exosystem_node import ExosystemNode
    from lie_regulator_ros.nodes.plant_node import PlantNode
    from lie_regulator_ros.nodes.regulator_node import RegulatorNode
    ros_args = ['--ros-args', '--params-file', str(harness.SCENARIO)]
    lockstep = [Parameter('timing', value='lockstep')]
    nodes = []
    try:
        nodes.append(ExosystemNode(context=context, cli_args=list(ros_args),
                                   parameter_overrides=list(lockstep)))
        nodes.append(PlantNode(context=context, autostart=False, cli_args=list(ros_args),
                               parameter_overrides=lockstep + [
                                   Parameter('duration', value=steps * loop_shape().dt_ns
                                             / 1e9)]))
        nodes.append(RegulatorNode(context=context, cli_args=list(ros_args),
                                   parameter_overrides=list(lockstep)))
    except BaseException:
        for node in nodes:
            node.destroy_node()
        raise
    return nodes


def _probe_plant(plant: Any, probe: ros_pingpong.StepProbe) -> None:
    """Wrap the real plant's command callback so that `probe` sees every step."""
    sub = plant._sub_cmd
    original = sub.callback

    def on_command(msg: Any) -> None:
        k = plant.k
        original(msg)
        if plant.k != k:
            probe(plant.k)

    sub.callback = on_command


@contextlib.contextmanager
def session(kind: str, executor_kind: str, domain: int, record: bool = False,
            bag_dir: Optional[str] = None, steps: int = 0) -> Iterator[dict]:
    """
    Build the loop ('loop') or the floor ('floor') in a fresh context, matched and ready.

    Yields {'nodes', 'plant', 'executor', 'recorder', 'setup_s', 'attach'}; ``attach(probe)``
    makes the probe see every step; `steps` > 0 stops the plant after that many steps.
    Everything is destroyed on exit.
    """
    import rclpy
    from rclpy.context import Context
    context = Context()
    rclpy.init(context=context, domain_id=domain)
    nodes: list = []
    executor = None
    recorder = None
    t_setup = time.perf_counter()
    try:
        if kind == 'loop':
            nodes = build_loop(context, steps)
            plant = nodes[1]

            def attach(probe: ros_pingpong.StepProbe) -> None:
                _probe_plant(plant, probe)
        else:
            nodes = list(ros_pingpong.build_pingpong(
                context, loop_shape(), steps, serialized=kind == 'serialized_floor'))
            plant = nodes[1]

            def attach(probe: ros_pingpong.StepProbe) -> None:
                plant.on_step = probe
        if record == 'null':
            recorder = NullRecorder(nodes, context=context)
        elif record:
            from lie_regulator_ros.nodes.recorder_node import Recorder
            recorder = Recorder(bag_path=bag_dir, context=context,
                                tap=nodes if record == 'tap' else ())
        executor = ros_pingpong.make_executor(context, executor_kind)
        for node in nodes + ([recorder] if recorder is not None else []):
            executor.add_node(node)
        published = {p.topic_name for n in nodes for p in n.publishers} - set(
            ros_pingpong.IGNORED_TOPICS)

        def ready() -> bool:
            if recorder is not None and not published <= set(recorder.recorded_topics):
                return False
            return (ros_pingpong.publishers_matched(nodes)
                    and ros_pingpong.subscriptions_matched(nodes))

        if not ros_pingpong.wait_until(executor, ready, 20.0):
            raise RuntimeError(f'{kind}/{executor_kind}: endpoints not matched after 20 s')
        # Settle as the plant's start_delay does (late matches, recorder subscriptions).
        ros_pingpong.wait_until(executor, lambda: False, 0.3)
        yield {'nodes': nodes, 'plant': plant, 'executor': executor, 'recorder': recorder,
               'setup_s': time.perf_counter() - t_setup, 'attach': attach}
    finally:
        if executor is not None:
            executor.shutdown(timeout_sec=1.0)
        for node in reversed(nodes + ([recorder] if recorder is not None else [])):
            node.destroy_node()
        rclpy.try_shutdown(context=context)


class NullRecorder:
    """
    Build a node that subscribes like the recorder (raw, with message info) and does nothing.

    It holds one raw subscription per published topic of `nodes`, with the QoS the recorder
    would request (bag/qos.py adapt_request_to_offers, keep_all) and an empty callback
    taking (bytes, info): what rclpy costs to deliver every message once more in the
    process, the floor of any rclpy-based in-process recorder.
    """

    def __new__(cls, nodes: list, *, context: Any) -> Any:
        """Return the rclpy node (a plain Node with the subscriptions)."""
        from rclpy.node import Node
        from lie_regulator_ros.bag import qos as qos_mod
        from lie_regulator_ros.nodes.messages import MessageInfoCallback
        node = Node('null_recorder', context=context)
        topics = {}
        for n in nodes:
            for pub in n.publishers:
                if pub.topic_name not in ros_pingpong.IGNORED_TOPICS:
                    topics[pub.topic_name] = pub.msg_type
        node.subscribed_topics = node.recorded_topics = []
        for name, msg_type in sorted(topics.items()):
            offers = qos_mod.profiles_from_endpoints(node.get_publishers_info_by_topic(name))
            request = qos_mod.adapt_request_to_offers(offers, depth=None)
            node.create_subscription(msg_type, name, MessageInfoCallback(lambda d, i: None),
                                     qos_mod.profile_to_rclpy(request), raw=True)
            node.subscribed_topics.append(name)
        node.close = lambda: None
        return node


def _spin_window(s: dict, warmup_s: float, window_s: float,
                 spin: Optional[Callable[[Callable[[], None]], Any]] = None
                 ) -> tuple[ros_pingpong.StepProbe, Any]:
    """Start step 0 and spin until the probe's window is over (optionally through `spin`)."""
    from rclpy.task import Future
    future = Future()
    probe = ros_pingpong.StepProbe(warmup_s, window_s, future)
    s['attach'](probe)
    s['plant'].start()

    def run_it() -> None:
        s['executor'].spin_until_future_complete(future,
                                                 timeout_sec=warmup_s + window_s + 60.0)

    out = run_it() if spin is None else spin(run_it)
    if not probe.done:
        raise RuntimeError(f"loop stalled at step {s['plant'].k}")
    return probe, out


def measure(kind: str, executor_kind: str, warmup_s: float, window_s: float,
            domain: int, record: bool = False, bag_dir: Optional[str] = None) -> dict:
    """Run the loop ('loop') or the floor ('floor') once in a fresh context; return its rate."""
    with session(kind, executor_kind, domain, record, bag_dir) as s:
        probe, _ = _spin_window(s, warmup_s, window_s)
        out = {'kind': kind, 'executor': executor_kind, 'record': record,
               'steps_per_s': probe.rate, 'window_steps': probe.steps,
               'window_s': probe.t1 - probe.t0, 'cpu_us_per_step': probe.cpu_per_step_us,
               'steps_per_cpu_s': 1e6 / probe.cpu_per_step_us, 'setup_s': s['setup_s']}
        if s['recorder'] is not None:
            meta = s['recorder'].close()
            out['recorded_messages'] = getattr(meta, 'message_count', None)
        if kind == 'loop':
            out['watchdog_republished'] = s['plant'].watchdog_republished
            out['regulator_rejected'] = s['nodes'][2].rejected
        return out


def profile_run(kind: str, window_s: float, domain: int, record: bool = False,
                bag_dir: Optional[str] = None, top: int = 20) -> dict:
    """Profile one run on the EventsExecutor with cProfile (callbacks run in this thread)."""
    with session(kind, 'events', domain, record, bag_dir) as s:
        probe, prof = _spin_window(s, 0.2, window_s,
                                   lambda fn: harness.profile_top(fn, top=top))
        prof['steps_per_s_under_profile'] = probe.rate
        return prof


def callback_breakdown(kind: str, window_s: float, domain: int) -> dict:
    """
    Time every subscription callback of one run (EventsExecutor); return us per step.

    Each callback is wrapped by a perf_counter pair (a few 0.1 us each); the rest of the
    wall time per step is the executor (take, deserialise, dispatch) and the timers.
    """
    with session(kind, 'events', domain) as s:
        spent: dict[str, float] = {}
        for node in s['nodes']:
            for sub in node.subscriptions:
                if sub.topic_name in ros_pingpong.IGNORED_TOPICS:
                    continue
                key = (f'{node.get_name()} {sub.topic_name} '
                       f'({sub.qos_profile.reliability.name.lower()})')
                spent[key] = 0.0

                def timed_cb(msg: Any, _cb: Callable = sub.callback, _key: str = key) -> None:
                    t0 = time.perf_counter()
                    _cb(msg)
                    spent[_key] += time.perf_counter() - t0

                sub.callback = timed_cb
        t0 = time.perf_counter()
        probe, _ = _spin_window(s, 0.0, window_s)
        steps = s['plant'].k
        wall = time.perf_counter() - t0
        per_step = {key: 1e6 * v / steps for key, v in spent.items()}
        return {'kind': kind, 'steps': steps, 'wall_us_per_step': 1e6 * wall / steps,
                'callbacks_us_per_step': per_step,
                'callbacks_total_us_per_step': sum(per_step.values()),
                'steps_per_s': probe.rate}


# ------------------------------------------------------------------------ recorder child
class AlternatingProbe:
    """
    Windows of `window_s` after a warm-up, recording and paused in turn (ABBA order).

    Called with the step index after each step (as ros_pingpong.StepProbe); at each window
    boundary it calls ``toggle(recording)`` for the next window and stores (recording,
    steps, wall s, process CPU s) of the one that ended; completes `future` after
    `windows` windows.  Window 2j and 2j+1 form a pair, one of each state.
    """

    def __init__(self, warmup_s: float, window_s: float, windows: int,
                 toggle: Callable[[bool], None], future: Any) -> None:
        """Start the warm-up at the first step."""
        self.warmup_s, self.window_s, self.windows = warmup_s, window_s, windows
        self.toggle, self.future = toggle, future
        self.results: list[dict] = []
        self.done = False
        self._t_first: Optional[float] = None
        self._open: Optional[tuple] = None

    @staticmethod
    def recording(i: int) -> bool:
        """Return the state of window i: on, off, off, on, on, off, ..."""
        return ((i + 1) // 2) % 2 == 0

    def _start(self, i: int, k: int, now: float) -> None:
        self.toggle(self.recording(i))
        self._open = (i, k, now, time.process_time())

    def __call__(self, k: int) -> None:
        """Take step k."""
        if self.done:
            return
        now = time.perf_counter()
        if self._t_first is None:
            self._t_first = now
        elif self._open is None:
            if now - self._t_first >= self.warmup_s:
                self._start(0, k, now)
        elif now - self._open[2] >= self.window_s:
            i, k0, t0, cpu0 = self._open
            self.results.append({'window': i, 'recording': self.recording(i),
                                 'steps': k - k0, 'wall_s': now - t0,
                                 'cpu_us_per_step': 1e6 * (time.process_time() - cpu0)
                                 / max(1, k - k0)})
            if i + 1 == self.windows:
                self.done = True
                self.future.set_result(True)
            else:
                self._start(i + 1, k, now)

    def pair_ratios(self) -> list[float]:
        """Return per pair: CPU per step paused / recording (steps per CPU-s kept)."""
        out = []
        for a, b in zip(self.results[0::2], self.results[1::2]):
            on, off = (a, b) if a['recording'] else (b, a)
            out.append(off['cpu_us_per_step'] / on['cpu_us_per_step'])
        return out


def alternating_recorder(warmup_s: float, window_s: float, windows: int,
                         bag_dir: str) -> dict:
    """
    Run the loop with the tapping recorder in one session, paused and recording in turn.

    The same nodes, executor and recorder in every window, so neither set-up nor slow
    drifts of the shared machine's speed differ between the two sides of a pair.
    """
    from rclpy.task import Future
    with session('loop', 'events', DOMAIN_RECORDER, 'tap', bag_dir) as s:
        recorder = s['recorder']
        future = Future()
        probe = AlternatingProbe(warmup_s, window_s, windows,
                                 lambda on: recorder.resume() if on else recorder.pause(),
                                 future)
        s['attach'](probe)
        s['plant'].start()
        s['executor'].spin_until_future_complete(
            future, timeout_sec=warmup_s + windows * window_s + 60.0)
        if not probe.done:
            raise RuntimeError(f"loop stalled at step {s['plant'].k}")
        recorder.resume()
        meta = recorder.close()
        return {'windows': probe.results, 'pair_ratios': probe.pair_ratios(),
                'recorded_messages': meta.message_count, 'window_s': window_s}


def recorder_child(warmup_s: float, window_s: float, reps: int) -> dict:
    """Run in the child: loop with and without the recorder, interleaved (same process)."""
    from lie_regulator_ros.bag.recording import configure_fastdds_reader_limits
    profile = configure_fastdds_reader_limits()
    runs = []
    with tempfile.TemporaryDirectory(prefix='bench_ros_rec_') as tmp:
        # The judged one-session run first, in the fresh process (before the sessions
        # below have created and destroyed a dozen contexts).
        alternating = alternating_recorder(warmup_s, ALTERNATING_WINDOW_S,
                                           2 * (1 if reps == 1 else ALTERNATING_PAIRS),
                                           str(Path(tmp) / 'bag_alternating'))
        for rep in range(reps):
            order = ('tap', False, True)
            for record in (order if rep % 2 == 0 else order[::-1]):
                res = measure('loop', 'events', warmup_s, window_s, DOMAIN_RECORDER,
                              record=record, bag_dir=str(Path(tmp) / f'bag{rep}_{record}'))
                label = {'tap': 'with the tapping', True: 'with the subscribing',
                         False: 'without'}[record]
                print(f"[{NAME}] recorder child: {label} recorder "
                      f"{res['steps_per_s']:.0f} steps/s, {res['cpu_us_per_step']:.0f} us "
                      'CPU/step', file=sys.stderr, flush=True)
                res['rep'] = rep
                runs.append(res)
        # rclpy's own share: the floor with and without a recorder that does nothing.
        null_runs = []
        for rep in range(reps):
            for record in (('null', False) if rep % 2 == 0 else (False, 'null')):
                res = measure('floor', 'events', warmup_s, window_s, DOMAIN_RECORDER,
                              record=record)
                res['rep'] = rep
                null_runs.append(res)
        loss = 1.0 - harness.median(alternating['pair_ratios'])
        prof = None
        if loss >= TARGET_RECORDER_LOSS:
            prof = profile_run('loop', window_s, DOMAIN_RECORDER, record='tap',
                               bag_dir=str(Path(tmp) / 'bag_profile'), top=25)
    return {'fastdds_profile': profile, 'runs': runs, 'null_runs': null_runs, 'profile': prof,
            'alternating': alternating}


def run_recorder(warmup_s: float, window_s: float, reps: int) -> dict:
    """Start the recorder child process; return its runs."""
    env = dict(os.environ, ROS_DOMAIN_ID=str(DOMAIN_RECORDER))
    env.pop('_ROS_WHEELS_BOOTSTRAP_COMPLETE', None)
    cmd = [sys.executable, str(Path(__file__).resolve()), '--recorder-child',
           json.dumps([warmup_s, window_s, reps])]
    proc = subprocess.run(cmd, cwd=str(harness.REPO_DIR), env=env, capture_output=True,
                          text=True, timeout=600)
    sys.stderr.write(proc.stderr[-2000:] if proc.returncode else '')
    if proc.returncode != 0:
        raise RuntimeError(f'recorder child failed ({proc.returncode}): {proc.stderr[-800:]}')
    return json.loads(proc.stdout.strip().splitlines()[-1])


# ------------------------------------------------------------------------ three processes
_LOG_TIME = re.compile(r'\[(\d+\.\d+)\] \[plant\]: plant: (starting lockstep|finished after '
                       r'(\d+) steps)')


def _proc_env(domain: int) -> dict:
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain), PYTHONUNBUFFERED='1',
               ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST')
    env.pop('_ROS_WHEELS_BOOTSTRAP_COMPLETE', None)
    return env


def _stop(procs: dict) -> dict:
    """SIGINT the processes, wait, kill stragglers; return their outputs."""
    import signal
    for proc in procs.values():
        if proc.poll() is None:
            proc.send_signal(signal.SIGINT)
    outputs = {}
    for name, proc in procs.items():
        try:
            outputs[name] = proc.communicate(timeout=20)[0]
        except subprocess.TimeoutExpired:
            proc.kill()
            outputs[name] = proc.communicate()[0]
    return outputs


def three_process(kind: str, steps: int, domain: int) -> dict:
    """Run the loop ('loop': console scripts) or the floor as three processes."""
    bindir = Path(sys.executable).parent
    params = ['--ros-args', '--params-file', str(harness.SCENARIO)]
    dt = 0.01
    if kind == 'loop':
        cmds = {exe: [str(bindir / exe)] + params for exe in
                ('exosystem_node', 'regulator_node')}
        cmds['plant_node'] = [str(bindir / 'plant_node')] + params + [
            '-p', f'duration:={steps * dt:g}', '-p', 'start_delay:=1.0']
    else:
        script = str(harness.BENCH_DIR / 'ros_pingpong.py')
        cmds = {role: [sys.executable, script, '--role', role] for role in
                ('exosystem', 'regulator')}
        cmds['plant'] = [sys.executable, script, '--role', 'plant', '--steps', str(steps),
                         '--start-delay', '1.0']
    procs = {}
    try:
        for name, cmd in cmds.items():
            procs[name] = subprocess.Popen(cmd, env=_proc_env(domain), cwd=str(harness.REPO_DIR),
                                           stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                                           stderr=subprocess.STDOUT, text=True)
        plant = 'plant_node' if kind == 'loop' else 'plant'
        start = finish = None
        done = 0
        deadline = time.monotonic() + 120.0
        for line in procs[plant].stdout:
            if kind == 'loop':
                m = _LOG_TIME.search(line)
                if m and m.group(2).startswith('starting'):
                    start = float(m.group(1))
                elif m:
                    finish, done = float(m.group(1)), int(m.group(3))
                    break
            else:
                if line.startswith('pingpong: start'):
                    start = float(line.split()[-1])
                elif line.startswith('pingpong: finished'):
                    finish, done = float(line.split()[-1]), int(line.split()[2])
                    break
            if time.monotonic() > deadline:
                break
    finally:
        outputs = _stop(procs)
    if start is None or finish is None:
        raise RuntimeError(f'three-process {kind}: no start/finish line: '
                           f'{ {k: v[-400:] for k, v in outputs.items()} }')
    return {'kind': kind, 'steps': done, 'wall_s': finish - start,
            'steps_per_s': done / (finish - start)}


# ----------------------------------------------------------------------------------- run
def _med(runs: list, **match: Any) -> float:
    vals = [r['steps_per_s'] for r in runs if all(r.get(k) == v for k, v in match.items())]
    return harness.median(vals) if vals else float('nan')


def _pair_ratio(runs: list, field: str, num: Any, den: Any, value: str = 'steps_per_s',
                **match: Any) -> float:
    """Return the median over repetitions of value(field=num) / value(field=den)."""
    ratios = []
    for rep in sorted({r['rep'] for r in runs}):
        sel = [r for r in runs if r['rep'] == rep
               and all(r.get(k) == v for k, v in match.items())]
        a = [r[value] for r in sel if r[field] == num]
        b = [r[value] for r in sel if r[field] == den]
        if a and b:
            ratios.append(a[0] / b[0])
    return harness.median(ratios) if ratios else float('nan')


def _runs_text(runs: list, **match: Any) -> str:
    return ', '.join(f"{r['steps_per_s']:.0f}" for r in runs
                     if all(r.get(k) == v for k, v in match.items()))


EXECUTOR_LABELS = {'events': 'EventsExecutor (package default)',
                   'single': 'SingleThreadedExecutor', 'multi': 'MultiThreadedExecutor'}


def _cpu_med(runs: list, **match: Any) -> float:
    vals = [r['cpu_us_per_step'] for r in runs
            if all(r.get(k) == v for k, v in match.items())]
    return harness.median(vals) if vals else float('nan')


def run(quick: bool) -> dict:
    """Run the benchmark; quick: shorter windows, one repetition."""
    warmup, window = (0.3, 1.0) if quick else (0.3, 1.5)
    reps = 1 if quick else 3
    # The target executor gets more pairs: the machine is shared and pairs vary by ~1.5x.
    reps_of = {ex: (1 if quick else 5) if ex == 'events' else reps
               for ex in ros_pingpong.EXECUTOR_KINDS}
    window_of = {ex: (window if quick else 3.0) if ex == 'events' else window
                 for ex in ros_pingpong.EXECUTOR_KINDS}
    kinds = ros_pingpong.EXECUTOR_KINDS
    runs: list[dict] = []
    phases: dict[str, float] = {}
    t0 = time.perf_counter()
    for rep in range(max(reps_of.values())):
        for ex in kinds:
            if rep >= reps_of[ex]:
                continue
            kinds_here = ('loop', 'floor') + (('serialized_floor',) if ex == 'events' else ())
            for kind in (kinds_here if rep % 2 == 0 else kinds_here[::-1]):
                res = measure(kind, ex, warmup, window_of[ex], DOMAIN_INPROC)
                _log(f"{kind:5s} {ex:6s}: {res['steps_per_s']:7.0f} steps/s, "
                     f"{res['cpu_us_per_step']:6.0f} us CPU/step")
                res['rep'] = rep
                runs.append(res)
    phases['in_process'] = time.perf_counter() - t0
    rows = []
    details: dict[str, Any] = {'warmup_s': warmup, 'window_s': window_of, 'repetitions': reps_of,
                               'in_process_runs': runs, 'shape': loop_shape().__dict__}
    fractions = {}
    for ex in kinds:
        loop = _med(runs, kind='loop', executor=ex)
        floor = _med(runs, kind='floor', executor=ex)
        wall_frac = _pair_ratio(runs, 'kind', 'loop', 'floor', executor=ex)
        frac = fractions[ex] = _pair_ratio(runs, 'kind', 'loop', 'floor',
                                           value='steps_per_cpu_s', executor=ex)
        target = ex == 'events'
        cpu_loop = _cpu_med(runs, kind='loop', executor=ex)
        cpu_floor = _cpu_med(runs, kind='floor', executor=ex)
        rows.append(harness.row(
            f'ROS lockstep loop, 3 nodes in 1 process, {EXECUTOR_LABELS[ex]}: steps per '
            'CPU-second vs the ping-pong floor on the same executor (wall steps/s in '
            'brackets)',
            f'{1e6 / cpu_loop:.0f} steps/CPU-s = {cpu_loop:.0f} us CPU/step ({frac:.0%} of '
            f'the floor); wall {loop:.0f} steps/s ({wall_frac:.0%}; runs '
            f"{_runs_text(runs, kind='loop', executor=ex)})",
            f'{1e6 / cpu_floor:.0f} steps/CPU-s = {cpu_floor:.0f} us CPU/step; wall '
            f"{floor:.0f} steps/s (runs {_runs_text(runs, kind='floor', executor=ex)})",
            frac, f'>= {TARGET_FLOOR:.0%} of the floor' if target else 'report',
            (frac >= TARGET_FLOOR) if target else None,
            loop_steps_per_s=loop, floor_steps_per_s=floor, fraction_of_floor_cpu=frac,
            fraction_of_floor_wall=wall_frac, loop_cpu_us_per_step=cpu_loop,
            floor_cpu_us_per_step=cpu_floor))
    frac_s = _pair_ratio(runs, 'kind', 'loop', 'serialized_floor', value='steps_per_cpu_s',
                         executor='events')
    cpu_loop = _cpu_med(runs, kind='loop', executor='events')
    cpu_sfloor = _cpu_med(runs, kind='serialized_floor', executor='events')
    fractions['serialized'] = frac_s
    rows.append(harness.row(
        'ROS lockstep loop (EventsExecutor) vs the serialised ping-pong floor (the same '
        'messages pre-serialised, raw subscriptions: no message conversion)',
        f'{1e6 / cpu_loop:.0f} steps/CPU-s = {cpu_loop:.0f} us CPU/step ({frac_s:.0%} of '
        'this floor)',
        f'{1e6 / cpu_sfloor:.0f} steps/CPU-s = {cpu_sfloor:.0f} us CPU/step; wall '
        f"{_med(runs, kind='serialized_floor', executor='events'):.0f} steps/s (runs "
        f"{_runs_text(runs, kind='serialized_floor', executor='events')})",
        frac_s, f'>= {TARGET_FLOOR:.0%} of the floor', frac_s >= TARGET_FLOOR,
        fraction_of_floor_cpu=frac_s, loop_cpu_us_per_step=cpu_loop,
        floor_cpu_us_per_step=cpu_sfloor))
    # MultiThreadedExecutor diagnostic: its wait loop polls while a worker holds the GIL,
    # so the hand-off waits for the interpreter's switch interval (5 ms by default).
    switch = sys.getswitchinterval()
    try:
        sys.setswitchinterval(0.0002)
        diag = measure('floor', 'multi', warmup, window, DOMAIN_INPROC)
    finally:
        sys.setswitchinterval(switch)
    details['multi_floor_switchinterval_0.2ms'] = diag
    _log(f"floor multi, sys.setswitchinterval(0.0002): {diag['steps_per_s']:.0f} steps/s")
    best = min(kinds, key=lambda ex: _cpu_med(runs, kind='floor', executor=ex))
    if best != 'events':
        frac = _cpu_med(runs, kind='floor', executor=best) / _cpu_med(
            runs, kind='loop', executor='events')
        rows.append(harness.row(
            f'ROS lockstep loop (EventsExecutor) vs the cheapest floor ({best}), per '
            'CPU-second', f'{frac:.0%} of the floor', '-', frac,
            f'>= {TARGET_FLOOR:.0%} of the floor', frac >= TARGET_FLOOR,
            fraction_of_floor_cpu=frac))

    # The recorder's cost (child process, same executor, interleaved).
    t1 = time.perf_counter()
    # Separate sessions are reported only (the judged figure is the one-session run): two
    # pairs keep make bench under its 10 minutes.
    rec = run_recorder(warmup, window, min(reps, 2))
    rec_runs = rec['runs']
    with_r, without_r = _med(rec_runs, record='tap'), _med(rec_runs, record=False)
    kept = _pair_ratio(rec_runs, 'record', 'tap', False, value='steps_per_cpu_s')
    wall_kept = _pair_ratio(rec_runs, 'record', 'tap', False)
    loss = 1.0 - kept
    cpu_with, cpu_without = _cpu_med(rec_runs, record='tap'), _cpu_med(rec_runs, record=False)
    details['recorder'] = {k: v for k, v in rec.items() if k != 'profile'}
    profile = {}
    if rec.get('profile'):
        profile['loop_with_recorder'] = rec['profile']
    alt = rec['alternating']
    alt_kept = harness.median(alt['pair_ratios'])
    alt_loss = 1.0 - alt_kept
    losses = [1.0 - r for r in alt['pair_ratios']]
    q1, q3 = (float(q) for q in np.percentile(losses, [25, 75]))
    on = [w['cpu_us_per_step'] for w in alt['windows'] if w['recording']]
    off = [w['cpu_us_per_step'] for w in alt['windows'] if not w['recording']]
    rows.append(harness.row(
        'ROS lockstep loop with the in-process MCAP recorder tapping the loop\'s publishers '
        '(as the demo records; EventsExecutor), one session: recording and paused in turn, '
        f"{len(alt['pair_ratios'])} pairs of {alt['window_s']:g} s windows (ABBA): steps "
        'per CPU-second',
        f'{1e6 / harness.median(on):.0f} steps/CPU-s = {harness.median(on):.0f} us CPU/step '
        f'recording (loss {alt_loss:.0%}, median of the pairs; quartiles of the pairs '
        f'{q1:.0%} and {q3:.0%}, range {min(losses):.0%} to {max(losses):.0%})',
        f'{1e6 / harness.median(off):.0f} steps/CPU-s = {harness.median(off):.0f} us '
        'CPU/step paused', alt_kept, f'< {TARGET_RECORDER_LOSS:.0%} loss',
        alt_loss < TARGET_RECORDER_LOSS, loss_cpu=alt_loss,
        cpu_recording_us_per_step=harness.median(on),
        cpu_paused_us_per_step=harness.median(off), pair_losses=losses))
    rows.append(harness.row(
        'The same, separate sessions with and without the tapping recorder (new nodes, '
        'recorder and DDS endpoints each run): steps per CPU-second (wall steps/s in '
        'brackets)',
        f'{1e6 / cpu_with:.0f} steps/CPU-s = {cpu_with:.0f} us CPU/step (loss {loss:.0%}); '
        f'wall {with_r:.0f} steps/s (loss {1.0 - wall_kept:.0%}; runs '
        f"{_runs_text(rec_runs, record='tap')})",
        f'{1e6 / cpu_without:.0f} steps/CPU-s = {cpu_without:.0f} us CPU/step without; '
        f'wall {without_r:.0f} steps/s (runs {_runs_text(rec_runs, record=False)})',
        kept, 'report', None, with_recorder=with_r, without_recorder=without_r, loss_cpu=loss,
        loss_wall=1.0 - wall_kept, cpu_with_us_per_step=cpu_with,
        cpu_without_us_per_step=cpu_without))
    sub_kept = _pair_ratio(rec_runs, 'record', True, False, value='steps_per_cpu_s')
    cpu_sub = _cpu_med(rec_runs, record=True)
    rows.append(harness.row(
        'ROS lockstep loop with the in-process recorder subscribing to every topic (how it '
        'records nodes it cannot tap, e.g. in other processes)',
        f'{1e6 / cpu_sub:.0f} steps/CPU-s = {cpu_sub:.0f} us CPU/step (loss '
        f'{1.0 - sub_kept:.0%}); wall {_med(rec_runs, record=True):.0f} steps/s (runs '
        f'{_runs_text(rec_runs, record=True)})',
        f'{cpu_without:.0f} us CPU/step without', sub_kept, 'report', None,
        loss_cpu=1.0 - sub_kept, cpu_with_us_per_step=cpu_sub))
    null_runs = rec['null_runs']
    per_step = 2 * loop_shape().nu + 9         # publications per step (see ros_pingpong)
    cpu_null = _cpu_med(null_runs, record='null')
    cpu_bare = _cpu_med(null_runs, record=False)
    null_cost = cpu_null - cpu_bare
    null_loss = 1.0 - _pair_ratio(null_runs, 'record', 'null', False, value='steps_per_cpu_s')
    bound = null_cost / (cpu_without + null_cost)
    rows.append(harness.row(
        'rclpy\'s share of recording: the ping-pong floor with a recorder that subscribes '
        'like ours (raw, keep_all, message info) and does nothing (EventsExecutor)',
        f'{cpu_null:.0f} us CPU/step with, {cpu_bare:.0f} without: {null_cost:.0f} us per '
        f'step ({null_cost / per_step:.1f} us per message; floor loss {null_loss:.0%}); on the '
        f'loop this alone is a loss of {bound:.0%}',
        f'subscribing recorder: {cpu_sub - cpu_without:.0f} us per step', None, 'report', None,
        null_cost_us_per_step=null_cost, null_floor_loss=null_loss,
        loop_loss_lower_bound=bound))
    phases['recorder'] = time.perf_counter() - t1

    # Three processes (console scripts vs the ping-pong as processes).
    t2 = time.perf_counter()
    proc_steps = 1000 if quick else 1500
    procs = []
    for kind in ('loop', 'floor'):       # one pair: process start-up dominates its cost
        res = three_process(kind, proc_steps, DOMAIN_PROCS)
        _log(f"three processes {kind}: {res['steps_per_s']:.0f} steps/s")
        procs.append(res)
    p_loop, p_floor = _med(procs, kind='loop'), _med(procs, kind='floor')
    details['three_process_runs'] = procs
    rows.append(harness.row(
        f'ROS lockstep loop, 3 processes (console scripts, EventsExecutor; {proc_steps} '
        'steps): steps/s vs the ping-pong as 3 processes',
        f"{p_loop:.0f} steps/s = {p_loop / p_floor:.0%} of the floor (runs "
        f"{_runs_text(procs, kind='loop')})",
        f"{p_floor:.0f} steps/s (runs {_runs_text(procs, kind='floor')})",
        p_loop / p_floor, 'report', None, loop_steps_per_s=p_loop, floor_steps_per_s=p_floor,
        fraction_of_floor=p_loop / p_floor))
    phases['three_process'] = time.perf_counter() - t2

    t3 = time.perf_counter()
    if min(fractions['events'], fractions['serialized']) < TARGET_FLOOR:
        short = 1.0 if quick else 1.5
        profile['loop_events'] = profile_run('loop', short, DOMAIN_INPROC)
        details['callback_breakdown'] = [callback_breakdown(kind, short, DOMAIN_INPROC)
                                         for kind in ('floor', 'loop')]
    phases['profiles'] = time.perf_counter() - t3
    details['phase_wall_s'] = phases
    notes = [
        'ROS lockstep: steps/s = steps of a wall-time window / its length (window '
        f"{window_of['events']:g} s for the EventsExecutor, {window:g} s for the others, "
        f'after {warmup:g} s of warm-up; interleaved repetitions: '
        f"{reps_of['events']} for the EventsExecutor, {reps} for the others; medians). "
        'The machine is shared: a run\'s wall rate depends on the CPU share it got '
        '(50-100 % here, varying within seconds), so the targets are judged '
        'on the rate per CPU-second of the process (1 / CPU time per step, all threads: '
        'what an idle core would do); ratio = median over the repetitions of loop / floor '
        '(recorder: with / without) of the back-to-back pair. The '
        'floor, bench/ros_pingpong.py, sends the 13 publications per step of the loop '
        '(/clock, reference/direction_0..1, velocity, acceleration, attitude, '
        'measurements/direction_0..1, imu, ground_truth/attitude, command/torque, '
        'regulator/internal_model, regulator/metrics; /diagnostics every 100 steps) with '
        'the same types, QoS and subscriptions (the loop sets no use_sim_time, so neither '
        'holds a TimeSource /clock subscription) between three nodes that compute nothing '
        '(test/bench/test_ros_bench.py checks this).',
        'ROS lockstep: the loop is the three nodes without the demo\'s LoopMonitor; the '
        'recorder pair runs in a child process where the Fast DDS reader limits are raised '
        '(configure_fastdds_reader_limits, as the demo does when recording) for both '
        'variants; the three-process rate is from the plant\'s own start/finish log lines.',
        'ROS lockstep, recorder target: judged in one session (the same nodes, executor, '
        'DDS endpoints and recorder throughout) with Recorder.pause()/resume() switching '
        f'every {ALTERNATING_WINDOW_S:g} s in ABBA order, median over the pairs of '
        'CPU per step paused / recording: a paused recorder gives the publishers their '
        'own publish back, so the paused windows run the loop without recording. Separate '
        'sessions (the row below it) also differ by their set-up and by when they ran on '
        'the shared machine.',
    ]
    notes.append(
        'ROS lockstep, MultiThreadedExecutor: the floor ran at '
        f"{_med(runs, kind='floor', executor='multi'):.0f} steps/s with the default 5 ms "
        f"switch interval and {diag['steps_per_s']:.0f} steps/s with "
        'sys.setswitchinterval(0.0002) (diagnostic run): its dispatch thread polls while a '
        'worker thread runs a callback, and the GIL hand-off waits for the switch interval, '
        'so its rate depends on how busy the machine is.')
    if 'callback_breakdown' in details:
        floor_b, loop_b = details['callback_breakdown']
        notes.append(
            'ROS lockstep, time per step (EventsExecutor, callbacks timed one by one): '
            f"floor {floor_b['wall_us_per_step']:.0f} us of which callbacks "
            f"{floor_b['callbacks_total_us_per_step']:.0f} us; loop "
            f"{loop_b['wall_us_per_step']:.0f} us of which callbacks "
            f"{loop_b['callbacks_total_us_per_step']:.0f} us: "
            + ', '.join(f'{key} {v:.0f}' for key, v in sorted(
                loop_b['callbacks_us_per_step'].items(), key=lambda kv: -kv[1])
                if v >= 1.0) + ' (us/step).')
    return harness.result(NAME, quick, rows, details, profile, notes)


def main(argv: Optional[list] = None) -> int:
    """Run from the command line (``--quick`` for a short smoke run)."""
    argv = sys.argv[1:] if argv is None else argv
    if argv and argv[0] == '--recorder-child':
        warmup, window, reps = json.loads(argv[1])
        print(json.dumps(harness._jsonable(recorder_child(warmup, window, reps))))
        return 0
    return harness.bench_main(NAME, run, argv)


if __name__ == '__main__':
    sys.exit(main())
