"""
Benchmark 3: Monte-Carlo throughput, batched continuous run against a loop of single runs.

Package: ``simulate(scenario, mode='continuous', initial_poses=(N, 3, 3), full_state=False)``
(one compiled RKMK4 run over the batch, parallel over the trajectories on every core; the
metrics are kept, the states are not).  Judged (issue 14): at N = 10 000 at least
THROUGHPUT_TARGET trajectory-steps/s of the loop's own wall time (``wall_time_s``; the
one-time compile or cache load is ``compile_time_s``, reported).  Baseline: a Python loop
over the same N initial attitudes, one ``simulate(..., initial_poses=(3, 3))`` per
trajectory, with ``full_state=True`` (for a single trajectory this is the faster option: its
metrics are computed once, vectorised, at the end; both options are probed and reported).
Same scenario, dt and horizon; throughput = N x steps / wall (trajectory-steps per second).
N = 1, 100, 10 000.  The loop at N = 10 000 is extrapolated from the timed loop at N = 100
(the loop's cost is linear in N).  Every batched run executes in a fresh subprocess that
reports its wall time and peak resident memory (``resource.getrusage`` ru_maxrss), and the
metrics of the batched run are checked against the loop for the trajectories both ran.
"""

import json
import os
import resource
import subprocess
import sys
import time

import numpy as np

import harness
from lie_regulator_ros.config import load_scenario
from lie_regulator_ros.sim.closed_loop import simulate

NAME = 'monte_carlo'
SIZES = (1, 100, 10_000)
#: Trajectory-steps/s at N = 10 000 on this 2-core machine (issue 14).
THROUGHPUT_TARGET = 3.2e6
SEED = 3
METRICS = ('attitude_error', 'rate_error', 'internal_model_error')


def initial_poses(n: int, seed: int = SEED) -> np.ndarray:
    """Return n uniformly random initial attitudes (n, 3, 3), the same for every run."""
    return harness.random_rotations(np.random.default_rng(seed), n)


def _final_metrics(traj, index=None) -> dict:
    """Return the final value of each metric (for trajectory `index` of a batch)."""
    out = {}
    for key in METRICS:
        m = traj.metrics.get(key)
        if m is None:
            continue
        last = np.asarray(m)[-1]
        out[key] = float(last if index is None else last[index])
    return out


def child(n: int, duration: float, dt: float, check: int) -> dict:
    """Run one batched simulation in this (fresh) process; report wall and peak memory."""
    scenario = load_scenario(harness.SCENARIO)
    poses = initial_poses(n)
    rss0 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    t0 = time.perf_counter()
    traj = simulate(scenario, duration=duration, dt=dt, mode='continuous',
                    initial_poses=poses, full_state=False)
    call = time.perf_counter() - t0
    rss1 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return {'n': n, 'duration': duration, 'dt': dt, 'steps': traj.steps,
            'wall_s': traj.wall_time_s, 'compile_time_s': traj.compile_time_s,
            'call_s': call,
            'maxrss_before_kib': rss0, 'maxrss_peak_kib': rss1,
            'final_metrics': [_final_metrics(traj, i) for i in range(min(check, n))]}


def child_command(n: int, duration: float, dt: float, check: int) -> list[str]:
    """Return the command line that runs :func:`child` in a fresh interpreter."""
    return [sys.executable, str(harness.BENCH_DIR / 'bench_monte_carlo.py'), '--child',
            str(n), repr(duration), repr(dt), str(check)]


def run_child(n: int, duration: float, dt: float, check: int, env=None) -> dict:
    """Run :func:`child` in a subprocess (optionally with a modified environment)."""
    proc = subprocess.run(child_command(n, duration, dt, check), capture_output=True,
                          text=True, env=env, check=False,
                          cwd=str(harness.REPO_DIR))
    if proc.returncode != 0:
        raise RuntimeError(f'child {n} failed:\n{proc.stderr[-2000:]}')
    return json.loads(proc.stdout.strip().splitlines()[-1])


def loop_baseline(scenario, poses: np.ndarray, duration: float, dt: float,
                  full_state: bool = True) -> tuple[float, list]:
    """Loop over single trajectories; return (wall s, final metrics per trajectory)."""
    finals = []
    t0 = time.perf_counter()
    for X0 in poses:
        traj = simulate(scenario, duration=duration, dt=dt, mode='continuous',
                        initial_poses=X0, full_state=full_state)
        finals.append(_final_metrics(traj))
    return time.perf_counter() - t0, finals


def _max_diff(a: list, b: list) -> float:
    """Largest absolute difference of matching final metrics."""
    return max((abs(x[k] - y[k]) for x, y in zip(a, b) for k in x), default=0.0)


def run(quick: bool) -> dict:
    """Run the benchmark (1 s horizon); quick: 0.2 s horizon and a 20-trajectory loop."""
    def log(msg: str) -> None:
        print(f'[{NAME}] {msg}', flush=True)

    scenario = load_scenario(harness.SCENARIO)
    dt = scenario.sim_dt
    duration = 0.2 if quick else 1.0
    n_loop = 20 if quick else 100
    # medians of 3 fresh processes at every size: on a shared machine one run of the
    # judged size can land in a busy second
    reps = {1: 3, 100: 3, 10_000: 3}
    cpu0, wall0 = time.process_time(), time.perf_counter()
    # Loop baseline: both single-trajectory options probed, the faster one used.
    probe = initial_poses(3)
    w_true, _ = loop_baseline(scenario, probe, duration, dt, full_state=True)
    w_false, _ = loop_baseline(scenario, probe, duration, dt, full_state=False)
    loop_full_state = w_true <= w_false
    log(f'loop probe (3 trajectories): full_state=True {w_true:.2f} s, '
        f'full_state=False {w_false:.2f} s')
    poses = initial_poses(n_loop)
    loop_walls = []
    for _ in range(2 if quick else 1):
        w, loop_finals = loop_baseline(scenario, poses, duration, dt, loop_full_state)
        loop_walls.append(w)
    per_traj = harness.median(loop_walls) / n_loop
    log(f'loop over {n_loop} single trajectories: {harness.median(loop_walls):.2f} s '
        f'({per_traj * 1e3:.1f} ms per trajectory)')
    steps = int(round(duration / dt))
    rows, runs = [], {}
    for n in SIZES:
        recs = [run_child(n, duration, dt, check=min(n, n_loop)) for _ in range(reps[n])]
        wall = harness.median([r['wall_s'] for r in recs])
        rec = recs[0]
        if n == n_loop:
            loop_wall, loop_how = harness.median(loop_walls), 'timed'
        elif n < n_loop:
            loop_wall = harness.median([loop_baseline(scenario, initial_poses(n), duration, dt,
                                                      loop_full_state)[0] for _ in range(3)])
            loop_how = 'timed'
        else:
            loop_wall, loop_how = per_traj * n, f'extrapolated from the {n_loop}-loop'
        diff = _max_diff(rec['final_metrics'], loop_finals[:len(rec['final_metrics'])])
        pkg_rate = n * steps / wall
        loop_rate = n * steps / loop_wall
        ratio = pkg_rate / loop_rate
        peak_mib = rec['maxrss_peak_kib'] / 1024.0
        extra_mib = (rec['maxrss_peak_kib'] - rec['maxrss_before_kib']) / 1024.0
        runs[n] = {'batched': recs, 'batched_wall_median_s': wall, 'loop_wall_s': loop_wall,
                   'loop': loop_how, 'max_final_metric_diff_vs_loop': diff,
                   'peak_rss_mib': peak_mib, 'peak_rss_increase_mib': extra_mib}
        log(f'N={n}: batched {wall:.2f} s ({harness.fmt_rate(pkg_rate)} traj-steps), loop '
            f'{loop_wall:.2f} s ({loop_how}), ratio {ratio:.1f}, peak RSS {peak_mib:.0f} MiB')
        target = n == 10_000
        rows.append(harness.row(
            f'Monte-Carlo N = {n}, {duration:g} s at dt {dt:g} s: trajectory-steps/s',
            f'{harness.fmt_rate(pkg_rate)} (batched; peak RSS {peak_mib:.0f} MiB, '
            f'+{extra_mib:.0f} MiB over import; cache load {rec["compile_time_s"]:.2f} s)',
            f'{harness.fmt_rate(loop_rate)} (loop{"" if loop_how == "timed" else ", extrap."})',
            ratio, f'>= {harness.fmt_rate(THROUGHPUT_TARGET)}' if target else '-',
            (pkg_rate >= THROUGHPUT_TARGET) if target else None,
            package_wall_s=wall, loop_wall_s=loop_wall, trajectory_steps_per_s=pkg_rate))
    # Diagnostic: the same N = 10 000 run on one numba thread (environment of the child
    # only): how the parallel loop scales over the machine's cores.
    diag_duration = 0.5 if quick else 1.0
    env1 = dict(os.environ, NUMBA_NUM_THREADS='1')
    d_default = run_child(10_000, diag_duration, dt, check=0)
    d_single = run_child(10_000, diag_duration, dt, check=0, env=env1)
    diag = {'duration_s': diag_duration, 'default_wall_s': d_default['wall_s'],
            'one_thread_wall_s': d_single['wall_s'], 'cores': os.cpu_count(),
            'speedup': d_single['wall_s'] / d_default['wall_s']}
    log(f"diagnostic N=10000, {diag_duration:g} s: default {d_default['wall_s']:.2f} s, "
        f"NUMBA_NUM_THREADS=1 {d_single['wall_s']:.2f} s")
    n_diag = 10_000 * int(round(diag_duration / dt))
    rows.append(harness.row(
        f'Monte-Carlo N = 10000 on all {os.cpu_count()} cores against NUMBA_NUM_THREADS=1 '
        '(diagnostic: parallel scaling)',
        f"{harness.fmt_rate(n_diag / d_default['wall_s'])}",
        f"{harness.fmt_rate(n_diag / d_single['wall_s'])} (one thread)", diag['speedup']))
    # Where the batched run's time goes (N = 10 000, a few steps).
    big = initial_poses(10_000)
    prof = harness.profile_top(lambda: simulate(
        scenario, duration=diag_duration, dt=dt, mode='continuous', initial_poses=big,
        full_state=False))
    prof['n'], prof['horizon_s'] = 10_000, diag_duration
    details = {'dt': dt, 'duration_s': duration, 'steps': steps, 'loop_size': n_loop,
               'loop_full_state': loop_full_state,
               'loop_probe_s': {'full_state_true': w_true, 'full_state_false': w_false},
               'loop_walls_s': loop_walls, 'runs': runs, 'threads_diagnostic': diag,
               'cpu_share_parent': (time.process_time() - cpu0) / (time.perf_counter() - wall0)}
    notes = [
        f'Loop baseline: one simulate() per trajectory with full_state={loop_full_state} '
        f'(probe: True {w_true:.2f} s, False {w_false:.2f} s for 3 trajectories); at N = '
        f'10000 it is extrapolated from the timed {n_loop}-trajectory loop.',
        'Batched runs in fresh subprocesses; peak memory = ru_maxrss of that process.',
        'Batched and loop final metrics agree to '
        f"{max(r['max_final_metric_diff_vs_loop'] for r in runs.values()):.1e}.",
    ]
    return harness.result(NAME, quick, rows, details, {'batched_n10000': prof}, notes)


def main(argv=None) -> int:
    """Run from the command line (``--quick`` for a short run)."""
    argv = sys.argv[1:] if argv is None else argv
    if argv and argv[0] == '--child':
        n, duration, dt, check = int(argv[1]), float(argv[2]), float(argv[3]), int(argv[4])
        print(json.dumps(child(n, duration, dt, check)))
        return 0
    return harness.bench_main(NAME, run, argv)


if __name__ == '__main__':
    sys.exit(main())
