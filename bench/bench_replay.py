"""
Benchmark: bag replay at ``--rate 1`` and ``--rate 2``, and the recorder's cost on the demo.

* Recorder overhead: ``lie-regulator demo CONFIG --duration 20 --no-plots`` with and
  without ``--no-record`` as subprocesses (the user's command, each with its own Fast DDS
  set-up), interleaved pairs, the demo's own ``steps/s`` line; medians.
* Replay: the bag of the first recorded demo is replayed with
  :class:`lie_regulator_ros.bag.replay.BagPlayer` (what ``lie-regulator replay`` runs) to an
  in-process raw subscriber of every topic (keep_all, on its own executor in its own
  thread, taking the messages as they come, counted after the run), at rates 1 and 2
  (interleaved repetitions), timing :meth:`BagPlayer.run`. Two timelines of the same
  messages: as recorded (the lockstep demo runs several times faster than real time, so the
  messages come at several thousand per second) and re-timed to the simulated time (log
  time = the step stamp, what a real-time 100 Hz loop records: 1300 messages/s), the first
  10 s of it. Reported: wall time per rate, the ratio T(rate 2) / T(rate 1) (ideal 0.5)
  and the delivered count.

ROS runs with ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` on ``$ROS_DOMAIN_ID`` (default
37); the replay context with discovery off (its publishers and the sink share one
participant, nobody else sees the stream).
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


def time_replay(bag: Path, rate: float, domain: int) -> dict:
    """Replay ``bag`` at ``rate`` to an in-process sink; return wall time and counts."""
    import rclpy
    from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
    from lie_regulator_ros.bag.replay import BagPlayer
    from lie_regulator_ros.bag.rostypes import import_message_type
    from lie_regulator_ros.nodes.common import make_executor
    saved = os.environ.get('ROS_AUTOMATIC_DISCOVERY_RANGE')
    os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'OFF'
    context = rclpy.Context()
    try:
        rclpy.init(context=context, domain_id=domain)
    finally:
        os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = saved or 'LOCALHOST'
    executor = make_executor(context, 'events')
    # The sink takes the messages as they come, on its own executor in its own thread (a
    # subscriber that keeps up).  Left untaken, its keep_all history would make every
    # publish slower as it grows (17 us per message at first, 60 us beyond ~5000 unread in a
    # micro-benchmark, against 3.5 us into a keep_last reader): the player would be timed
    # against the sink's backlog.
    sink_executor = make_executor(context, 'events')
    node = rclpy.create_node('bench_player', context=context)
    sink = rclpy.create_node('bench_sink', context=context)
    received = [0]

    def count(_data: bytes) -> None:
        received[0] += 1

    try:
        player = BagPlayer(node, bag, rate=rate, clock_frequency=100.0)
        qos = QoSProfile(history=HistoryPolicy.KEEP_ALL, reliability=ReliabilityPolicy.RELIABLE)
        for topic, pub in player.publishers.items():
            sink.create_subscription(import_message_type(player.reader.topics[topic].type),
                                     topic, count, qos, raw=True)
        executor.add_node(node)
        sink_executor.add_node(sink)
        player.wait_for_subscribers(10.0, executor=executor)
        duration_s = player.reader.metadata.duration / 1e9
        stop = threading.Event()

        def drain() -> None:
            while not stop.is_set():
                sink_executor.spin_once(timeout_sec=0.005)

        sink_thread = threading.Thread(target=drain, daemon=True)
        sink_thread.start()
        t0 = time.perf_counter()
        published = player.run(executor=executor)
        wall = time.perf_counter() - t0
        stop.set()
        sink_thread.join(timeout=5.0)
        deadline = time.monotonic() + 10.0
        while received[0] < published and time.monotonic() < deadline:
            sink_executor.spin_once(timeout_sec=0.01)
        player.close()
        return {'rate': rate, 'wall_s': wall, 'bag_duration_s': duration_s,
                'ideal_s': duration_s / rate, 'published': published,
                'received': received[0]}
    finally:
        executor.shutdown(timeout_sec=1.0)
        sink_executor.shutdown(timeout_sec=1.0)
        node.destroy_node()
        sink.destroy_node()
        rclpy.try_shutdown(context=context)


def run(quick: bool) -> dict:
    """Run the benchmark; quick: 3 s demos, one pair, one replay repetition."""
    def log(msg: str) -> None:
        print(f'[{NAME}] {msg}', flush=True)

    os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    from lie_regulator_ros.nodes.recorder_node import configure_fastdds_reader_limits
    configure_fastdds_reader_limits()        # the sink's keep_all history holds a whole run
    domain = int(os.environ.get('ROS_DOMAIN_ID', DEFAULT_DOMAIN))
    sim_s = 3.0 if quick else DEMO_SIM_S
    pairs = 1 if quick else 3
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
        for label, path in (('as recorded (lockstep timeline)', bag),
                            (f're-timed to real time (100 Hz loop, first {window:g} s)',
                             realtime)):
            runs = {1.0: [], 2.0: []}
            for _ in range(reps):
                for rate in (1.0, 2.0):
                    res = time_replay(path, rate, domain)
                    log(f"replay {label} at rate {rate:g}: {res['wall_s']:.3f} s "
                        f"(ideal {res['ideal_s']:.3f} s), {res['received']}/"
                        f"{res['published']} received")
                    runs[rate].append(res)
            t1 = harness.median([r['wall_s'] for r in runs[1.0]])
            t2 = harness.median([r['wall_s'] for r in runs[2.0]])
            ratio = t2 / t1
            first = runs[1.0][0]
            lost = sum(r['published'] - r['received'] for rs in runs.values() for r in rs)
            details[f'replay {label}'] = runs
            rows.append(harness.row(
                f"Replay --rate 2 vs --rate 1, bag {label}: {first['published']} messages "
                f"over {first['bag_duration_s']:.2f} s",
                f'rate 2: {harness.fmt_s(t2)}, rate 1: {harness.fmt_s(t1)} '
                f'(T2/T1 = {ratio:.3f}; {lost} lost); rate 2 asks '
                f"{2 * first['published'] / first['bag_duration_s'] / 1e3:.1f} k messages/s, "
                f"the player gave {first['published'] / t2 / 1e3:.1f} k/s",
                f"ideal {harness.fmt_s(first['bag_duration_s'] / 2)} / "
                f"{harness.fmt_s(first['bag_duration_s'])}", None,
                f'T2/T1 in [{RATIO_LOW}, {RATIO_HIGH}]', RATIO_LOW <= ratio <= RATIO_HIGH,
                t1_s=t1, t2_s=t2, t2_over_t1=ratio, lost=lost))
    notes = [
        f'Recorder overhead = 1 - (steps/s with bag) / (steps/s without) = '
        f'{100 * overhead:.0f} % (medians of {pairs} interleaved subprocess pairs; the '
        'machine is shared, single runs vary by up to 2x). The CPU time of the whole demo '
        'process (startup included, the same in both) is less sensitive to other load: '
        f'the recorder costs {cpu_per_step_us:.0f} us of CPU per step '
        f'({cpu_per_step_us / 13:.0f} us per recorded message).',
        'Replay timing is BagPlayer.run() to an in-process raw subscriber of every topic '
        '(keep_all, on its own EventsExecutor in its own thread, taking the messages as '
        'they come, counted after the run; discovery off); the ideal is the bag duration / '
        'rate.  A lockstep bag is recorded as fast as the loop runs, so its rate 2 asks '
        'twice the loop\'s message rate; the row gives what the player delivered.',
    ]
    return harness.result(NAME, quick, rows, details, notes=notes)


def main(argv=None) -> int:
    """Run from the command line (``--quick`` for a short smoke run)."""
    return harness.bench_main(NAME, run, argv)


if __name__ == '__main__':
    sys.exit(main())
