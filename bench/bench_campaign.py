"""
Benchmark: robustness campaigns on dask.distributed (issue 17).

Rows, all measured in one session on this machine, each a median of REPS interleaved
repetitions (the machine is shared: the load average before and after each repetition is
kept in the JSON, and a row notes when it was high):

* **2 workers vs 1 worker**: the throughput (trajectory-steps per second of the run's
  wall time, ``RunStats.steps_per_s``) of the same campaign on a 2-worker and on a
  1-worker ``LocalCluster`` (processes, one thread each, 127.0.0.1); target >= 1.7x.
* **Dask's cost against the in-process parallel kernel**: the same campaign run in this
  process (``client=None``, every core: the thread pool over the nogil sampled kernel,
  or the parallel continuous kernel) against the 2-worker cluster; cost = Dask wall /
  in-process wall - 1; target < 10 %.  Sampled mode (the shipped example's) and
  continuous mode (the batched prange kernel of ``montecarlo``) each get a row.
* **The shipped example**: ``lie-regulator campaign config/campaign_inertia_gains.yaml``
  in a subprocess, fresh output directory, cluster start-up and figures included;
  target < 10 min.

The throughput campaigns are the shipped example's parameters with fewer attitudes and a
shorter horizon (:func:`bench_campaign_file`).  Every cluster is started and its workers
warmed (the numba caches loaded) before the clock starts; the start-up is reported
separately.  The tables of every run of a campaign must be equal bit for bit (checked).
"""

import json
import logging
import os
from pathlib import Path
import subprocess
import sys
import tempfile
import time

import pyarrow.parquet as pq
import yaml

import harness
from lie_regulator_ros.sim import campaign as C

NAME = 'campaign'
EXAMPLE = harness.REPO_DIR / 'config' / 'campaign_inertia_gains.yaml'
REPS = 3
SCALING_TARGET = 1.7
OVERHEAD_TARGET = 0.10
EXAMPLE_TARGET_S = 600.0
#: A load average (1 min) above this many times the cores makes a row noisy.
BUSY_LOAD = 1.25


def bench_campaign_file(folder: Path, mode: str, attitudes: int, duration: float) -> Path:
    """Write the shipped example with another mode, attitude count and horizon."""
    data = yaml.safe_load(EXAMPLE.read_text())
    data.update(scenario=str(EXAMPLE.parent / data['scenario']), mode=mode,
                attitudes=attitudes, duration=duration, chunk=max(1, attitudes // 2))
    data['metrics'] = dict(data['metrics'], window=min(data['metrics']['window'],
                                                       duration / 4))
    path = folder / f'bench_{mode}.yaml'
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


def _load() -> float:
    return os.getloadavg()[0]


def _columns(path: Path) -> dict:
    table = pq.read_table(path)
    return {c: table[c].to_numpy(zero_copy_only=False).tobytes() for c in table.column_names}


def _cpu(client) -> float:
    """Return the CPU seconds used so far by the workers (this process when no client)."""
    if client is None:
        return time.process_time()
    return sum(client.run(time.process_time).values())


def _warm(camp: C.Campaign) -> C.Task:
    """Return a one-trajectory, one-step-horizon task of the campaign (loads the kernels)."""
    task = C.make_tasks(camp, chunk=1)[0]
    return C.Task(task.name, task.values, 0, 0, 1, task.seed, task.mode,
                  min(task.duration, 1.0), task.record_period, task.threshold,
                  min(task.window, 0.5), 1)


def run_modes(folder: Path, camp: C.Campaign, log) -> dict:
    """
    Run one campaign REPS times on 1 worker, 2 workers and in process, interleaved.

    Besides the wall time, each run records the CPU seconds its workers used
    (trajectory-steps per CPU second: the speed of a core the run got, whatever the other
    processes took) and the busy fraction (task compute time / (workers x wall): the share
    of the wall time the workers spent in tasks, i.e. Dask's idle time).
    """
    # dask.distributed: only this benchmark's cluster runs need it
    from distributed import Client
    logging.getLogger('distributed').setLevel(logging.WARNING)   # the scheduler's INFO lines
    cores = os.cpu_count() or 1
    warm = _warm(camp)
    C.run_task(warm)
    runs: dict = {'1 worker': [], '2 workers': [], 'in-process': []}
    startup = {}
    tables = []
    clusters = {}
    try:
        for label, n in (('1 worker', 1), ('2 workers', 2)):
            t0 = time.perf_counter()
            cluster = C.local_cluster(n)
            client = Client(cluster)
            client.run(C.run_task, warm)                # every worker loads the kernels
            startup[label] = time.perf_counter() - t0
            clusters[label] = (cluster, client)
        for rep in range(REPS):
            for label in ('1 worker', '2 workers', 'in-process'):
                out = folder / f'{camp.mode}-{label.replace(" ", "")}-{rep}'
                client = clusters[label][1] if label in clusters else None
                load0 = _load()
                cpu0 = _cpu(client)
                stats = C.run_campaign(camp, out, client)
                cpu = _cpu(client) - cpu0
                width = len(client.scheduler_info()['workers']) if client else cores
                runs[label].append({'wall_s': stats.wall_s, 'steps_per_s': stats.steps_per_s,
                                    'compute_s': stats.compute_s, 'cpu_s': cpu,
                                    'steps_per_cpu_s': stats.trajectory_steps_run / cpu,
                                    'busy_fraction': stats.compute_s / (width * stats.wall_s),
                                    'trajectory_steps': stats.trajectory_steps_run,
                                    'hosts': stats.hosts, 'load_before': load0,
                                    'load_after': _load()})
                tables.append(_columns(out / 'trajectories.parquet'))
                log(f'{camp.mode} rep {rep} {label}: {stats.wall_s:.2f} s, '
                    f'{stats.steps_per_s / 1e6:.2f} M traj-steps/s (load {load0:.1f})')
    finally:
        for cluster, client in clusters.values():
            client.close()
            cluster.close()
    identical = all(t == tables[0] for t in tables)
    med = {k: harness.median([r['wall_s'] for r in v]) for k, v in runs.items()}
    rate = {k: harness.median([r['steps_per_s'] for r in v]) for k, v in runs.items()}
    per_cpu = {k: harness.median([r['steps_per_cpu_s'] for r in v]) for k, v in runs.items()}
    busy = {k: harness.median([r['busy_fraction'] for r in v]) for k, v in runs.items()}
    loads = [r[k] for v in runs.values() for r in v for k in ('load_before', 'load_after')]
    return {'runs': runs, 'median_wall_s': med, 'median_steps_per_s': rate,
            'median_steps_per_cpu_s': per_cpu, 'median_busy_fraction': busy,
            'cluster_startup_s': startup, 'identical_tables': identical,
            'trajectory_steps': camp.total_steps(), 'max_load': max(loads),
            'points': len(camp.points), 'attitudes': camp.attitudes,
            'duration_s': camp.duration}


def run_example(folder: Path, log) -> dict:
    """Run the shipped example with the command line, fresh, and time it."""
    out = folder / 'example'
    load0 = _load()
    t0 = time.perf_counter()
    proc = subprocess.run([sys.executable, '-m', 'lie_regulator_ros.cli', 'campaign',
                           str(EXAMPLE), '--out', str(out), '--fresh'],
                          capture_output=True, text=True, cwd=str(harness.REPO_DIR),
                          check=False)
    wall = time.perf_counter() - t0
    if proc.returncode != 0:
        raise RuntimeError(f'example failed:\n{proc.stderr[-2000:]}')
    report = json.loads((out / 'campaign.json').read_text())
    log(f'example: {wall:.1f} s (load {load0:.1f} -> {_load():.1f})')
    return {'wall_s': wall, 'load_before': load0, 'load_after': _load(),
            'stdout': proc.stdout.splitlines(), 'overall': report['overall'],
            'last_run': report['last_run']}


def run(quick: bool) -> dict:
    """Run the benchmark; quick: tiny campaigns and no example run."""
    def log(msg: str) -> None:
        print(f'[{NAME}] {msg}', flush=True)

    cores = os.cpu_count() or 1
    rows, details, notes = [], {}, []
    with tempfile.TemporaryDirectory(prefix='bench_campaign_') as tmp:
        folder = Path(tmp)
        sizes = {'sampled': (4, 10.0) if quick else (40, 100.0),
                 'continuous': (4, 2.0) if quick else (40, 25.0)}
        for mode, (attitudes, duration) in sizes.items():
            camp = C.load_campaign(bench_campaign_file(folder, mode, attitudes, duration))
            res = run_modes(folder, camp, log)
            details[mode] = res
            busy = res['max_load'] > BUSY_LOAD * cores
            noisy = (f'; load avg up to {res["max_load"]:.1f} on {cores} cores: other '
                     'processes shared the CPU, unreliable' if busy else '')
            rate, wall = res['median_steps_per_s'], res['median_wall_s']
            what = (f'{res["points"]} points x {res["attitudes"]} attitudes x '
                    f'{res["duration_s"]:g} s {mode}, {res["trajectory_steps"] / 1e6:.0f} M '
                    'trajectory-steps')
            if mode == 'sampled':
                scaling = rate['2 workers'] / rate['1 worker']
                rows.append(harness.row(
                    f'Campaign throughput, 2 Dask workers vs 1 ({what}; median of {REPS})',
                    f'{harness.fmt_rate(rate["2 workers"])} traj-steps (2 workers)',
                    f'{harness.fmt_rate(rate["1 worker"])} (1 worker){noisy}', scaling,
                    f'>= {SCALING_TARGET}x', scaling >= SCALING_TARGET,
                    two_workers_steps_per_s=rate['2 workers'],
                    one_worker_steps_per_s=rate['1 worker']))
            cost = wall['2 workers'] / wall['in-process'] - 1.0
            kernel = ('thread pool over the nogil sampled kernel' if mode == 'sampled'
                      else 'parallel continuous kernel (prange)')
            rows.append(harness.row(
                f'Campaign on 2 Dask workers vs in process ({kernel}, {cores} cores; {what})',
                f'{harness.fmt_s(wall["2 workers"])} (Dask cost {100 * cost:+.1f} %)',
                f'{harness.fmt_s(wall["in-process"])} (in process){noisy}',
                wall['in-process'] / wall['2 workers'], f'< {100 * OVERHEAD_TARGET:.0f} %',
                cost < OVERHEAD_TARGET, dask_wall_s=wall['2 workers'],
                in_process_wall_s=wall['in-process'], cost=cost))
            if not res['identical_tables']:
                notes.append(f'{mode}: the tables of the runs DIFFER (must be identical)')
            else:
                notes.append(f'{mode}: the {3 * REPS} tables (1 worker, 2 workers, in '
                             'process) are identical bit for bit.')
            notes.append(f'{mode}: trajectory-steps per CPU second of the workers (a '
                         'core\'s speed, whatever the load): ' + ', '.join(
                             f'{k} {harness.fmt_rate(v)}'
                             for k, v in res['median_steps_per_cpu_s'].items())
                         + '; time the Dask workers spent in tasks / (workers x wall): '
                         + ', '.join(f'{k} {v:.0%}'
                                     for k, v in res['median_busy_fraction'].items()
                                     if k != 'in-process'))
            notes.append(f'{mode}: cluster start-up with warm workers (not in the rows): '
                         + ', '.join(f'{k} {v:.1f} s' for k, v in
                                     res['cluster_startup_s'].items()))
        if not quick:
            ex = run_example(folder, log)
            details['example'] = ex
            busy = max(ex['load_before'], ex['load_after']) > BUSY_LOAD * cores
            o = ex['overall']
            shared = (f' (load avg {ex["load_before"]:.1f} -> {ex["load_after"]:.1f}: '
                      'shared CPU)' if busy else '')
            rows.append(harness.row(
                'Shipped example campaign_inertia_gains.yaml (50 points x 200 attitudes x '
                '200 s sampled, LocalCluster, start-up and figures included)',
                f'{harness.fmt_s(ex["wall_s"])} ({o["n_converged"]}/{o["n_trajectories"]} '
                f'converged)', '-' + shared, None, f'< {EXAMPLE_TARGET_S / 60:.0f} min',
                ex['wall_s'] < EXAMPLE_TARGET_S, wall_s=ex['wall_s']))
    return harness.result(NAME, quick, rows, details, notes=notes)


def main(argv=None) -> int:
    """Run from the command line (``--quick`` for a short run)."""
    return harness.bench_main(NAME, run, argv)


if __name__ == '__main__':
    sys.exit(main())
