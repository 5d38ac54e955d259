"""
Run every benchmark and write bench/results/RESULTS.md (``make bench``).

Each entry of :data:`BENCHMARKS` names a module ``bench/bench_<name>.py`` that defines
``run(quick: bool) -> dict`` (rows built with :func:`harness.row`, see bench/harness.py) and
a ``main()``.  Every benchmark runs in its own subprocess (``python bench/bench_<name>.py
[--quick]``, which writes ``bench/results/<name>.json``), so that one benchmark's imports,
memory or ROS context cannot disturb the next and a failure is reported, not fatal.
To add a benchmark: write ``bench/bench_<name>.py`` and append its entry here.

Usage: ``run_all.py [--quick] [--only NAME ...] [--timeout S]``.
"""

import argparse
from dataclasses import dataclass
import json
from pathlib import Path
import subprocess
import sys
import time
from typing import Optional

import harness


@dataclass(frozen=True)
class Benchmark:
    """One registered benchmark: bench/bench_<name>.py, and what it measures."""

    name: str
    summary: str
    timeout_s: float = 600.0


#: The registry: run in this order by ``make bench``.
BENCHMARKS: list[Benchmark] = [
    Benchmark('regulator_step', 'one regulator step: package vs printed-equation '
                                'transcription'),
    Benchmark('simulator', "paper's 400 s scenario: package vs solve_ivp RK45"),
    Benchmark('monte_carlo', 'batched Monte-Carlo vs a loop of single trajectories'),
    Benchmark('campaign', 'robustness campaign: 2 Dask workers vs 1, Dask vs in process, '
                          'the shipped example', timeout_s=1500.0),
    Benchmark('replay', 'bag replay --rate 1 vs 2, recorder overhead on the demo loop'),
    Benchmark('ros_lockstep', 'ROS lockstep loop vs the rclpy ping-pong floor; recorder cost'),
    Benchmark('ros_realtime', 'ROS real-time loop at 500 Hz and 1 kHz: latency, missed periods'),
    Benchmark('external_recorder', 'an external recorder_node on the lockstep loop and the '
                                   '1 kHz real-time loop: rate, loss, log-time order', 900.0),
    Benchmark('shutdown', 'spin_until wake and timeout wall times; SIGINT to exit of the '
                          'three executables'),
]


def run_one(bench: Benchmark, quick: bool, timeout: Optional[float]) -> dict:
    """Run one benchmark in a subprocess; return its result dict (or a failure record)."""
    script = harness.BENCH_DIR / f'bench_{bench.name}.py'
    cmd = [sys.executable, str(script)] + (['--quick'] if quick else [])
    out_path = harness.RESULTS_DIR / f'{bench.name}.json'
    started = time.time()
    t0 = time.perf_counter()
    error = None
    try:
        proc = subprocess.run(cmd, cwd=str(harness.REPO_DIR), timeout=timeout or bench.timeout_s,
                              check=False, text=True, capture_output=True)
        sys.stdout.write(proc.stdout)
        sys.stderr.write(proc.stderr)
        if proc.returncode != 0:
            error = f'exit code {proc.returncode}: {proc.stderr.strip()[-300:]}'
    except subprocess.TimeoutExpired:
        error = f'timed out after {timeout or bench.timeout_s:g} s'
    wall = time.perf_counter() - t0
    if error is None:
        try:
            res = json.loads(out_path.read_text())
            if res.get('finished_unix', 0.0) < started:
                error = f'{out_path.name} was not rewritten by this run'
        except (OSError, ValueError) as exc:
            error = f'cannot read {out_path.name}: {exc}'
    if error is not None:
        res = {'name': bench.name, 'quick': quick, 'rows': [harness.row(
            f'{bench.name}: FAILED', error.replace('|', '/').replace('\n', ' '), met=False)],
            'notes': [], 'profile': {}, 'details': {}, 'failed': True}
    res['wall_s'] = wall
    return res


def load_earlier(bench: Benchmark) -> Optional[dict]:
    """Return the stored result of a benchmark not run now (marked as earlier), or None."""
    path = harness.RESULTS_DIR / f'{bench.name}.json'
    try:
        res = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    when = time.strftime('%Y-%m-%d %H:%M', time.localtime(res.get('finished_unix', 0.0)))
    quick = ', quick' if res.get('quick') else ''
    for r in res['rows']:
        r['metric'] = f"{r['metric']} (earlier run {when}{quick})"
    res['wall_s'] = 0.0
    return res


def _missed_profiles(results: list[dict]) -> list[str]:
    """Return markdown sections with the cProfile top entries of benchmarks that miss."""
    lines = []
    for res in results:
        if not any(r['met'] is False for r in res['rows']) or not res.get('profile'):
            continue
        for key, prof in res['profile'].items():
            if not prof.get('entries'):
                continue
            lines += ['', f"### Profile: {res['name']} / {key} (sorted by tottime)", '',
                      harness.profile_table(prof)]
    return lines


def render(results: list[dict], quick: bool, total_s: float) -> str:
    """Render RESULTS.md."""
    machine = harness.machine_info()
    rows = [r for res in results for r in res['rows']]
    targets = [r for r in rows if r['met'] is not None]
    met = sum(1 for r in targets if r['met'])
    lines = [
        '# Benchmark results',
        '',
        f"Generated by `bench/run_all.py{' --quick' if quick else ''}` on "
        f"{time.strftime('%Y-%m-%d %H:%M:%S %Z')} in {total_s:.0f} s"
        + (' (QUICK smoke run: shortened problems, not the benchmark numbers)' if quick
           else '') + '.',
        '',
        f'Machine: {harness.machine_line(machine)}.',
        '',
        'Ratios are baseline cost / package cost measured in the same run (> 1: the package '
        'is faster); timings are medians or percentiles of repeated measurements on a shared '
        'machine.  Raw numbers: `bench/results/<name>.json`.',
        '',
        f'Targets met: {met} of {len(targets)}.',
        '',
        harness.format_rows(rows),
        '',
        '## Notes',
        '',
    ]
    for res in results:
        for note in res.get('notes', []):
            lines.append(f"- {res['name']}: {note}")
        if res.get('wall_s'):
            share = res.get('cpu_share')
            share_text = '' if share is None else (
                f', CPU share {share:.0%} (process CPU time / wall; < 100 % means it shared '
                f'the CPU)')
            lines.append(f"- {res['name']}: benchmark wall time {res['wall_s']:.0f} s"
                         f'{share_text}.')
    lines += _missed_profiles(results)
    return '\n'.join(lines) + '\n'


def main(argv: Optional[list] = None) -> int:
    """Run the registered benchmarks, write RESULTS.md and print it."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0].strip())
    parser.add_argument('--quick', action='store_true', help='~1 minute smoke run')
    parser.add_argument('--only', nargs='+', metavar='NAME',
                        choices=[b.name for b in BENCHMARKS], help='run only these')
    parser.add_argument('--timeout', type=float, default=None,
                        help='per-benchmark timeout in s (default: each benchmark\'s own)')
    args = parser.parse_args(argv)
    t0 = time.perf_counter()
    results = []
    for bench in BENCHMARKS:
        if args.only and bench.name not in args.only:
            earlier = load_earlier(bench)
            if earlier is not None:
                results.append(earlier)
            continue
        print(f'=== {bench.name}: {bench.summary}', flush=True)
        results.append(run_one(bench, args.quick, args.timeout))
    text = render(results, args.quick, time.perf_counter() - t0)
    harness.RESULTS_DIR.mkdir(parents=True, exist_ok=True)
    path: Path = harness.RESULTS_DIR / 'RESULTS.md'
    path.write_text(text)
    print(text)
    print(f'wrote {path}')
    failed = [res['name'] for res in results if res.get('failed')]
    if failed:
        print(f"error: benchmark(s) failed: {', '.join(failed)}", file=sys.stderr)
    return 1 if failed else 0


if __name__ == '__main__':
    sys.exit(main())
