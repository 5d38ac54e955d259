"""
The executables as processes, as ``ros2 run`` starts them: three, or ``closed_loop_node``.

They run the venv's console scripts (``.venv/bin/exosystem_node`` etc., what pip installs
from setup.py's CONSOLE_SCRIPTS and what ``ros2 run`` executes from ``lib/<package>`` after a
colcon build; test_colcon_layout checks that install); ``python -m`` is the fallback when
the scripts are missing.  The wheels' bootstrapper re-executes the interpreter with
``execve`` (same PID), so SIGINT reaches the node's own handler.  The plant's process
(``plant_node`` or ``closed_loop_node``) ends by itself at its duration, exit 0, after its
subscribers acknowledged the last step; the others must exit 0 on SIGINT, each after
logging its shutdown line.

Horizon 100 s of simulated time (10 000 lockstep steps, ~30 s here): the sampled-data loop
takes tr(I - R_e) from 3.9 to at most 3e-3 over [90 s, 100 s] and 5e-4 at 100 s (simulator
with the default linear command prediction; 1e-6 by 300 s), and the lockstep run over
processes must equal the simulator to 1e-9 at every step the monitor sees (some in every 5 s
of simulated time; the regulator's lockstep deadline at its maximum, so that nothing depends
on how the machine schedules the processes).  The vehicle file (config/paper_so3_vehicle.yaml:
estimator attitude, biased gyro, disturbance torque and its estimate) runs unchanged, and
an outside observer of ground truth and reference sees tr(I - R_e) fall below 1e-3 within
100 s (the issue's target; 43.5 s here, with the transient's later swings under 3e-3).
"""

import os
from pathlib import Path
import shutil
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from lie_regulator_ros import config
from lie_regulator_ros.nodes.demo import LoopMonitor
from lie_regulator_ros.nodes.process import make_executor
from lie_regulator_ros.nodes.process import spin_until
from lie_regulator_ros.nodes.timing import StepClock
from lie_regulator_ros.sim.closed_loop import simulate

from .conftest import BACKSTEPPING, REPO

EXECUTABLES = ('exosystem_node', 'plant_node', 'regulator_node')
# closed_loop_node: the same three nodes in one process (manual composition).
CONFIGURATIONS = {'three_processes': EXECUTABLES, 'one_process': ('closed_loop_node',)}
DURATION = 100.0
VEHICLE = REPO / 'config' / 'paper_so3_vehicle.yaml'
FILES = {'paper': BACKSTEPPING, 'vehicle': VEHICLE}
#: Regulator, lockstep: decide a step with the inputs at hand only after this many wall s
#: (the maximum).  Nothing is lost here (reliable QoS), but at the default 0.1 s a process
#: the loaded machine stalls that long made the regulator decide a step early, and the run
#: left the simulator (test_faults_loop.py tests the deadline itself).
NO_DEADLINE = ['-p', 'lockstep_deadline:=60.0']
#: Steps (5 s of simulated time) in each of which the monitor must have seen a step.
WINDOW = 500
#: The executables that end by themselves at the plant's duration (exit 0).
FINISHERS = ('plant_node', 'closed_loop_node')


def _command(exe):
    script = Path(sys.executable).parent / exe
    if script.is_file() and os.access(script, os.X_OK):
        return [str(script)]
    return [sys.executable, '-m', f'lie_regulator_ros.nodes.{exe}']


def failed(procs):
    """Return the processes that exited, except a plant that finished (exit 0)."""
    return [exe for exe, p in procs.items() if p.poll() is not None
            and not (exe in FINISHERS and p.returncode == 0)]


def sigint_and_collect(procs, timeout=30.0):
    """
    SIGINT every process at once; return {exe: (exit code, output)} once all are out.

    A process still running `timeout` s after the SIGINT (a hang: a clean exit takes
    about a second, bench/bench_shutdown.py) gets its native stacks taken by gdb (if
    installed and allowed), then SIGABRT: the EventsExecutor enabled faulthandler, which
    prints every thread's Python stack.  Its output then shows where the shutdown stood,
    after run_node's stages ('stopping', 'executor shut down', ...).
    """
    for proc in procs.values():
        proc.send_signal(signal.SIGINT)
    deadline = time.monotonic() + timeout
    results = {}
    for exe, proc in procs.items():
        try:
            out = proc.communicate(timeout=max(0.1, deadline - time.monotonic()))[0]
        except subprocess.TimeoutExpired:
            stacks = _native_stacks(proc.pid)
            proc.send_signal(signal.SIGABRT)
            try:
                out = proc.communicate(timeout=10.0)[0]
            except subprocess.TimeoutExpired:
                proc.kill()
                out = proc.communicate()[0]
            out += (f'\n[test] {exe} still running {timeout:g} s after SIGINT: native stacks '
                    f'then SIGABRT\n{stacks}')
        results[exe] = (proc.returncode, out)
    return results


def _native_stacks(pid):
    gdb = shutil.which('gdb')
    if gdb is None:
        return '(no gdb for native stacks)'
    try:
        done = subprocess.run([gdb, '-p', str(pid), '-batch', '-ex', 'thread apply all bt'],
                              capture_output=True, text=True, timeout=120)
    except subprocess.TimeoutExpired:
        return '(gdb timed out)'
    lines = [line for line in done.stdout.splitlines() if line.startswith(('Thread', '#'))]
    return '\n'.join(lines) or done.stderr[-2000:]


@pytest.mark.slow
@pytest.mark.parametrize('scenario', FILES)
@pytest.mark.parametrize('configuration', CONFIGURATIONS)
def test_processes_converge_and_exit_cleanly(ros_context, ros_env, configuration, scenario):
    params_file = FILES[scenario]
    steps = StepClock(1.0, 0.01)
    monitor = LoopMonitor(steps, context=ros_context)
    executor = make_executor(ros_context)
    executor.add_node(monitor)
    n = int(round(DURATION / steps.dt))
    procs = {}
    try:
        for exe in CONFIGURATIONS[configuration]:
            args = _command(exe) + ['--ros-args', '--params-file', str(params_file)]
            if exe in ('plant_node', 'closed_loop_node'):
                # start_delay: the monitor in this process may be discovered last.
                args += ['-p', f'duration:={DURATION}', '-p', 'start_delay:=4.0']
            if exe in ('regulator_node', 'closed_loop_node'):
                args += NO_DEADLINE
            procs[exe] = subprocess.Popen(args, env=ros_env, cwd=REPO,
                                          stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                                          stderr=subprocess.STDOUT, text=True)
        start = time.monotonic()
        first = []

        def finished_or_dead():
            if not first and monitor.truth:
                first.append(time.monotonic())
            # truth (plant) and reference (exosystem) come from different processes
            return (n in monitor.truth and n in monitor.reference) or bool(failed(procs))

        # The executor's own loop takes the messages, done() every 0.1 s (a spin_once per
        # message doubled this observer's cost, and a starved observer misses steps).
        spin_until(executor, finished_or_dead, timeout=240.0, poll=0.1)
        dead = failed(procs)
        assert not dead, {exe: procs[exe].communicate()[0] for exe in dead}
        assert first, 'no step observed'
        loop_s = time.monotonic() - first[0]
        print(f'startup {first[0] - start:.1f} s, {len(monitor.truth)} steps in {loop_s:.1f} s '
              f'({len(monitor.truth) / loop_s:.0f} steps/s)')
        assert n in monitor.truth and n in monitor.reference, 'the loop did not finish'
        # A finished simulation ends its process, exit 0, without a signal (issue 18);
        # the others stop on SIGINT.
        finisher = 'plant_node' if 'plant_node' in procs else 'closed_loop_node'
        out = procs[finisher].communicate(timeout=60)[0]
        assert procs[finisher].returncode == 0, out[-20000:]
        assert f'{finisher}: finished' in out and 'Traceback' not in out, out[-20000:]
        outputs = {finisher: out}
        for exe, (code, out) in sigint_and_collect(
                {exe: p for exe, p in procs.items() if exe != finisher}).items():
            outputs[exe] = out
            assert code == 0, f'{exe} exited with {code}:\n{out[-20000:]}'
            assert 'Traceback' not in out, out
        plant_out = outputs['plant_node' if 'plant_node' in outputs else 'closed_loop_node']
        assert f'plant: finished after {n} steps' in plant_out
        assert f'plant: {n} steps' in plant_out     # logged by destroy_node
    finally:
        for proc in procs.values():
            if proc.poll() is None:
                proc.kill()
                proc.communicate()
        executor.shutdown(timeout_sec=1.0)
        monitor.destroy_node()

    ks, err = monitor.attitude_error()
    # The monitor, a Python subscriber here, falls behind the loop when the machine starves
    # it (one process runs at 3-5 k steps/s); its reader histories hold 5000 steps
    # (observer_qos), seconds of such a stall.  The comparison needs the whole horizon, not
    # every step: observed steps in every 5 s of simulated time, up to step n (the start:
    # below).
    print(f'observed {len(ks)} of {n + 1} steps')
    missing = sorted(set(range(n // WINDOW + 1)) - set((ks // WINDOW).tolist()))
    unseen = [(w * WINDOW, w * WINDOW + WINDOW - 1) for w in missing]
    assert ks[-1] == n and not unseen, (len(ks), unseen)
    sim = simulate(config.load_scenario(params_file), mode='sampled', duration=DURATION)
    print(f"max |ROS - simulator| of tr(I - R_e): "
          f"{np.max(np.abs(err - sim.metrics['attitude_error'][ks])):.1e}")
    np.testing.assert_allclose(err, sim.metrics['attitude_error'][ks], atol=1e-9)
    t = ks * steps.dt
    last = t >= DURATION - 10.0
    # the observer may discover the loop a few steps late: the start is the simulator's
    assert sim.metrics['attitude_error'][0] > 3.5 and ks[0] <= 0.05 * n, ks[0]
    if scenario == 'vehicle':
        below = t[np.argmax(err < 1e-3)]
        print(f'vehicle: tr(I - R_e) < 1e-3 from t = {below:.2f} s; max over the last 10 s '
              f'{err[last].max():.2e}')
        assert np.any(err < 1e-3), 'never below 1e-3 within 100 s'
        assert err[last].max() < 5e-3, err[last].max()      # as the paper's file
        return
    assert err[last].max() < 5e-3 and err[-1] < 1e-3, (err[last].max(), err[-1])
