"""
Benchmark: the ROS loop in real time at 500 Hz and 1 kHz (``timing: realtime``).

The three console scripts (``exosystem_node``, ``plant_node``, ``regulator_node``, each its
own process, EventsExecutor) run the paper backstepping scenario with ``-p
timing:=realtime -p control_period:=<dt>``, and at 1 kHz also ``closed_loop_node`` (the
same three nodes in one process on one EventsExecutor: their messages to each other stay
in the process, one wake-up per period instead of three; its CPU is the process's, the
per-node CPU is that of the three-process rows); a monitor node in this process (EventsExecutor)
subscribes, with the rmw message info, to ``imu`` and ``reference/attitude`` (sensor-data
QoS, as published), ``command/torque`` (reliable) and ``/diagnostics``.  After a warm-up
(the loop running for ``WARMUP_S``) a window of 30 s (quick: 5 s) is measured:

* Latency, measurement publish -> command receipt: the regulator stamps its command with
  the stamp of the Imu sample it used, so each command is matched to its Imu sample;
  latency = the command's ``received_timestamp`` at the monitor - the Imu's
  ``source_timestamp`` (the plant's DDS write time).  Both are rmw (Fast DDS) time stamps
  of the system clock on this machine, taken when the sample is written / enters the
  reader's history, so the monitor's own callback delay is not counted; the monitor's
  receipt stands for the plant's (both are subscribers of the same writer).  Parts:
  Imu transport (Imu received at the monitor - its source time), regulator (command
  source - Imu source: transport + the step, which runs when the sample set is in) and
  command transport (command received - command source).
* Missed control periods in the window, from the stamps of the Imu (plant ticks) and of
  reference/attitude (exosystem ticks): the periods of the timer's grid (its phase
  estimated from the stamps) without a tick; the regulator: Imu samples of the window for
  which no command came (it steps when the set of a new Imu sample is complete, its timer
  covers incomplete sets; a sample replaced before either is never used).  The change of
  the regulator's /diagnostics ``missed_periods`` and ``skipped_ticks`` over the window
  and the nodes' own totals
  (exosystem and plant shutdown lines, whole run including start-up) are in the JSON.
* Raw subscriptions (the header stamp is read from the CDR bytes) keep the monitor cheap;
  its CPU use is reported with the nodes'.
* CPU of each node: utime + stime of /proc/<pid>/stat over the window / window, in % of
  one core (the monitor: this process's CPU time).

The floor: the same at 1 kHz with the three ping-pong processes of bench/ros_pingpong.py
in real time (``--realtime-period``: timers, the loop's messages and real-time QoS, no
computation), under the same monitor, with serialised messages and raw subscriptions
(``--serialized``) as the package's nodes use.  (The message-object floor, kind 'floor',
is left out of ``run`` to keep ``make bench`` under 10 minutes; in the runs of 2026-12-13
it missed 92-765 plant periods of 30 000, the serialised floor 28-1757: the same picture.)
ROS runs with ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST on domains 92 (500 Hz), 93 (1 kHz),
95 (1 kHz, ``closed_loop_node``), 98 (floor) and 99 (serialised floor).

The machine's floor, without ROS: ``cyclictest`` (rt-tests, the standard Linux timer
latency test; ``apt install rt-tests``) wakes one SCHED_FIFO thread per CPU every 1 ms for
``CYCLICTEST_S`` on the otherwise idle machine; a wake-up at least one period late is a
missed period by the nodes' own rule (RealtimeTicker).  Every window also reports the CPU
time the hypervisor took from this VM (``steal`` of /proc/stat), which no process here
can avoid.  Without cyclictest the row says so and the rest runs.
"""

import math
import os
from pathlib import Path
import re
import shutil
import signal
import struct
import subprocess
import sys
import time
from typing import Any, Optional

import harness
import numpy as np

NAME = 'ros_realtime'
RATES = ((500, 0.002, 92), (1000, 0.001, 93))
DOMAIN_FLOOR, DOMAIN_SERIALIZED_FLOOR, DOMAIN_COMPOSED = 98, 99, 95
WARMUP_S = 2.0
TARGET_P99_S = 1e-3
CYCLICTEST_S = 10.0
CYCLICTEST_PRIORITY = 80
os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
os.environ.pop('ROS_STATIC_PEERS', None)
EXECUTABLES = ('exosystem_node', 'plant_node', 'regulator_node')
COMPOSED = 'closed_loop_node'     # the same three nodes in one process, one executor


def _log(msg: str) -> None:
    print(f'[{NAME}] {msg}', flush=True)


def cpu_ticks() -> tuple[int, int]:
    """Return (steal, total) clock ticks of all CPUs from the 'cpu' line of /proc/stat."""
    fields = [int(x) for x in Path('/proc/stat').read_text().split('\n', 1)[0].split()[1:]]
    # user nice system idle iowait irq softirq steal [guest guest_nice, counted in user]
    return fields[7], sum(fields[:8])


def steal_fraction(before: tuple[int, int], after: tuple[int, int]) -> float:
    """Return the share of CPU time stolen by the hypervisor between two cpu_ticks()."""
    total = after[1] - before[1]
    return (after[0] - before[0]) / total if total > 0 else math.nan


def parse_cyclictest(text: str, period_us: int) -> dict:
    """
    Summarise ``cyclictest -q -h N`` output: per thread max latency and late wake-ups.

    The histogram lines are '<latency us> <count thread 0> <count thread 1> ...'; a
    wake-up at least one period late (>= period_us) is a missed period, >= half a period
    is reported as well.
    """
    late: list[int] = []
    half: list[int] = []
    samples: list[int] = []
    for line in text.splitlines():
        if line.startswith('#') or not line.strip():
            continue
        cols = [int(x) for x in line.split() if x.isdigit()]
        if len(cols) != len(line.split()) or len(cols) < 2:
            raise ValueError(f'cyclictest output not understood: {line[:100]!r}')
        if not late:
            late, half, samples = [0] * (len(cols) - 1), [0] * (len(cols) - 1), \
                [0] * (len(cols) - 1)
        for i, count in enumerate(cols[1:]):
            samples[i] += count
            if cols[0] >= period_us:
                late[i] += count
            if cols[0] >= period_us // 2:
                half[i] += count
    found = re.search(r'^# Max Latencies:(.*)$', text, re.M)
    overflows = re.search(r'^# Histogram Overflows:(.*)$', text, re.M)
    if found is None or not samples:
        raise ValueError(f'cyclictest output not understood: {text[-300:]!r}')
    over = [int(x) for x in overflows.group(1).split()] if overflows else [0] * len(late)
    return {'max_us': [int(x) for x in found.group(1).split()],
            'missed_periods': [a + b for a, b in zip(late, over)],
            'late_half_period': [a + b for a, b in zip(half, over)],
            'wakeups': [a + b for a, b in zip(samples, over)]}


def machine_floor(seconds: float, period_s: float = 0.001) -> dict:
    """Run cyclictest (one SCHED_FIFO thread per CPU, period_s) for `seconds`; summarise."""
    exe = shutil.which('cyclictest')
    if exe is None:
        return {'available': False, 'reason': 'cyclictest not installed (apt install rt-tests)'}
    period_us = int(round(period_s * 1e6))
    loops = int(round(seconds / period_s))
    cmd = [exe, '-m', '-q', '-a', '-t', str(os.cpu_count() or 1),
           '-p', str(CYCLICTEST_PRIORITY), '-i', str(period_us), '-l', str(loops),
           '-h', str(20 * period_us)]
    ticks0 = cpu_ticks()
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=seconds + 60,
                          stdin=subprocess.DEVNULL)
    steal = steal_fraction(ticks0, cpu_ticks())
    if proc.returncode != 0:
        return {'available': False, 'reason': f'cyclictest failed ({proc.returncode}): '
                f'{(proc.stderr or proc.stdout)[-300:]}', 'command': cmd}
    out = parse_cyclictest(proc.stdout, period_us)
    out.update(available=True, command=cmd, seconds=seconds, period_s=period_s,
               steal_fraction=steal)
    return out


def _cdr_stamp_ns(data: bytes) -> int:
    """Return the header stamp (ns) of a serialised stamped message (CDR, 4-byte header)."""
    sec, nanosec = struct.unpack_from('<iI', data, 4)
    return sec * 1_000_000_000 + nanosec


def make_monitor(context: Any) -> Any:
    """
    Return the monitor node (records stamps and rmw time stamps while ``recording``).

    Raw subscriptions (no deserialisation: the header stamp is read from the CDR bytes)
    keep the monitor's own CPU use low; /diagnostics is deserialised (1 Hz).
    """
    from diagnostic_msgs.msg import DiagnosticArray
    from geometry_msgs.msg import QuaternionStamped
    from geometry_msgs.msg import WrenchStamped
    from rclpy.node import Node
    from rclpy.qos import qos_profile_sensor_data
    from rclpy.qos import QoSProfile
    from rclpy.qos import ReliabilityPolicy
    from sensor_msgs.msg import Imu

    from lie_regulator_ros.nodes.messages import MessageInfoCallback

    class Monitor(Node):
        def __init__(self) -> None:
            super().__init__('bench_rt_monitor', context=context,
                             start_parameter_services=False)
            self.recording = False
            self.commands_seen = 0
            self.imu: list = []          # (stamp, source, received)
            self.ref: list = []          # stamps
            self.cmd: list = []          # (stamp, source, received)
            self.diag: list = []         # (received wall s, {key: value} of the loop status)
            reliable = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
            self.create_subscription(Imu, 'imu', MessageInfoCallback(self._on_imu),
                                     qos_profile_sensor_data, raw=True)
            self.create_subscription(QuaternionStamped, 'reference/attitude',
                                     MessageInfoCallback(self._on_ref), qos_profile_sensor_data,
                                     raw=True)
            self.create_subscription(WrenchStamped, 'command/torque',
                                     MessageInfoCallback(self._on_cmd), reliable, raw=True)
            self.create_subscription(DiagnosticArray, '/diagnostics', self._on_diag, reliable)

        def _on_imu(self, data: bytes, info: Any) -> None:
            if self.recording:
                self.imu.append((_cdr_stamp_ns(data), info['source_timestamp'],
                                 info['received_timestamp']))

        def _on_ref(self, data: bytes, info: Any) -> None:
            if self.recording:
                self.ref.append(_cdr_stamp_ns(data))

        def _on_cmd(self, data: bytes, info: Any) -> None:
            self.commands_seen += 1
            if self.recording:
                self.cmd.append((_cdr_stamp_ns(data), info['source_timestamp'],
                                 info['received_timestamp']))

        def _on_diag(self, msg: Any) -> None:
            for status in msg.status:
                if status.name.endswith(': loop'):
                    self.diag.append((time.time(), {kv.key: kv.value for kv in status.values}))

    return Monitor()


def _grid_missed(stamps: list, dt: float) -> tuple[int, float]:
    """
    Return (missed periods, largest gap s) of a node's tick stamps (its timer's time stamps).

    The timer fires on a grid phi + n dt with a latency >= 0, so the stamps' residues modulo
    dt cluster just after phi: phi is taken as the residue after the largest circular gap
    between sorted residues.  Each stamp falls in period floor((s - phi) / dt); a period of
    the window without a stamp is missed (as the nodes' RealtimeTicker counts: a tick more
    than one period late skips the period).
    """
    s = np.unique(np.asarray(stamps, dtype=np.int64))
    if s.size < 2:
        return 0, float('nan')
    dt_ns = int(round(dt * 1e9))
    res = np.sort(s % dt_ns)
    gaps = np.diff(np.concatenate([res, res[:1] + dt_ns]))
    phi = int(res[(int(np.argmax(gaps)) + 1) % res.size]) - 1
    periods = np.unique((s - phi) // dt_ns)
    missed = int(periods[-1] - periods[0] + 1 - periods.size)
    return missed, float(np.diff(s).max() / 1e9)


def _stats(values_s: np.ndarray) -> dict:
    if values_s.size == 0:
        return {'p50_us': math.nan, 'p99_us': math.nan, 'max_us': math.nan, 'n': 0}
    p50, p99 = np.percentile(values_s, [50, 99]) * 1e6
    return {'p50_us': float(p50), 'p99_us': float(p99), 'max_us': float(values_s.max() * 1e6),
            'mean_us': float(values_s.mean() * 1e6), 'n': int(values_s.size)}


def _diag_delta(diag: list, t0: float, t1: float, key: str) -> Optional[int]:
    inside = [d for t, d in diag if t0 <= t <= t1 and key in d]
    if len(inside) < 2:
        return None
    return int(inside[-1][key]) - int(inside[0][key])


_MISSED = {'exosystem_node': re.compile(r'exosystem: (\d+) ticks, (\d+) missed periods'),
           'plant_node': re.compile(r'plant: (\d+) steps, (\d+) missed periods')}


def _commands(kind: str, dt: float) -> dict:
    """Return {name: argv} of the processes: the loop's nodes (3 or 1) or the rclpy floor."""
    if kind in ('loop', 'composed'):
        bindir = Path(sys.executable).parent
        args = ['--ros-args', '--params-file', str(harness.SCENARIO), '-p',
                'timing:=realtime', '-p', f'control_period:={dt:g}']
        exes = EXECUTABLES if kind == 'loop' else (COMPOSED,)
        return {exe: [str(bindir / exe)] + args for exe in exes}
    from lie_regulator_ros.config import load_scenario
    diag_period = load_scenario(str(harness.SCENARIO)).values['regulator']['diagnostics_period']
    script = str(harness.BENCH_DIR / 'ros_pingpong.py')
    extra = ['--serialized'] if kind == 'serialized_floor' else []
    return {role: [sys.executable, script, '--role', role, '--realtime-period', f'{dt:g}',
                   '--diag-every', str(max(1, int(round(diag_period / dt))))] + extra
            for role in ('exosystem', 'plant', 'regulator')}


def run_rate(hz: int, dt: float, domain: int, window_s: float,
             node_env: Optional[dict] = None, kind: str = 'loop') -> dict:
    """
    Run the three nodes in real time at 1/dt; return latency, missed periods and CPU.

    kind 'floor': the three ping-pong processes of bench/ros_pingpong.py in real time
    (timers, the same messages and QoS, no computation) under the same monitor.
    """
    import rclpy
    from rclpy.context import Context
    from rclpy.task import Future
    from lie_regulator_ros.nodes.process import make_executor
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain), PYTHONUNBUFFERED='1',
               ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST')
    env.pop('_ROS_WHEELS_BOOTSTRAP_COMPLETE', None)
    env.update(node_env or {})
    commands = _commands(kind, dt)
    context = Context()
    rclpy.init(context=context, domain_id=domain)
    monitor = make_monitor(context)
    executor = make_executor(context, 'events')
    executor.add_node(monitor)
    procs: dict[str, subprocess.Popen] = {}
    outputs: dict[str, str] = {}
    try:
        for exe, cmd in commands.items():
            procs[exe] = subprocess.Popen(cmd, env=env,
                                          cwd=str(harness.REPO_DIR), stdin=subprocess.DEVNULL,
                                          stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                          text=True)
        t_launch = time.monotonic()

        never = Future()

        def spin(seconds: float) -> None:
            executor.spin_until_future_complete(never, timeout_sec=seconds)

        while monitor.commands_seen == 0:
            if time.monotonic() - t_launch > 60.0:
                raise RuntimeError(f'{hz} Hz: no command within 60 s')
            dead = [e for e, p in procs.items() if p.poll() is not None]
            if dead:
                raise RuntimeError(f'{hz} Hz: {dead} exited')
            spin(0.1)
        startup_s = time.monotonic() - t_launch
        spin(WARMUP_S)
        cpu0 = {exe: harness.proc_cpu_s(p.pid) for exe, p in procs.items()}
        self0, wall0, unix0 = time.process_time(), time.monotonic(), time.time()
        ticks0 = cpu_ticks()
        monitor.recording = True
        spin(window_s)
        monitor.recording = False
        steal = steal_fraction(ticks0, cpu_ticks())
        wall = time.monotonic() - wall0
        unix1 = time.time()
        cpu = {exe: (harness.proc_cpu_s(p.pid) - cpu0[exe]) / wall for exe, p in procs.items()}
        cpu['monitor (bench process)'] = (time.process_time() - self0) / wall
        spin(1.2)       # one more /diagnostics after the window
    finally:
        for proc in procs.values():
            if proc.poll() is None:
                proc.send_signal(signal.SIGINT)
        for exe, proc in procs.items():
            try:
                outputs[exe] = proc.communicate(timeout=20)[0]
            except subprocess.TimeoutExpired:
                proc.kill()
                outputs[exe] = proc.communicate()[0]
        executor.shutdown(timeout_sec=1.0)
        monitor.destroy_node()
        rclpy.try_shutdown(context=context)

    imu = {s: (src, rcv) for s, src, rcv in monitor.imu}
    cmd = monitor.cmd
    matched = [(c, imu[c[0]]) for c in cmd if c[0] in imu]
    latency = np.array([(c[2] - i[0]) / 1e9 for c, i in matched])
    stamp_latency = np.array([(c[2] - c[0]) / 1e9 for c in cmd])
    imu_transport = np.array([(rcv - src) / 1e9 for _s, src, rcv in monitor.imu])
    regulator = np.array([(c[1] - i[0]) / 1e9 for c, i in matched])
    cmd_transport = np.array([(c[2] - c[1]) / 1e9 for c in cmd])
    plant_missed, plant_gap = _grid_missed([s for s, _a, _b in monitor.imu], dt)
    exo_missed, exo_gap = _grid_missed(monitor.ref, dt)
    cmd_stamps = {c[0] for c in cmd}
    # Imu samples of the window (but the last one, which may be used after it) never used.
    imu_stamps = sorted(imu)
    unused = sum(1 for s in imu_stamps[:-1] if s not in cmd_stamps)
    own = {}
    for exe, pattern in _MISSED.items():
        m = pattern.search(outputs.get(exe, outputs.get(COMPOSED, '')))
        own[exe] = {'ticks_or_steps': int(m.group(1)), 'missed': int(m.group(2))} if m else None
    reg_missed = _diag_delta(monitor.diag, unix0, unix1 + 1.2, 'missed_periods')
    reg_skipped = _diag_delta(monitor.diag, unix0, unix1 + 1.2, 'skipped_ticks')
    last_diag = monitor.diag[-1][1] if monitor.diag else {}
    expected = window_s / dt
    return {
        'kind': kind, 'hz': hz, 'dt': dt, 'node_env': node_env or {}, 'window_s': wall,
        'startup_s': startup_s,
        'imu_samples': len(monitor.imu), 'commands': len(cmd), 'matched': len(matched),
        'expected_periods': expected,
        'latency': _stats(latency), 'latency_from_header_stamp': _stats(stamp_latency),
        'imu_transport': _stats(imu_transport), 'imu_to_command_source': _stats(regulator),
        'command_transport': _stats(cmd_transport),
        'missed': {'plant_from_imu_stamps': plant_missed, 'plant_max_gap_s': plant_gap,
                   'exosystem_from_reference_stamps': exo_missed, 'exosystem_max_gap_s': exo_gap,
                   'regulator_unused_imu_samples': unused,
                   'regulator_diag_missed_periods_delta': reg_missed,
                   'regulator_diag_skipped_ticks_delta': reg_skipped,
                   'regulator_diag_last': {k: last_diag.get(k) for k in
                                           ('steps', 'missed_periods', 'skipped_ticks',
                                            'stale', 'holds', 'state')},
                   'node_totals_whole_run': own},
        'cpu_fraction_of_one_core': cpu, 'steal_fraction': steal,
    }


def _window_missed(res: dict) -> int:
    m = res['missed']
    return (m['plant_from_imu_stamps'] + m['exosystem_from_reference_stamps']
            + m['regulator_unused_imu_samples'])


def _rows(res: dict, label: str, target: bool) -> list:
    hz, lat, m = res['hz'], res['latency'], res['missed']
    cpu = res['cpu_fraction_of_one_core']
    processes = ('3 nodes in 1 process' if res['kind'] == 'composed'
                 else f"{len(cpu) - 1} processes")
    missed = _window_missed(res)
    # The target's two parts, each on its own row: the latency, and no missed period.
    met = lat['p99_us'] < TARGET_P99_S * 1e6 if target else None
    return [
        harness.row(
            f"ROS real-time loop at {hz} Hz{label}, {processes}, {res['window_s']:.0f} s: "
            'latency Imu publish -> command receipt',
            f"p50 {harness.fmt_us(lat['p50_us'])}, p99 {harness.fmt_us(lat['p99_us'])}, max "
            f"{harness.fmt_us(lat['max_us'])} ({res['matched']} commands; "
            f"{res['imu_samples']} Imu samples of {res['expected_periods']:.0f} periods)",
            '-', None, 'p99 < 1 ms' if target else 'report', met,
            **{k: lat[k] for k in ('p50_us', 'p99_us', 'max_us')}, missed=missed),
        harness.row(
            f'ROS real-time loop at {hz} Hz{label}: missed control periods in the window',
            f"plant {m['plant_from_imu_stamps']} (max gap "
            f"{harness.fmt_us(1e6 * m['plant_max_gap_s'])}), exosystem "
            f"{m['exosystem_from_reference_stamps']}, regulator "
            f"{m['regulator_unused_imu_samples']} Imu samples unanswered",
            '-', None, '0' if target else 'report', (missed == 0) if target else None,
            missed=missed),
        harness.row(
            f'ROS real-time loop at {hz} Hz{label}: CPU per process (% of one core)',
            ', '.join(f"{k.replace('_node', '')} {v:.0%}" for k, v in cpu.items())
            + f"; CPU time the hypervisor stole from the VM: {res['steal_fraction']:.1%}",
            '-', None, 'report', None, steal_fraction=res['steal_fraction'], **cpu),
    ]


def _floor_row(floor: dict) -> dict:
    metric = (f'Machine floor without ROS: cyclictest, one SCHED_FIFO (priority '
              f'{CYCLICTEST_PRIORITY}) C thread per CPU woken every 1 ms, '
              f"{floor.get('seconds', CYCLICTEST_S):g} s on the idle machine")
    if not floor['available']:
        return harness.row(metric, floor['reason'], '-', None, 'report', None)
    per = ', '.join(f'{m} of {n}' for m, n in zip(floor['missed_periods'], floor['wakeups']))
    return harness.row(
        metric,
        f"wake-ups >= 1 period late (missed periods): {per}; max latency "
        + ' / '.join(harness.fmt_us(x) for x in floor['max_us'])
        + f"; hypervisor steal {floor['steal_fraction']:.1%}",
        '-', None, 'report', None, missed_periods=floor['missed_periods'],
        max_us=floor['max_us'], steal_fraction=floor['steal_fraction'])


def run(quick: bool) -> dict:
    """Run the benchmark: 500 Hz and 1 kHz (3 and 1 processes), 30 s windows; the floors."""
    window = 5.0 if quick else 30.0
    plan = [(hz, dt, domain, window, 'loop') for hz, dt, domain in RATES]
    # The same nodes in one process (closed_loop_node): one wake-up per period, not three.
    plan.append((1000, 0.001, DOMAIN_COMPOSED, window, 'composed'))
    # The floor: the ping-pong nodes in real time at 1 kHz, no computation (what rclpy and
    # Fast DDS cost for the same serialised messages between three processes here).
    plan.append((1000, 0.001, DOMAIN_SERIALIZED_FLOOR, window, 'serialized_floor'))
    # What the machine allows any 1 kHz timer, measured first while nothing else runs.
    floor = machine_floor(CYCLICTEST_S / 2 if quick else CYCLICTEST_S)
    _log('machine floor (cyclictest): ' + (
        f"missed {floor['missed_periods']} of {floor['wakeups']}, max {floor['max_us']} us, "
        f"steal {floor['steal_fraction']:.1%}" if floor['available'] else floor['reason']))
    results, rows = [], [_floor_row(floor)]
    for hz, dt, domain, win, kind in plan:
        res = run_rate(hz, dt, domain, win, kind=kind)
        lat, m = res['latency'], res['missed']
        _log(f"{hz} Hz {kind}: latency p50 {lat['p50_us']:.0f} us, "
             f"p99 {lat['p99_us']:.0f} us, max {lat['max_us']:.0f} us; missed plant "
             f"{m['plant_from_imu_stamps']}, exosystem {m['exosystem_from_reference_stamps']}, "
             f"regulator {m['regulator_unused_imu_samples']}; CPU "
             + ', '.join(f'{k} {v:.0%}' for k, v in res['cpu_fraction_of_one_core'].items())
             + f"; steal {res['steal_fraction']:.1%}")
        results.append(res)
        label = {'composed': f' ({COMPOSED}: exosystem, plant and regulator on one executor)',
                 'floor': ' (floor: the rclpy ping-pong in real time, no computation)',
                 'serialized_floor': ' (serialised floor: the same ping-pong with '
                 'serialised messages and raw subscriptions)'}.get(kind, '')
        rows += _rows(res, label, target=hz == 1000 and kind in ('loop', 'composed'))
    notes = [
        'ROS real-time: latency = received_timestamp of the command at a monitor node '
        '(this process) - source_timestamp of the Imu sample whose stamp the command '
        'carries (rmw time stamps, system clock). The regulator steps when the sample set '
        'of a new Imu is complete (its timer only covers incomplete sets and stale inputs), '
        'so the latency is transport + one step + transport. Missed periods from the '
        'stamps of the window (periods of the timer grid without a tick; regulator: Imu '
        'samples never answered by a command); the nodes\' own counters (whole run) are in '
        'the JSON.',
    ]
    notes.append(
        'Machine floor: cyclictest (rt-tests) -m -a -t <cpus> -p '
        f'{CYCLICTEST_PRIORITY} -i 1000 -h 20000: one SCHED_FIFO thread per CPU, memory '
        'locked, woken every 1 ms by clock_nanosleep; a wake-up >= 1 ms late is a missed '
        "period by the nodes' rule. steal = the steal share of /proc/stat over the window "
        '(time the hypervisor ran something else while this VM wanted the CPU).')
    return harness.result(NAME, quick, rows, {'rates': results, 'machine_floor': floor},
                          notes=notes)


def main(argv: Optional[list] = None) -> int:
    """Run from the command line (``--quick`` for a short smoke run)."""
    return harness.bench_main(NAME, run, argv)


if __name__ == '__main__':
    sys.exit(main())
