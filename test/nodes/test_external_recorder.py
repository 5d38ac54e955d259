"""
An external recorder_node records a lockstep loop from step 0 (issue 18, points 1 and 5).

Two processes, as a user starts them: ``recorder_node -o BAG`` and ``closed_loop_node`` with
the paper's params file, ``duration:=2.0`` and ``wait_for_nodes:=['recorder']``, the
recorder started first or 3 s after the loop.  The loop holds step 0 until the recorder
subscribes to every topic of the loop; then it runs its 200 steps, ends its own process
(exit 0, no signal), and the recorder is stopped with SIGINT.  In the bag every stamped
topic of the loop holds every step from t_0 = start_time to its last one, without a gap,
and /clock starts at step 0.
"""

import struct
import subprocess

import pytest

from lie_regulator_ros.bag.reader import BagReader
from lie_regulator_ros.nodes.timing import StepClock

from .conftest import BACKSTEPPING, REPO
from .test_multiprocess import _command, sigint_and_collect

DURATION = 2.0
#: Stamped topics of the loop (header first, or builtin_interfaces/Time for /clock).
STAMPED = ('/clock', '/measurements/direction_0', '/measurements/direction_1', '/imu',
           '/ground_truth/attitude', '/ground_truth/pose', '/reference/direction_0',
           '/reference/direction_1', '/reference/velocity', '/reference/acceleration',
           '/reference/attitude', '/reference/pose', '/command/torque')


def _stamp_ns(data: bytes) -> int:
    sec, nanosec = struct.unpack_from('<iI', data, 4)     # after the CDR header (LE)
    return sec * 1_000_000_000 + nanosec


def _popen(args, env):
    return subprocess.Popen(args, env=env, cwd=REPO, stdin=subprocess.DEVNULL,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)


@pytest.mark.slow
@pytest.mark.parametrize('order', ['recorder_first', 'loop_first'])
def test_external_recorder_gets_every_step_from_step_0(tmp_path, ros_env, order):
    bag = tmp_path / 'bag'
    recorder_cmd = _command('recorder_node') + ['-o', str(bag)]
    loop_cmd = _command('closed_loop_node') + [
        '--ros-args', '--params-file', str(BACKSTEPPING), '-p', f'duration:={DURATION}',
        '-p', "wait_for_nodes:=['recorder']", '-p', 'wait_for_nodes_timeout:=120.0']
    procs = {}
    try:
        if order == 'recorder_first':
            procs['recorder'] = _popen(recorder_cmd, ros_env)
            procs['loop'] = _popen(loop_cmd, ros_env)
        else:
            procs['loop'] = _popen(loop_cmd, ros_env)
            try:                # the loop waits: it does not finish without the recorder
                procs['loop'].wait(timeout=3.0)
            except subprocess.TimeoutExpired:
                pass
            assert procs['loop'].poll() is None, procs['loop'].communicate()[0][-5000:]
            procs['recorder'] = _popen(recorder_cmd, ros_env)
        loop_out = procs['loop'].communicate(timeout=180)[0]
        assert procs['loop'].returncode == 0, loop_out[-20000:]
        results = sigint_and_collect({'recorder': procs['recorder']})
    finally:
        for proc in procs.values():
            if proc.poll() is None:
                proc.kill()
                proc.communicate()
    code, recorder_out = results['recorder']
    assert code == 0, recorder_out[-20000:]
    assert 'closed_loop_node: finished' in loop_out and 'Traceback' not in loop_out, loop_out
    assert 'plant: finished after 200 steps' in loop_out, loop_out[-5000:]
    if order == 'loop_first':
        assert "wait_for_nodes ['recorder']: waiting up to 120 s" in loop_out, \
            loop_out[-5000:]

    steps = StepClock(1.0, 0.01)
    stamps = {topic: [] for topic in STAMPED}
    counts = {}
    for msg in BagReader(bag).messages():
        counts[msg.topic] = counts.get(msg.topic, 0) + 1
        if msg.topic in stamps:
            stamps[msg.topic].append(steps.step_of_ns(_stamp_ns(msg.data)))
    print({topic: (len(ks), ks[0] if ks else None, ks[-1] if ks else None)
           for topic, ks in stamps.items()})
    for topic, ks in stamps.items():
        assert ks, f'{topic}: nothing recorded ({sorted(counts)})'
        assert sorted(set(ks)) == list(range(ks[-1] + 1)), (topic, ks[:5], len(ks))
        assert ks[-1] >= 199, (topic, ks[-1])
    for topic in ('/regulator/metrics', '/regulator/internal_model'):
        assert counts.get(topic, 0) >= 200, (topic, counts.get(topic))
