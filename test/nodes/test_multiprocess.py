"""
The executables as processes, as ``ros2 run`` starts them: three, or ``closed_loop_node``.

They run the venv's console scripts (``.venv/bin/exosystem_node`` etc., what pip installs
from setup.py's CONSOLE_SCRIPTS and what ``ros2 run`` executes from ``lib/<package>`` after a
colcon build; test_colcon_layout checks that install); ``python -m`` is the fallback when
the scripts are missing.  The wheels' bootstrapper re-executes the interpreter with
``execve`` (same PID), so SIGINT reaches the node's own handler: each process must exit 0
after logging its shutdown line.

Horizon 100 s of simulated time (10 000 lockstep steps, ~30 s here): the sampled-data loop
takes tr(I - R_e) from 3.9 to at most 3e-3 over [90 s, 100 s] and 5e-4 at 100 s (simulator
with the default linear command prediction; 1e-6 by 300 s), and the lockstep run over
processes must equal the simulator to 1e-9.  The vehicle file (config/paper_so3_vehicle.yaml:
estimator attitude, biased gyro, disturbance torque and its estimate) runs unchanged, and
an outside observer of ground truth and reference sees tr(I - R_e) fall below 1e-3 within
100 s (the issue's target; 43.5 s here, with the transient's later swings under 3e-3).
"""

import os
from pathlib import Path
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from lie_regulator_ros import config
from lie_regulator_ros.nodes.common import make_executor, StepClock
from lie_regulator_ros.nodes.demo import LoopMonitor
from lie_regulator_ros.sim.closed_loop import simulate

from .conftest import BACKSTEPPING, REPO

EXECUTABLES = ('exosystem_node', 'plant_node', 'regulator_node')
# closed_loop_node: the same three nodes in one process (manual composition).
CONFIGURATIONS = {'three_processes': EXECUTABLES, 'one_process': ('closed_loop_node',)}
DURATION = 100.0
VEHICLE = REPO / 'config' / 'paper_so3_vehicle.yaml'
FILES = {'paper': BACKSTEPPING, 'vehicle': VEHICLE}


def _command(exe):
    script = Path(sys.executable).parent / exe
    if script.is_file() and os.access(script, os.X_OK):
        return [str(script)]
    return [sys.executable, '-m', f'lie_regulator_ros.nodes.{exe}']


@pytest.mark.slow
# Three DDS processes on a loaded 2-core machine: one rerun absorbs a rare slow shutdown
# (seen once in CI: a regulator_node not out 30 s after SIGINT); a real failure fails twice.
@pytest.mark.flaky(reruns=1, reruns_delay=2)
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
            procs[exe] = subprocess.Popen(args, env=ros_env, cwd=REPO,
                                          stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                                          stderr=subprocess.STDOUT, text=True)
        start = time.monotonic()
        first = None
        # truth (plant) and reference (exosystem) come from different processes: wait for both
        while (n not in monitor.truth or n not in monitor.reference) \
                and time.monotonic() - start < 240.0:
            executor.spin_once(timeout_sec=0.1)
            if first is None and monitor.truth:
                first = time.monotonic()
            dead = [exe for exe, p in procs.items() if p.poll() is not None]
            assert not dead, {exe: procs[exe].communicate()[0] for exe in dead}
        assert first is not None, 'no step observed'
        loop_s = time.monotonic() - first
        print(f'startup {first - start:.1f} s, {len(monitor.truth)} steps in {loop_s:.1f} s '
              f'({len(monitor.truth) / loop_s:.0f} steps/s)')
        assert n in monitor.truth and n in monitor.reference, 'the loop did not finish'
        # Let the last messages in, then stop everything with SIGINT.
        end = time.monotonic() + 0.3
        while time.monotonic() < end:
            executor.spin_once(timeout_sec=0.05)
        for proc in procs.values():
            proc.send_signal(signal.SIGINT)
        outputs = {exe: proc.communicate(timeout=30)[0] for exe, proc in procs.items()}
        for exe, proc in procs.items():
            assert proc.returncode == 0, (exe, proc.returncode, outputs[exe])
            assert 'Traceback' not in outputs[exe], outputs[exe]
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
    # Three processes: late discovery may miss a few.  One process runs at 3-5 k steps/s,
    # faster than this Python monitor takes messages: the publishers' reliable keep_last 10
    # histories then overwrite what it has not acknowledged (7 % lost in a CI run).
    share = 0.95 if configuration == 'three_processes' else 0.5
    assert len(ks) >= share * (n + 1) and ks[-1] == n, (len(ks), n)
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
