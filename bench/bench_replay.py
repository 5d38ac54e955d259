"""
Benchmark: bag replay at ``--rate 1`` and ``--rate 2``, and the recorder's cost on the demo.

* Recorder overhead: ``lie-regulator demo CONFIG --duration 20 --no-plots`` with and
  without ``--no-record`` as subprocesses (the user's command, each with its own Fast DDS
  set-up), interleaved pairs, the demo's own ``steps/s`` line; medians.
* Replay: the bag of the first recorded demo is replayed with
  :class:`lie_regulator_ros.tools.replay.BagPlayer` (what ``lie-regulator replay`` runs) at
  rates 1 and 2 (interleaved repetitions), timing :meth:`BagPlayer.run`, to a raw
  subscriber of every topic (reliable, keep_all, EventsExecutor, counting) in another
  process (bench/replay_sink.py: how replayed messages reach a user's nodes; this row
  is judged) and, for comparison on the lockstep timeline, in the player's process (own
  executor and thread, taking the messages as they come; it shares the player's GIL).
  Two timelines of the same
  messages: as recorded (the lockstep demo runs many times faster than real time, so the
  messages come at tens of thousands per second) and re-timed to the simulated time (log
  time = the step stamp, what a real-time 100 Hz loop records: 1300 messages/s), the first
  10 s of it. Reported: wall time per rate, the ratio T(rate 2) / T(rate 1) (ideal 0.5)
  and the delivered count.

ROS runs with ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` on ``$ROS_DOMAIN_ID`` (default
37); with the in-process subscriber the replay context has discovery off (its publishers
and the sink share one participant, nobody else sees the stream).
"""

import os
from pathlib import Path
import re
import resource
import subprocess
import sys
import tempfile
import threading
import time
from typing import Optional

import harness

NAME = 'replay'
DEFAULT_DOMAIN = 37
DEMO_SIM_S = 20.0
REALTIME_WINDOW_S = 10.0
RATIO_LOW, RATIO_HIGH = 0.45, 0.55


def _env() -> dict:
    env = dict(os.environ)
    env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    env.setdefault('ROS_DOMAIN_ID', str(DEFAULT_DOMAIN))
    env.pop('_ROS_WHEELS_BOOTSTRAP_COMPLETE', None)
    return env


def run_demo(duration: float, record: bool, out_dir: Path) -> dict:
    """Run ``lie-regulator demo`` once; return its steps/s, wall time and bag path."""
    exe = Path(sys.executable).parent / 'lie-regulator'
    cmd = [str(exe), 'demo', str(harness.SCENARIO), '--duration', f'{duration:g}',
           '--no-plots', '--out', str(out_dir)] + ([] if record else ['--no-record'])
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, cwd=str(harness.REPO_DIR), env=_env(), capture_output=True,
                          text=True, timeout=600)
    total = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    if proc.returncode != 0:
        raise RuntimeError(f'demo failed ({proc.returncode}): {proc.stdout[-500:]}')
    rate = float(re.search(r'^\s+steps/s\s+(\d+)', proc.stdout, re.M).group(1))
    wall = float(re.search(r'^\s+wall time\s+([\d.]+) s', proc.stdout, re.M).group(1))
    steps = int(re.search(r'^\s+steps\s+(\d+) of', proc.stdout, re.M).group(1))
    return {'record': record, 'steps': steps, 'steps_per_s': rate, 'loop_wall_s': wall,
            'process_s': total, 'process_cpu_s': cpu,
            'bag': str(out_dir / 'bag') if record else None}


def retime_to_stamps(bag: Path, out: Path, window_s: float) -> dict:
    """Copy ``bag`` with log time = the step stamp (header-less messages: their step's)."""
    from lie_regulator_ros.bag.loopbag import decode
    from lie_regulator_ros.bag.loopbag import stamp_ns
    from lie_regulator_ros.bag.reader import BagReader
    from lie_regulator_ros.bag.writer import BagWriter
    reader = BagReader(bag)
    first: Optional[int] = None
    current, offset, count = 0, 0, 0
    with BagWriter(out) as writer:
        for name, info in reader.topics.items():
            writer.add_topic(name, info.type, info.offered_qos_profiles,
                             info.type_description_hash)
        for message in reader.messages():
            msg = decode(message)
            stamp = (stamp_ns(msg) if hasattr(msg, 'header')
                     else msg.clock.sec * 10**9 + msg.clock.nanosec if hasattr(msg, 'clock')
                     else None)
            if stamp is not None and stamp != current:
                current, offset = stamp, 0
            first = current if first is None else first
            if current - first >= window_s * 1e9:
                break
            offset += 1            # keep the recorded order within a step
            writer.write(message.topic, message.data, current + offset, current + offset)
            count += 1
    return {'messages': count, 'duration_s': window_s}


class ProcessSink:
    """The subscriber of bench/replay_sink.py in its own process (as a user's nodes are)."""

    def __init__(self, bag: Path, domain: int) -> None:
        """Start it on `domain` and wait until its subscriptions exist."""
        env = dict(_env(), ROS_DOMAIN_ID=str(domain))
        self.proc = subprocess.Popen(
            [sys.executable, str(harness.BENCH_DIR / 'replay_sink.py'), str(bag)], env=env,
            cwd=str(harness.REPO_DIR), stdin=subprocess.PIPE, stdout=subprocess.PIPE,
            text=True)
        line = self.proc.stdout.readline()
        if line.strip() != 'ready':
            self.close()
            raise RuntimeError(f'replay sink did not start: {line!r}')

    def received(self, expected: int) -> int:
        """Return what arrived since the last call (waiting up to 10 s for `expected`)."""
        self.proc.stdin.write(f'expect {expected}\n')
        self.proc.stdin.flush()
        return int(self.proc.stdout.readline().split()[1])

    def close(self) -> None:
        """Stop the process."""
        if self.proc.poll() is None:
            try:
                self.proc.stdin.write('quit\n')
                self.proc.stdin.flush()
                self.proc.wait(timeout=10)
            except (OSError, subprocess.TimeoutExpired):
                self.proc.kill()
                self.proc.wait()


def time_replay(bag: Path, rate: float, domain: int,
                sink: Optional[ProcessSink] = None) -> dict:
    """
    Replay ``bag`` at ``rate``; return wall time and counts.

    To `sink` (a :class:`ProcessSink` on `domain`) if given, else to an in-process sink
    (discovery off).
    """
    import rclpy
    from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
    from rclpy.task import Future
    from lie_regulator_ros.bag.rostypes import import_message_type
    from lie_regulator_ros.nodes.process import make_executor
    from lie_regulator_ros.tools.replay import BagPlayer
    saved = os.environ.get('ROS_AUTOMATIC_DISCOVERY_RANGE')
    if sink is None:
        os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'OFF'
    context = rclpy.Context()
    try:
        rclpy.init(context=context, domain_id=domain)
    finally:
        os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = saved or 'LOCALHOST'
    executor = make_executor(context, 'events')
    # The in-process sink takes the messages as they come, on its own executor in its own
    # thread (a subscriber that keeps up).  Left untaken, its keep_all history would make
    # every publish slower as it grows (17 us per message at first, 60 us beyond ~5000
    # unread in a micro-benchmark, against 3.5 us into a keep_last reader): the player
    # would be timed against the sink's backlog.
    sink_executor = make_executor(context, 'events') if sink is None else None
    node = rclpy.create_node('bench_player', context=context)
    sink_node = rclpy.create_node('bench_sink', context=context) if sink is None else None
    received = [0]

    def count(_data: bytes) -> None:
        received[0] += 1

    try:
        player = BagPlayer(node, bag, rate=rate, clock_frequency=100.0)
        executor.add_node(node)
        if sink_node is not None:
            qos = QoSProfile(history=HistoryPolicy.KEEP_ALL,
                             reliability=ReliabilityPolicy.RELIABLE)
            for topic in player.publishers:
                sink_node.create_subscription(
                    import_message_type(player.reader.topics[topic].type), topic, count, qos,
                    raw=True)
            sink_executor.add_node(sink_node)
        if not player.wait_for_subscribers(10.0, executor=executor):
            raise RuntimeError('replay sink not matched within 10 s')
        if sink is not None:        # let the reliable endpoints finish matching
            executor.spin_until_future_complete(Future(), timeout_sec=0.5)
        duration_s = player.reader.metadata.duration / 1e9
        stop = threading.Event()

        def drain() -> None:
            while not stop.is_set():
                sink_executor.spin_once(timeout_sec=0.005)

        sink_thread = threading.Thread(target=drain, daemon=True)
        if sink_executor is not None:
            sink_thread.start()
        cpu0 = harness.proc_cpu_s(sink.proc.pid) if sink is not None else 0.0
        t0 = time.perf_counter()
        published = player.run(executor=executor)
        wall = time.perf_counter() - t0
        sink_cpu = None
        if sink is not None:
            sink_cpu = (harness.proc_cpu_s(sink.proc.pid) - cpu0) / wall
            received[0] = sink.received(published)
        else:
            stop.set()
            sink_thread.join(timeout=5.0)
            deadline = time.monotonic() + 10.0
            while received[0] < published and time.monotonic() < deadline:
                sink_executor.spin_once(timeout_sec=0.01)
        player.close()
        return {'rate': rate, 'wall_s': wall, 'bag_duration_s': duration_s,
                'ideal_s': duration_s / rate, 'published': published,
                'received': received[0], 'sink': 'process' if sink else 'in-process',
                'sink_cpu_fraction_during_run': sink_cpu}
    finally:
        executor.shutdown(timeout_sec=1.0)
        node.destroy_node()
        if sink_node is not None:
            sink_executor.shutdown(timeout_sec=1.0)
            sink_node.destroy_node()
        rclpy.try_shutdown(context=context)


def _replay_row(label: str, where: str, runs: dict) -> dict:
    """Return the table row of the rate 1 / rate 2 runs of one bag and subscriber."""
    t1 = harness.median([r['wall_s'] for r in runs[1.0]])
    t2 = harness.median([r['wall_s'] for r in runs[2.0]])
    ratio = t2 / t1
    first = runs[1.0][0]
    lost = sum(r['published'] - r['received'] for rs in runs.values() for r in rs)
    sink_cpu = (harness.median([r['sink_cpu_fraction_during_run'] for r in runs[2.0]])
                if where == 'process' else None)
    judged = where == 'process'
    place = ('in another process, as `lie-regulator replay` serves nodes' if judged else
             'in the player\'s process (own thread, sharing its GIL)')
    return harness.row(
        f"Replay --rate 2 vs --rate 1, bag {label}: {first['published']} messages over "
        f"{first['bag_duration_s']:.2f} s, to a subscriber {place}",
        f'rate 2: {harness.fmt_s(t2)}, rate 1: {harness.fmt_s(t1)} (T2/T1 = {ratio:.3f}; '
        f"{lost} lost); rate 2 asks "
        f"{2 * first['published'] / first['bag_duration_s'] / 1e3:.1f} k messages/s, the "
        f"player gave {first['published'] / t2 / 1e3:.1f} k/s"
        + (f"; the subscriber's process used {sink_cpu:.0%} of a core at rate 2"
           if sink_cpu is not None else ''),
        f"ideal {harness.fmt_s(first['bag_duration_s'] / 2)} / "
        f"{harness.fmt_s(first['bag_duration_s'])}", None,
        f'T2/T1 in [{RATIO_LOW}, {RATIO_HIGH}], 0 lost' if judged else 'report',
        (RATIO_LOW <= ratio <= RATIO_HIGH and lost == 0) if judged else None,
        t1_s=t1, t2_s=t2, t2_over_t1=ratio, lost=lost, subscriber=where)


def run(quick: bool) -> dict:
    """Run the benchmark; quick: 3 s demos, one pair, one replay repetition."""
    def log(msg: str) -> None:
        print(f'[{NAME}] {msg}', flush=True)

    os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    from lie_regulator_ros.bag.recording import configure_fastdds_reader_limits
    configure_fastdds_reader_limits()        # the sink's keep_all history holds a whole run
    domain = int(os.environ.get('ROS_DOMAIN_ID', DEFAULT_DOMAIN))
    sim_s = 3.0 if quick else DEMO_SIM_S
    pairs = 1 if quick else 2        # reported only: the recorder is judged in ros_lockstep
    reps = 1 if quick else 3
    window = 2.0 if quick else REALTIME_WINDOW_S
    rows, details = [], {'demo_sim_s': sim_s, 'pairs': pairs, 'replay_repetitions': reps}
    with tempfile.TemporaryDirectory(prefix='bench_replay_') as tmp:
        tmp_path = Path(tmp)
        demos = []
        for i in range(pairs):
            for record in (True, False):
                res = run_demo(sim_s, record, tmp_path / f'demo{i}_{int(record)}')
                log(f"demo {'with' if record else 'without'} bag: "
                    f"{res['steps_per_s']:.0f} steps/s")
                demos.append(res)
        rec = [d['steps_per_s'] for d in demos if d['record']]
        norec = [d['steps_per_s'] for d in demos if not d['record']]
        med_rec, med_norec = harness.median(rec), harness.median(norec)
        overhead = 1.0 - med_rec / med_norec
        cpu_rec = harness.median([d['process_cpu_s'] for d in demos if d['record']])
        cpu_norec = harness.median([d['process_cpu_s'] for d in demos if not d['record']])
        steps = demos[0]['steps']
        cpu_per_step_us = (cpu_rec - cpu_norec) / steps * 1e6
        details['demo_runs'] = demos
        rows.append(harness.row(
            f'Demo loop steps/s with the in-process bag recorder ({sim_s:g} s simulated, '
            f'median of {pairs})', f'{med_rec:.0f} steps/s (runs: '
            + ', '.join(f'{v:.0f}' for v in rec) + ')',
            f'{med_norec:.0f} steps/s with --no-record (runs: '
            + ', '.join(f'{v:.0f}' for v in norec) + ')', med_rec / med_norec,
            'report', None, overhead=overhead, with_bag=med_rec, without_bag=med_norec))
        rows.append(harness.row(
            f'Demo process CPU time with the bag recorder ({steps} steps, median of {pairs})',
            f'{cpu_rec:.2f} s CPU ({cpu_per_step_us:.0f} us more per step)',
            f'{cpu_norec:.2f} s CPU with --no-record', cpu_norec / cpu_rec, 'report', None,
            cpu_with_bag_s=cpu_rec, cpu_without_bag_s=cpu_norec,
            recorder_cpu_per_step_us=cpu_per_step_us))
        bag = Path(demos[0]['bag'])
        realtime = tmp_path / 'realtime'
        details['realtime_bag'] = retime_to_stamps(bag, realtime, window)
        # The in-process subscriber only for the lockstep timeline, where the message rate
        # is high enough for the two to differ (a 10 s re-timed replay costs 15 s a pair).
        for label, path, wheres in (
                ('as recorded (lockstep timeline)', bag, ('process', 'in-process')),
                (f're-timed to real time (100 Hz loop, first {window:g} s)', realtime,
                 ('process',))):
            for where in wheres:
                sink = ProcessSink(path, domain) if where == 'process' else None
                try:
                    runs = {1.0: [], 2.0: []}
                    for _ in range(reps):
                        for rate in (1.0, 2.0):
                            res = time_replay(path, rate, domain, sink)
                            log(f"replay {label} to a subscriber {where} at rate {rate:g}: "
                                f"{res['wall_s']:.3f} s (ideal {res['ideal_s']:.3f} s), "
                                f"{res['received']}/{res['published']} received")
                            runs[rate].append(res)
                finally:
                    if sink is not None:
                        sink.close()
                rows.append(_replay_row(label, where, runs))
                details[f'replay {label}, subscriber {where}'] = runs
    notes = [
        f'Recorder overhead = 1 - (steps/s with bag) / (steps/s without) = '
        f'{100 * overhead:.0f} % (medians of {pairs} interleaved subprocess pairs; the '
        'machine is shared, single runs vary by up to 2x). The CPU time of the whole demo '
        'process (startup included, the same in both) is less sensitive to other load: '
        f'the recorder costs {cpu_per_step_us:.0f} us of CPU per step '
        f'({cpu_per_step_us / 13:.0f} us per recorded message).',
        'Replay timing is BagPlayer.run() (what `lie-regulator replay` runs) to a raw '
        'subscriber of every topic (reliable, keep_all, EventsExecutor) in another process '
        '(bench/replay_sink.py, loopback discovery; how replayed messages reach nodes) and, '
        'for comparison on the lockstep timeline, in the player\'s own process (own thread '
        'and executor, sharing the GIL; discovery off); the ideal is the bag duration / '
        'rate.  A lockstep bag is recorded as fast as the loop runs, so its rate 2 asks '
        'twice the loop\'s message rate; the row gives what the player delivered.',
    ]
    return harness.result(NAME, quick, rows, details, notes=notes)


def main(argv=None) -> int:
    """Run from the command line (``--quick`` for a short smoke run)."""
    return harness.bench_main(NAME, run, argv)


if __name__ == '__main__':
    sys.exit(main())
