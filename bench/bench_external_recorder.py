"""
Benchmark: an external ``recorder_node`` (its own process) recording the loop (issue 18).

* Lockstep: ``closed_loop_node`` (paper backstepping file, 2000 steps; quick 500) alone and
  with an external recorder (started first, ``wait_for_nodes:=['recorder']``), in
  alternating pairs.  Steps/s from the plant's log stamps ('starting lockstep' to
  'finished'), the recorded/unrecorded ratio of the medians (target >= 50 %).  Loss from
  the stamps: for every stamped topic of the loop, the steps 0..n missing from the bag
  (target 0).  Log-time order of the file (:func:`order_stats`): backward steps between
  neighbouring messages and overlapping chunks (target 0 and 0).
* Real time, 1 kHz: ``closed_loop_node`` with ``timing:=realtime``, ``control_period:=0.001``
  for 60 s (quick 10 s) and the recorder started first.  Loss from the publication
  sequence numbers the recorder stores in each MCAP message's ``sequence`` field: per topic
  with one publisher, the numbers missing between its first and last recorded message
  (target 0); the recorder's CPU (s per s of the run, from /proc).

Every process runs with ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` on domain 97.
"""

import os
from pathlib import Path
import re
import signal
import struct
import subprocess
import sys
import tempfile
import time

import harness

NAME = 'external_recorder'
DOMAIN = 97
#: Stamped topics of the loop (a header first, or builtin_interfaces/Time for /clock).
STAMPED = ('/clock', '/measurements/direction_0', '/measurements/direction_1', '/imu',
           '/ground_truth/attitude', '/ground_truth/pose', '/reference/direction_0',
           '/reference/direction_1', '/reference/velocity', '/reference/acceleration',
           '/reference/attitude', '/reference/pose', '/command/torque')
TARGET_RATIO = 0.5
_LOG = re.compile(r'\[(\d+\.\d+)\] \[plant\]: plant: (starting lockstep|finished after '
                  r'(\d+) steps)')


def _env() -> dict:
    env = dict(os.environ, ROS_DOMAIN_ID=str(DOMAIN), PYTHONUNBUFFERED='1',
               ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST')
    env.pop('_ROS_WHEELS_BOOTSTRAP_COMPLETE', None)
    env.pop('ROS_STATIC_PEERS', None)
    return env


def _exe(name: str) -> list:
    return [str(Path(sys.executable).parent / name)]


def _start(cmd: list) -> subprocess.Popen:
    return subprocess.Popen(cmd, env=_env(), cwd=str(harness.REPO_DIR),
                            stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True)


def _stop_recorder(rec: subprocess.Popen) -> tuple:
    """SIGINT the recorder; return (its CPU seconds, its output)."""
    cpu = harness.proc_cpu_s(rec.pid)
    rec.send_signal(signal.SIGINT)
    out = rec.communicate(timeout=120)[0]
    if rec.returncode != 0:
        raise RuntimeError(f'recorder_node exited {rec.returncode}: {out[-2000:]}')
    return cpu, out


def lockstep_run(steps: int, bag: str = '') -> dict:
    """Run the lockstep loop (with an external recorder writing `bag` if given)."""
    cmd = _exe('closed_loop_node') + ['--ros-args', '--params-file', str(harness.SCENARIO),
                                      '-p', f'duration:={steps * 0.01:g}']
    rec = None
    if bag:
        rec = _start(_exe('recorder_node') + ['-o', bag])
        cmd += ['-p', "wait_for_nodes:=['recorder']"]
    loop = _start(cmd)
    out = loop.communicate(timeout=900)[0]
    if loop.returncode != 0:
        raise RuntimeError(f'closed_loop_node exited {loop.returncode}: {out[-2000:]}')
    marks = {m.group(2).split()[0]: (float(m.group(1)), m.group(3)) for m in _LOG.finditer(out)}
    done = int(marks['finished'][1])
    res = {'steps': done, 'wall_s': marks['finished'][0] - marks['starting'][0]}
    res['steps_per_s'] = done / res['wall_s']
    if rec is not None:
        res['recorder_cpu_s'] = _stop_recorder(rec)[0]
        res.update(stamp_loss(bag, done))
        res.update(order_stats(bag))
    return res


def stamp_loss(bag: str, n: int) -> dict:
    """Per stamped topic, the steps of 0..n missing from the bag (lockstep stamps)."""
    from lie_regulator_ros.bag.reader import BagReader
    from lie_regulator_ros.nodes.timing import StepClock
    steps = StepClock(1.0, 0.01)
    seen = {topic: set() for topic in STAMPED}
    for msg in BagReader(bag).messages(STAMPED):
        sec, nanosec = struct.unpack_from('<iI', msg.data, 4)
        seen[msg.topic].add(steps.step_of_ns(sec * 1_000_000_000 + nanosec))
    missing = {topic: len(set(range(n + 1)) - ks) for topic, ks in seen.items()}
    return {'missing_steps': missing, 'lost': sum(missing.values())}


def order_stats(bag: str) -> dict:
    """Backward log-time steps between neighbouring messages and overlapping chunks."""
    from mcap.reader import make_reader
    mcap = next(Path(bag).glob('*.mcap'))
    backward, worst, last = 0, 0, None
    with open(mcap, 'rb') as stream:
        reader = make_reader(stream)
        for _, _, message in reader.iter_messages(log_time_order=False):
            if last is not None and message.log_time < last:
                backward += 1
                worst = max(worst, last - message.log_time)
            last = message.log_time if last is None else max(last, message.log_time)
        chunks = sorted((c.message_start_time, c.message_end_time)
                        for c in reader.get_summary().chunk_indexes)
    overlaps = sum(1 for a, b in zip(chunks, chunks[1:]) if b[0] < a[1])
    return {'backward_steps': backward, 'worst_back_ms': worst / 1e6,
            'chunks': len(chunks), 'overlapping_chunks': overlaps}


def sequence_loss(bag: str) -> dict:
    """Per topic, the publication sequence numbers missing between first and last."""
    from mcap.reader import make_reader
    mcap = next(Path(bag).glob('*.mcap'))
    seqs = {}
    with open(mcap, 'rb') as stream:
        reader = make_reader(stream)
        for _, channel, message in reader.iter_messages(log_time_order=False):
            seqs.setdefault(channel.topic, []).append(message.sequence)
    out = {}
    for topic, values in seqs.items():
        if not any(values):
            continue                    # no sequence numbers stored (a tapped topic)
        distinct = sorted(set(values))
        out[topic] = {'recorded': len(values),
                      'missing': distinct[-1] - distinct[0] + 1 - len(distinct)}
    return out


def realtime_run(seconds: float, bag: str) -> dict:
    """Record the 1 kHz real-time loop for `seconds` with an external recorder."""
    rec = _start(_exe('recorder_node') + ['-o', bag])
    time.sleep(3.0)                     # the recorder's start-up (imports, context)
    loop = _start(_exe('closed_loop_node') + [
        '--ros-args', '--params-file', str(harness.SCENARIO), '-p', 'timing:=realtime',
        '-p', 'control_period:=0.001', '-p', f'duration:={seconds:g}'])
    t0 = time.monotonic()
    out = loop.communicate(timeout=seconds + 300)[0]
    wall = time.monotonic() - t0
    if loop.returncode != 0:
        raise RuntimeError(f'closed_loop_node exited {loop.returncode}: {out[-2000:]}')
    cpu, _ = _stop_recorder(rec)
    seq = sequence_loss(bag)
    single = {t: v for t, v in seq.items() if t != '/diagnostics'}   # one publisher each
    missed = re.search(r'plant: (\d+) steps, (\d+) missed periods', out)
    return {'seconds': seconds, 'loop_wall_s': wall, 'recorder_cpu_s': cpu,
            'recorder_cpu_share': cpu / wall, 'sequence': seq,
            'lost': sum(v['missing'] for v in single.values()) if single else None,
            'messages': sum(v['recorded'] for v in seq.values()),
            'plant_steps': int(missed.group(1)) if missed else None,
            'plant_missed_periods': int(missed.group(2)) if missed else None}


def run(quick: bool) -> dict:
    """Measure the external recorder in lockstep (pairs) and at 1 kHz in real time."""
    steps, pairs, rt_s = (500, 1, 10.0) if quick else (2000, 3, 60.0)
    alone, recorded = [], []
    with tempfile.TemporaryDirectory(prefix='bench_ext_rec_') as tmp:
        for i in range(pairs):
            for record in ((False, True) if i % 2 == 0 else (True, False)):
                res = lockstep_run(steps, str(Path(tmp) / f'lock{i}') if record else '')
                (recorded if record else alone).append(res)
                print(f'[{NAME}] lockstep {"recorded" if record else "alone"}: '
                      f"{res['steps_per_s']:.0f} steps/s", file=sys.stderr, flush=True)
        rt = realtime_run(rt_s, str(Path(tmp) / 'realtime'))
    a = harness.median([r['steps_per_s'] for r in alone])
    b = harness.median([r['steps_per_s'] for r in recorded])
    lost = [r['lost'] for r in recorded]
    back = [r['backward_steps'] for r in recorded]
    over = [r['overlapping_chunks'] for r in recorded]
    runs = ', '.join(f"{r['steps_per_s']:.0f}" for r in recorded)
    rows = [
        harness.row(f'External recorder_node, lockstep ({steps} steps, closed_loop_node, '
                    "wait_for_nodes:=['recorder']): steps/s with it vs without, median of "
                    f'{pairs} alternating pairs',
                    f'{b:.0f} steps/s ({b / a:.0%}; runs {runs}); recorder CPU '
                    f"{harness.median([r['recorder_cpu_s'] for r in recorded]):.1f} s",
                    f'{a:.0f} steps/s without', b / a if a else None,
                    f'>= {TARGET_RATIO:.0%} of the unrecorded rate', b >= TARGET_RATIO * a,
                    alone=alone, recorded=recorded),
        harness.row('External recorder, lockstep: messages lost from step 0 (stamped topics, '
                    'steps missing in the bag)', f'{max(lost)} (runs: {lost})', '-', None,
                    '0', max(lost) == 0),
        harness.row('External recorder, lockstep: log-time order in the file (backward steps '
                    'between neighbouring messages; overlapping chunks)',
                    f'{max(back)} backward (worst '
                    f"{max(r['worst_back_ms'] for r in recorded):.1f} ms); {max(over)} "
                    f"overlapping of {recorded[0]['chunks']} chunks", '-', None,
                    '0 and 0', max(back) == 0 and max(over) == 0),
        harness.row(f'External recorder, real time 1 kHz for {rt_s:g} s (closed_loop_node): '
                    'messages lost (publication sequence numbers missing, topics with one '
                    'publisher); recorder CPU',
                    ('n/a (no sequence numbers in the bag)' if rt['lost'] is None else
                     f"{rt['lost']} of {rt['messages']} lost") +
                    f"; recorder {rt['recorder_cpu_share']:.0%} of a core; the plant missed "
                    f"{rt['plant_missed_periods']} periods itself", '-', None, '0 lost',
                    None if rt['lost'] is None else rt['lost'] == 0, realtime=rt),
    ]
    return harness.result(NAME, quick, rows, details={'realtime': rt})


def main() -> int:
    """Run the benchmark (``--quick`` for a short smoke run)."""
    return harness.bench_main(NAME, run)


if __name__ == '__main__':
    sys.exit(main())
