"""
Benchmark 2: the paper's 400 s backstepping scenario, package simulator against solve_ivp.

Baseline: :mod:`baseline_ivp`, ``scipy.integrate.solve_ivp`` (RK45, rtol 1e-9, atol 1e-12)
on the same continuous closed loop.  Package: ``simulate(scenario, mode='continuous',
dt=dt)`` (RKMK4, fixed step, all states recorded).  The final states must agree to 1e-6
(attitude and exosystem attitude as Frobenius distances of the rotation matrices, body
rate, internal-model state delta); the package's dt is searched on a grid of steps that
divide the horizon, starting at the paper's dt = 0.01 s and moving to larger steps while
the agreement holds or to smaller ones until it holds.  A candidate whose error, predicted
from the closest measured one with the method's order 4 (error ~ dt^4), exceeds
TOLERANCE / MARGIN is not run (and reported with its prediction), to keep the run short.

The speed ratio uses the solve_ivp run and the run at the selected dt (same process, one
after the other); three interleaved repetitions over the first 10 s give its spread.
"""

import json
import os
from pathlib import Path
import re
import signal
import subprocess
import sys
import tempfile
import time
from typing import Optional

import numpy as np

import baseline_ivp as bi
import harness
from lie_regulator_ros.config import load_scenario
from lie_regulator_ros.sim.closed_loop import _ExactExosystemState, _generic_continuous, simulate

NAME = 'simulator'
TOLERANCE = 1e-6
RATIO_TARGET = 100.0
#: Real-time factor at the paper's dt (issue 14).
RTF_TARGET = 2000.0
#: wall_time_s of the shipped SE(2) two-robot scenario (issue 14).
SE2_TARGET_S = 1.0
PAPER_DT = 0.01
#: Candidate steps (s), each dividing 400 s (and the quick horizons) exactly.
CANDIDATES = (0.04, 0.025, 0.02, 0.01, 0.005, 0.004, 0.0032, 0.0025, 0.002, 0.0016)
ORDER = 4
#: A candidate is run only if its predicted error is below TOLERANCE / MARGIN.
MARGIN = 1.5


def package_final(scenario, duration: float, dt: float) -> tuple[dict, float, int]:
    """
    Run the package's continuous simulation; return (final state, wall s, steps).

    The wall time is the trajectory's ``wall_time_s`` (the loop, as summary.json reports it;
    the one-time compile or cache load is its ``compile_time_s``, reported apart).
    """
    traj = simulate(scenario, duration=duration, dt=dt, mode='continuous')
    wall = traj.wall_time_s
    final = {k: traj.states[k][-1] for k in ('X', 'X_d', 'rate', 'delta')}
    return final, wall, traj.steps


#: ROS domain of the regulator_node start-up probe (loopback only, see start_times).
DOMAIN_START = 96
_READY = re.compile(r'step kernels ready in ([0-9.]+) s')


def node_start(config: Path, env: dict) -> dict:
    """
    Start the real ``regulator_node`` executable and time its kernels' start-up.

    The node logs 'regulator: step kernels ready in X s' from its constructor (the
    compile or cache load before its first step); the process is stopped (SIGINT) once the
    line is read.  Returns the logged time and the process's time to that line.
    """
    exe = str(Path(sys.executable).with_name('regulator_node'))
    env = dict(env, ROS_DOMAIN_ID=str(DOMAIN_START), ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST',
               PYTHONUNBUFFERED='1')
    env.pop('ROS_STATIC_PEERS', None)
    t0 = time.perf_counter()
    proc = subprocess.Popen([exe, '--ros-args', '--params-file', str(config)], env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        for line in proc.stdout:
            found = _READY.search(line)
            if found:
                return {'regulator_node_kernels_s': float(found.group(1)),
                        'regulator_node_to_log_s': time.perf_counter() - t0}
        raise RuntimeError(f'regulator_node exited ({proc.wait()}) without the ready line')
    finally:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(timeout=20)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


def start_times(config: Path) -> dict:
    """
    Cold (compiling) and cached start of ``regulator_node`` and ``lie-regulator simulate``.

    Each runs in a fresh process with NUMBA_CACHE_DIR set to a new empty folder (cold:
    numba compiles every kernel and writes the cache), then again with the same folder
    (cached: numba loads the compiled code).  Reported: the time regulator_node logs for its
    kernels, and the compile_time_s of summary.json (simulate, sampled and continuous).
    """
    out = {}
    with tempfile.TemporaryDirectory() as cache, tempfile.TemporaryDirectory() as runs:
        env = dict(os.environ, NUMBA_CACHE_DIR=cache)
        cli = str(Path(sys.executable).with_name('lie-regulator'))
        for label in ('cold', 'cached'):
            row = node_start(config, env)
            for mode in ('sampled', 'continuous'):
                dest = Path(runs) / f'{label}-{mode}'
                t0 = time.perf_counter()
                subprocess.run([cli, 'simulate', str(config), '--duration', '10', '--mode',
                                mode, '--out', str(dest)], env=env, capture_output=True,
                               text=True, check=True, timeout=600)
                summary = json.loads((dest / 'summary.json').read_text())
                row[f'simulate_{mode}_process_s'] = time.perf_counter() - t0
                row[f'simulate_{mode}_compile_time_s'] = summary['compile_time_s']
                row[f'simulate_{mode}_wall_time_s'] = summary['wall_time_s']
            out[label] = row
    return out


def se2_rows(quick: bool) -> tuple[list, dict]:
    """
    Time the SE(2) two-robot scenario as shipped: compiled Theorem 1 loop against numpy.

    Package: ``simulate`` (sim.se2_kernels, its summary ``wall_time_s``); baseline: the
    generic numpy RKMK4 of ``closed_loop._generic_continuous`` (one Python call per stage),
    the path it replaced, on the same scenario (a 12 s horizon when quick).
    """
    scenario = load_scenario(harness.REPO_DIR / 'config' / 'se2_two_robots.yaml')
    duration = 12.0 if quick else scenario.duration
    dt = scenario.sim_dt
    traj = simulate(scenario, duration=duration, dt=dt)
    exo = scenario.exosystem
    n = int(round(duration / dt))
    m = scenario.regulator.internal_model.state_dim
    t0 = time.perf_counter()
    X, X_d, delta, _t, _wall = _generic_continuous(
        scenario, n, dt, scenario.plant.initial_pose, scenario.exosystem_initial, np.zeros(m),
        _ExactExosystemState(exo.S, exo.w0), 1, None, time.perf_counter())
    numpy_s = time.perf_counter() - t0
    err = max(float(np.abs(X[-1] - traj.states['X'][-1]).max()),
              float(np.abs(delta[-1] - traj.states['delta'][-1]).max()))
    row = harness.row(
        f'SE(2) two-robot scenario as shipped ({duration:g} s, dt {dt:g} s, Theorem 1), '
        'wall_time_s', f'{harness.fmt_s(traj.wall_time_s)} (compile or load '
        f'{traj.compile_time_s:.2f} s; final state within {err:.1e} of numpy)',
        f'{harness.fmt_s(numpy_s)} (generic numpy RKMK4)', numpy_s / traj.wall_time_s,
        f'<= {SE2_TARGET_S:g} s', traj.wall_time_s <= SE2_TARGET_S,
        package_s=traj.wall_time_s, baseline_s=numpy_s)
    return [row], {'duration_s': duration, 'wall_time_s': traj.wall_time_s,
                   'compile_time_s': traj.compile_time_s, 'numpy_s': numpy_s,
                   'max_final_difference': err}


#: Issue 15: the vehicle file's max tr(I - R_e) over the last 50 s of 400 s (sampled), and
#: how much worse the gyro-only baseline must be.
VEHICLE_TARGET = 1e-4
GYRO_ONLY_FACTOR = 100.0


def vehicle_rows(quick: bool) -> tuple[list, dict]:
    """Rows of the vehicle scenario files beside the nominal one (sampled mode, 400 s)."""
    config = Path(harness.SCENARIO).parent
    duration = 100.0 if quick else 400.0
    found = {}
    for key, name in (('nominal', 'paper_so3_backstepping.yaml'),
                      ('vehicle', 'paper_so3_vehicle.yaml'),
                      ('gyro_only', 'paper_so3_vehicle_gyro_only.yaml')):
        tr = simulate(load_scenario(config / name), mode='sampled', duration=duration)
        err = tr.metrics['attitude_error']
        found[key] = {'file': name, 'max_last_50s': float(err[tr.t >= duration - 50.0].max()),
                      'final': float(err[-1]), 'wall_s': tr.wall_time_s}
    v, g, nom = found['vehicle'], found['gyro_only'], found['nominal']
    factor = g['max_last_50s'] / v['max_last_50s']
    rows = [harness.row(
        f'Vehicle file, sampled {duration:g} s: max tr(I - R_e) over the last 50 s '
        '(estimator attitude, d_hat; nominal beside it)',
        f"{v['max_last_50s']:.2e} (nominal {nom['max_last_50s']:.2e})",
        f"{g['max_last_50s']:.2e} (gyro-only baseline)", factor,
        f'< {VEHICLE_TARGET:g}, baseline >= {GYRO_ONLY_FACTOR:g}x worse',
        v['max_last_50s'] < VEHICLE_TARGET and factor >= GYRO_ONLY_FACTOR,
        vehicle=v['max_last_50s'], gyro_only=g['max_last_50s'],
        nominal=nom['max_last_50s'])]
    return rows, found


def max_error(errors: dict) -> float:
    """Return the largest of the final-state errors."""
    return max(errors.values())


def search_dt(scenario, duration: float, reference: dict, log) -> tuple[list, Optional[float]]:
    """
    Find the largest candidate dt whose final state agrees with the reference.

    Starts at the paper's dt; a candidate is run only if its error predicted (order 4) from
    the closest measured step is below TOLERANCE / MARGIN, else it is recorded as not run.
    Returns (tried: list of dicts per candidate, selected dt or None).
    """
    tried: dict[float, dict] = {}

    def run_dt(dt: float) -> dict:
        final, wall, steps = package_final(scenario, duration, dt)
        err = bi.final_state_errors(final, reference)
        rec = {'dt': dt, 'run': True, 'wall_s': wall, 'steps': steps, 'errors': err,
               'max_error': max_error(err), 'ok': max_error(err) <= TOLERANCE}
        log(f"  dt {dt:g}: {steps} steps, {wall:.1f} s, max error {rec['max_error']:.2e} "
            f"({'ok' if rec['ok'] else 'too large'})")
        tried[dt] = rec
        return rec

    def predicted(dt: float) -> float:
        measured = [r for r in tried.values() if r['run']]
        near = min(measured, key=lambda r: abs(np.log(r['dt'] / dt)))
        return near['max_error'] * (dt / near['dt']) ** ORDER

    def skip(dt: float) -> bool:
        p = predicted(dt)
        if p <= TOLERANCE / MARGIN:
            return False
        tried[dt] = {'dt': dt, 'run': False, 'predicted_max_error': p}
        log(f'  dt {dt:g}: not run, predicted max error {p:.2e} > {TOLERANCE / MARGIN:.2e}')
        return True

    cands = sorted(c for c in CANDIDATES if abs(duration / c - round(duration / c)) < 1e-9)
    start = cands.index(PAPER_DT)
    best = None
    if run_dt(PAPER_DT)['ok']:                        # larger steps while it holds
        best = PAPER_DT
        for dt in cands[start + 1:]:
            if skip(dt) or not run_dt(dt)['ok']:
                break
            best = dt
    else:                                             # smaller steps until it holds
        for dt in reversed(cands[:start]):
            if not skip(dt) and run_dt(dt)['ok']:
                best = dt
                break
    return [tried[k] for k in sorted(tried, reverse=True)], best


def run(quick: bool) -> dict:
    """Run the benchmark; quick: a 10 s horizon instead of the paper's 400 s."""
    def log(msg: str) -> None:
        print(f'[{NAME}] {msg}', flush=True)

    scenario = load_scenario(harness.SCENARIO)
    duration = 10.0 if quick else scenario.duration
    cpu0, wall0 = time.process_time(), time.perf_counter()
    log(f'solve_ivp RK45 rtol {bi.RTOL:g} atol {bi.ATOL:g} over {duration:g} s ...')
    t0 = time.perf_counter()
    reference, sol = bi.solve(scenario, duration)
    ivp_wall = time.perf_counter() - t0
    log(f'  {ivp_wall:.1f} s, {sol.nfev} rhs evaluations')
    tried, best = search_dt(scenario, duration, reference, log)
    by_dt = {r['dt']: r for r in tried}
    paper = by_dt[PAPER_DT]
    rows = []
    details = {'duration_s': duration, 'tolerance': TOLERANCE, 'selected_dt': best,
               'ivp': {'wall_s': ivp_wall, 'nfev': int(sol.nfev), 'method': 'RK45',
                       'rtol': bi.RTOL, 'atol': bi.ATOL}, 'dt_search': tried}
    profile = {}
    if best is not None:
        sel = by_dt[best]
        ratio = ivp_wall / sel['wall_s']
        rows.append(harness.row(
            f'Simulator {duration:g} s scenario, wall time at dt = {best:g} s (final state '
            f'within {TOLERANCE:g} of solve_ivp)',
            f"{harness.fmt_s(sel['wall_s'])} ({sel['steps']} RKMK4 steps, max error "
            f"{sel['max_error']:.1e})",
            f'{harness.fmt_s(ivp_wall)} (solve_ivp RK45, {sol.nfev} rhs calls)', ratio,
            f'>= {RATIO_TARGET:g}x', ratio >= RATIO_TARGET,
            package_s=sel['wall_s'], baseline_s=ivp_wall))
        rows.append(harness.row(
            f'Simulator real-time factor at dt = {best:g} s', f"{duration / sel['wall_s']:.1f}x"
            ' real time', f'{duration / ivp_wall:.1f}x real time (solve_ivp)', None,
            'report', None, real_time_factor=duration / sel['wall_s']))
    else:
        rows.append(harness.row(
            f'Simulator {duration:g} s scenario: dt meeting {TOLERANCE:g} agreement',
            f'none of {CANDIDATES} s', harness.fmt_s(ivp_wall), None, f'>= {RATIO_TARGET:g}x',
            False))
    suffix = '' if paper['ok'] else f' (misses the {TOLERANCE:g} agreement: info only)'
    rows.append(harness.row(
        f'Simulator at the paper dt = {PAPER_DT:g} s{suffix}',
        f"{harness.fmt_s(paper['wall_s'])}, {duration / paper['wall_s']:.1f}x real time, max "
        f"error {paper['max_error']:.1e}", harness.fmt_s(ivp_wall), ivp_wall / paper['wall_s'],
        f'>= {RTF_TARGET:g}x real time', duration / paper['wall_s'] >= RTF_TARGET,
        real_time_factor=duration / paper['wall_s']))
    se2, details['se2'] = se2_rows(quick)
    rows += se2
    vehicle, details['vehicle'] = vehicle_rows(quick)
    rows += vehicle
    # Start-up: compiling against loading the kernels (issue 14, item 5).
    starts = start_times(harness.SCENARIO)
    details['start_times'] = starts
    for label in ('cold', 'cached'):
        st = starts[label]
        rows.append(harness.row(
            f'Start-up, {label} numba cache: regulator_node kernels (its log line) / '
            f'lie-regulator simulate (compile_time_s, sampled / continuous)',
            f"{st['regulator_node_kernels_s']:.2f} s / "
            f"{st['simulate_sampled_compile_time_s']:.2f} s / "
            f"{st['simulate_continuous_compile_time_s']:.2f} s",
            f"processes {st['regulator_node_to_log_s']:.1f} s (to the log line) / "
            f"{st['simulate_sampled_process_s']:.1f} s / "
            f"{st['simulate_continuous_process_s']:.1f} s", None, 'report', None))
    # Repeatability: three interleaved repetitions over a short window.
    window = 5.0 if quick else 10.0
    dt_rep = best or PAPER_DT
    reps = []
    for _ in range(3):
        t0 = time.perf_counter()
        bi.solve(scenario, window)
        w_ivp = time.perf_counter() - t0
        _final, w_pkg, _steps = package_final(scenario, window, dt_rep)
        reps.append({'ivp_s': w_ivp, 'package_s': w_pkg, 'ratio': w_ivp / w_pkg})
    details['repetitions_window'] = {
        'dt': dt_rep, 'runs': reps, 'median_ratio': harness.median([r['ratio'] for r in reps])}
    ratios = ', '.join(f"{r['ratio']:.2f}" for r in reps)
    log(f'  {window:g} s window x3 at dt {dt_rep:g}: ratios {ratios}')
    # Where the package's time goes (a shortened horizon: cProfile doubles the cost).
    prof_duration = 5.0 if quick else 10.0
    profile['package_run'] = harness.profile_top(
        lambda: simulate(scenario, duration=prof_duration, dt=dt_rep, mode='continuous'))
    profile['package_run']['horizon_s'] = prof_duration
    profile['package_run']['dt'] = dt_rep
    details['cpu_share'] = (time.process_time() - cpu0) / (time.perf_counter() - wall0)
    notes = [
        f'solve_ivp and the package run one after the other in one process; the {window:g} s '
        f"window repeated 3x (interleaved) gives ratio median "
        f"{details['repetitions_window']['median_ratio']:.2f}.",
        'dt search (final-state max error vs solve_ivp): ' + '; '.join(
            f"{r['dt']:g} s: {r['max_error']:.1e}" if r['run']
            else f"{r['dt']:g} s: not run (predicted {r['predicted_max_error']:.1e})"
            for r in tried),
        f'cProfile of the package over the first {prof_duration:g} s at dt {dt_rep:g} s.',
    ]
    return harness.result(NAME, quick, rows, details, profile, notes)


def main(argv=None) -> int:
    """Run from the command line (``--quick`` for a 10 s horizon)."""
    return harness.bench_main(NAME, run, argv)


if __name__ == '__main__':
    sys.exit(main())
