"""
Benchmark: how fast spin_until (run_node's loop) ends, and how fast the executables exit.

The unit tests of :func:`lie_regulator_ros.nodes.process.spin_until` check which callbacks
ran before it returned, on a stepped clock; the wall times live here.  In one process, per
executor ('events', 'single'), repeated:

* wake: a 10 ms timer completes the `wake` future on its 5th tick (poll 10 s): wall time
  from that callback to spin_until's return;
* timeout, idle executor: ``spin_until(lambda: False, timeout=0.3, poll=0.1)`` with a
  10 ms timer: wall time past the 0.3 s;
* timeout, busy executor: the same while a message re-publishes itself without a pause
  (rclpy 7.1's EventsExecutor alone never returns at its own timeout then; spin_until's
  poll timer must get its turn), poll 0.05 s.

Then the three executables (console scripts, paper backstepping file) in lockstep: SIGINT
to all three at once mid-loop, wall time to each exit (run_node: the handler sets a flag,
spin_until sees it within a poll, then the executor, nodes and context are shut down).

ROS runs with ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` on domains 95 (in process) and
96 (the executables).
"""

import os
from pathlib import Path
import signal
import subprocess
import sys
import time

import harness
import numpy as np

NAME = 'shutdown'
DOMAIN_INPROC, DOMAIN_PROCS = 95, 96
os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
os.environ.pop('ROS_STATIC_PEERS', None)
EXECUTABLES = ('exosystem_node', 'plant_node', 'regulator_node')
#: A clean exit well inside the 30 s the multi-process tests allow.
EXIT_TARGET_S = 5.0


def _spin_until_times(kind: str, reps: int) -> dict:
    """Wall times (s) of spin_until's wake, idle timeout and busy timeout on `kind`."""
    import rclpy
    from rclpy.task import Future
    from std_msgs.msg import Int64

    from lie_regulator_ros.nodes.process import make_executor
    from lie_regulator_ros.nodes.process import spin_until

    context = rclpy.Context()
    rclpy.init(context=context, domain_id=DOMAIN_INPROC)
    node = rclpy.create_node(f'bench_spin_until_{kind}', context=context)
    executor = make_executor(context, kind)
    executor.add_node(node)
    out = {'wake_s': [], 'idle_over_s': [], 'busy_over_s': [], 'busy_echoes': []}
    try:
        for _ in range(reps):
            ticks = [0]
            woken_at = [0.0]
            wake = Future()

            def on_tick(ticks=ticks, wake=wake, woken_at=woken_at):
                ticks[0] += 1
                if ticks[0] == 5:
                    woken_at[0] = time.perf_counter()
                    wake.set_result(True)

            timer = node.create_timer(0.01, on_tick)
            spin_until(executor, wake.done, timeout=20.0, poll=10.0, wake=wake)
            out['wake_s'].append(time.perf_counter() - woken_at[0])
            t0 = time.perf_counter()
            spin_until(executor, lambda: False, timeout=0.3, poll=0.1)
            out['idle_over_s'].append(time.perf_counter() - t0 - 0.3)
            node.destroy_timer(timer)
        pub = node.create_publisher(Int64, 'ping', 10)
        count = [0]

        def echo(msg):
            count[0] += 1
            pub.publish(msg)

        node.create_subscription(Int64, 'ping', echo, 10)
        spin_until(executor, lambda: pub.get_subscription_count() == 1, timeout=10.0)
        pub.publish(Int64())
        for _ in range(reps):
            before = count[0]
            t0 = time.perf_counter()
            spin_until(executor, lambda: False, timeout=0.3, poll=0.05)
            out['busy_over_s'].append(time.perf_counter() - t0 - 0.3)
            out['busy_echoes'].append(count[0] - before)
    finally:
        executor.shutdown(timeout_sec=1.0)
        node.destroy_node()
        rclpy.try_shutdown(context=context)
    return out


def _command(exe: str) -> list:
    script = Path(sys.executable).parent / exe
    if script.is_file() and os.access(script, os.X_OK):
        return [str(script)]
    return [sys.executable, '-m', f'lie_regulator_ros.nodes.{exe}']


def _exit_times(runs: int, loop_s: float) -> list:
    """SIGINT the three executables `loop_s` s into their loop; each run's exit times."""
    env = dict(os.environ, ROS_DOMAIN_ID=str(DOMAIN_PROCS), PYTHONUNBUFFERED='1')
    env.pop('_ROS_WHEELS_BOOTSTRAP_COMPLETE', None)
    results = []
    # A background job starts with SIGINT ignored, which children inherit: give them the
    # default (a caught signal is reset to it by exec), as from a terminal.
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        for _ in range(runs):
            results.append(_one_exit_run(env, loop_s))
    finally:
        signal.signal(signal.SIGINT, previous)
    return results


def _one_exit_run(env: dict, loop_s: float) -> dict:
    """One run of :func:`_exit_times`: {executable: (seconds to exit, exit code)}."""
    procs = {}
    try:
        for exe in EXECUTABLES:
            args = _command(exe) + ['--ros-args', '--params-file', str(harness.SCENARIO)]
            if exe == 'plant_node':
                args += ['-p', 'duration:=1000.0', '-p', 'start_delay:=1.0']
            procs[exe] = subprocess.Popen(
                args, env=env, cwd=str(harness.REPO_DIR), stdin=subprocess.DEVNULL,
                stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        # The loop runs once the plant logs its start; then loop_s s more.
        for line in procs['plant_node'].stdout:
            if 'starting lockstep' in line:
                break
        time.sleep(loop_s)
        t0 = time.perf_counter()
        for proc in procs.values():
            proc.send_signal(signal.SIGINT)
        run = {}
        while len(run) < len(procs) and time.perf_counter() - t0 < 60.0:
            for exe, proc in procs.items():
                if exe not in run and proc.poll() is not None:
                    run[exe] = (time.perf_counter() - t0, proc.returncode)
            time.sleep(0.01)
        for exe in procs:
            run.setdefault(exe, (float('inf'), None))
        return run
    finally:
        for proc in procs.values():
            if proc.poll() is None:
                proc.kill()
            proc.communicate()


def _ms(values) -> str:
    v = np.asarray(values) * 1e3
    return f'median {np.median(v):.1f} ms, max {v.max():.1f} ms'


def run(quick: bool) -> dict:
    """Measure spin_until on both executors, then the executables' exit after SIGINT."""
    reps = 3 if quick else 20
    rows, details = [], {}
    for kind in ('events', 'single'):
        t = _spin_until_times(kind, reps)
        details[f'spin_until_{kind}'] = t
        label = {'events': 'EventsExecutor', 'single': 'SingleThreadedExecutor'}[kind]
        rows.append(harness.row(
            f'spin_until ({label}): wall time from the callback that completes `wake` to '
            f'the return (poll 10 s), {reps} runs', _ms(t['wake_s']), target='< 0.1 s',
            met=max(t['wake_s']) < 0.1, wake_s=t['wake_s']))
        rows.append(harness.row(
            f'spin_until ({label}): wall time past a 0.3 s timeout, poll 0.1 s, idle '
            f'executor (a 10 ms timer), {reps} runs', _ms(t['idle_over_s']),
            target='>= 0 and < 0.2 s (two polls)',
            met=min(t['idle_over_s']) >= 0.0 and max(t['idle_over_s']) < 0.2,
            over_s=t['idle_over_s']))
        rows.append(harness.row(
            f'spin_until ({label}): wall time past a 0.3 s timeout, poll 0.05 s, executor '
            f'kept busy by a self-echoing message, {reps} runs',
            _ms(t['busy_over_s']) + f' ({int(np.median(t["busy_echoes"]))} echoes per spin)',
            target='>= 0 and < 0.1 s (two polls)',
            met=min(t['busy_over_s']) >= 0.0 and max(t['busy_over_s']) < 0.1,
            over_s=t['busy_over_s'], echoes=t['busy_echoes']))
    runs = 1 if quick else 5
    exits = _exit_times(runs, 2.0)
    details['exit_after_sigint'] = exits
    text = []
    worst = 0.0
    clean = True
    for exe in EXECUTABLES:
        times = [r[exe][0] for r in exits]
        worst = max(worst, max(times))
        clean = clean and all(r[exe][1] == 0 for r in exits)
        text.append(f'{exe} {np.median(times):.2f} s (max {max(times):.2f})')
    rows.append(harness.row(
        f'SIGINT to the three executables 2 s into a lockstep loop: wall time to each exit '
        f'(exit code 0), median of {runs}', ', '.join(text), target=f'< {EXIT_TARGET_S:g} s',
        met=clean and worst < EXIT_TARGET_S, worst_s=worst, clean=clean))
    notes = ['the unit tests check the behaviour on a stepped clock (test/nodes/'
             'test_common.py); these are the wall times on this machine']
    return harness.result(NAME, quick, rows, details=details, notes=notes)


def main(argv=None) -> int:
    """Run the benchmark (``--quick`` for a smoke run)."""
    return harness.bench_main(NAME, run, argv)


if __name__ == '__main__':
    sys.exit(main())
