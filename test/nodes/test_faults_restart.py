"""
Kill the regulator process mid-run (SIGKILL) and start a new one: the loop converges again.

Lockstep, three processes (the executables).  While no regulator runs, the plant waits at
its step (simulated time stands still) and its watchdog re-publishes the step's
measurements every watchdog_period; the new regulator takes the first re-published step
k_r with a fresh internal model (delta = 0) and its attitude estimate reset to X(0)
(docs/safety.md).  The run equals the fault simulation with a regulator restart at k_r
(sim/faults.py) to 1e-9 and converges again.
"""

import re
import signal
import subprocess

import numpy as np
import pytest

from lie_regulator_ros import config
from lie_regulator_ros.nodes.demo import LoopMonitor
from lie_regulator_ros.nodes.process import make_executor
from lie_regulator_ros.nodes.process import spin_until as spin_executor
from lie_regulator_ros.nodes.timing import StepClock
from lie_regulator_ros.sim.faults import FaultModel, simulate_faults

from .conftest import BACKSTEPPING, REPO
from .test_multiprocess import _command
from .test_multiprocess import failed
from .test_multiprocess import NO_DEADLINE
from .test_multiprocess import sigint_and_collect
from .test_multiprocess import WINDOW

DURATION = 50.0
KILL_AT = 1000          # step (t = 10 s)


def _start(exe, extra, env):
    args = _command(exe) + ['--ros-args', '--params-file', str(BACKSTEPPING)] + extra
    return subprocess.Popen(args, env=env, cwd=REPO, stdin=subprocess.DEVNULL,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)


@pytest.mark.slow
def test_killed_regulator_is_replaced_and_the_loop_converges_again(ros_context, ros_env):
    steps = StepClock(1.0, 0.01)
    monitor = LoopMonitor(steps, context=ros_context)
    executor = make_executor(ros_context)
    executor.add_node(monitor)
    n = int(round(DURATION / steps.dt))
    procs = {}
    outputs = {}

    def spin_until(done, timeout):
        # The executor's own loop takes the messages (see test_multiprocess); every 0.05 s:
        # done, or a process dead?
        spin_executor(executor, lambda: done() or bool(failed(procs)), timeout=timeout,
                      poll=0.05)
        dead = failed(procs)
        assert not dead, {exe: procs[exe].communicate()[0][-3000:] for exe in dead}
        return done()

    try:
        procs['exosystem_node'] = _start('exosystem_node', [], ros_env)
        procs['plant_node'] = _start('plant_node', [
            '-p', f'duration:={DURATION}', '-p', 'start_delay:=4.0',
            '-p', 'watchdog_period:=0.2'], ros_env)
        procs['regulator_node'] = _start('regulator_node', NO_DEADLINE, ros_env)
        assert spin_until(lambda: max(monitor.truth, default=-1) >= KILL_AT, 120.0)
        old = procs.pop('regulator_node')
        old.send_signal(signal.SIGKILL)
        outputs['killed'] = old.communicate(timeout=30)[0]
        assert old.returncode == -signal.SIGKILL
        spin_until(lambda: False, 1.0)             # messages in flight arrive
        stalled = max(monitor.truth)
        spin_until(lambda: False, 0.5)             # no regulator: the plant waits
        assert max(monitor.truth) == stalled
        procs['regulator_node'] = _start('regulator_node', NO_DEADLINE, ros_env)
        assert spin_until(lambda: n in monitor.truth, 180.0), 'the loop did not finish'
        spin_until(lambda: False, 0.3)
        for exe, (code, out) in sigint_and_collect(procs).items():
            outputs[exe] = out
            assert code == 0, f'{exe} exited with {code}:\n{out[-20000:]}'
            assert 'Traceback' not in out, out
    finally:
        for proc in procs.values():
            if proc.poll() is None:
                proc.kill()
                proc.communicate()
        executor.shutdown(timeout_sec=1.0)
        monitor.destroy_node()

    first = re.findall(r'regulator: first step k = (\d+)', outputs['regulator_node'])
    assert len(first) == 1, outputs['regulator_node'][-2000:]
    k_r = int(first[0])
    assert k_r == stalled >= KILL_AT        # the step the plant waited at (re-published)
    assert 'no progress at step' in outputs['plant_node']      # the watchdog re-published
    ks, err = monitor.attitude_error()
    # Observed steps in every 5 s of simulated time (the monitor may miss some: see
    # test_multiprocess), up to step n.
    missing = sorted(set(range(n // WINDOW + 1)) - set((ks // WINDOW).tolist()))
    assert ks[-1] == n and not missing, (len(ks), [w * WINDOW for w in missing])
    sc = config.load_scenario(BACKSTEPPING)
    sim = simulate_faults(sc, FaultModel(restart_steps=(k_r,)), duration=DURATION)
    diff = float(np.max(np.abs(err - sim.trajectory.metrics['attitude_error'][ks])))
    t = ks * steps.dt
    before = err[(t > 8.0) & (t <= k_r * steps.dt)].max()
    after = err[(t > k_r * steps.dt) & (t < k_r * steps.dt + 15.0)].max()
    final = err[t >= DURATION - 5.0].max()
    print(f'killed at step {stalled}, new regulator from step {k_r}; tr(I - R_e): max '
          f'{before:.3f} in [8 s, restart], {after:.3f} in the 15 s after, {final:.2e} over '
          f'[{DURATION - 5:.0f}, {DURATION:.0f}] s; max |ROS - simulation| {diff:.1e}')
    assert diff < 1e-9
    assert after > before            # a fresh internal model: the error grows first
    assert final < 0.1               # and converges again (simulation: 0.05)
