"""
Shared helpers of the benchmark harness (bench/run_all.py and every bench_<name>.py).

A benchmark module ``bench_<name>.py`` defines ``run(quick: bool) -> dict`` and a
``main()`` that calls :func:`bench_main`.  The dict it returns (see :func:`result`) holds
the machine description, the table rows (:func:`row`), free-form details and optional
cProfile top entries; :func:`write_result` stores it as ``bench/results/<name>.json``.
Timings are medians (and percentiles) of several repetitions measured in the same process
as the baseline they are compared with, because the machine is shared and noisy.
"""

import argparse
import cProfile
import io
import json
import os
from pathlib import Path
import platform
import pstats
import resource
import statistics
import sys
import time
from typing import Any, Callable, Optional, Sequence

import numpy as np

BENCH_DIR = Path(__file__).resolve().parent
REPO_DIR = BENCH_DIR.parent
RESULTS_DIR = BENCH_DIR / 'results'
SCENARIO = REPO_DIR / 'config' / 'paper_so3_backstepping.yaml'

#: Environment variables that change how numpy's BLAS runs (reported, never set here).
THREAD_ENV = ('OPENBLAS_NUM_THREADS', 'OMP_NUM_THREADS', 'MKL_NUM_THREADS',
              'OPENBLAS_CORETYPE', 'OPENBLAS_VERBOSE')


def _cpu_model() -> str:
    """Return the 'model name' line of /proc/cpuinfo (or platform.processor())."""
    try:
        for line in Path('/proc/cpuinfo').read_text().splitlines():
            if line.startswith('model name'):
                return line.split(':', 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or 'unknown'


def _blas_info() -> Any:
    """Describe the BLAS numpy uses: threadpoolctl if installed, else numpy's build config."""
    try:
        import threadpoolctl
        return {'threadpoolctl': threadpoolctl.threadpool_info()}
    except ImportError:
        pass
    try:
        cfg = np.show_config(mode='dicts')
        blas = cfg.get('Build Dependencies', {}).get('blas', {})
        keys = ('name', 'version', 'openblas configuration')
        return {'threadpoolctl': 'not installed',
                'numpy_blas': {k: blas.get(k) for k in keys}}
    except Exception as exc:  # description only, never fatal
        return {'error': repr(exc)}


def proc_cpu_s(pid: int) -> float:
    """Return utime + stime (s) of a process from /proc/<pid>/stat (all its threads)."""
    text = Path(f'/proc/{pid}/stat').read_text()
    fields = text.rsplit(')', 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf('SC_CLK_TCK')


def machine_info() -> dict:
    """Describe the machine and the software stack a measurement ran on."""
    import scipy
    try:
        load = os.getloadavg()
    except OSError:
        load = None
    return {
        'cpu_model': _cpu_model(),
        'logical_cpus': os.cpu_count(),
        'load_average_1_5_15': load,
        'platform': platform.platform(),
        'python': sys.version.split()[0],
        'implementation': platform.python_implementation(),
        'numpy': np.__version__,
        'scipy': scipy.__version__,
        'blas': _blas_info(),
        'thread_env': {k: os.environ.get(k) for k in THREAD_ENV},
    }


def machine_line(info: dict) -> str:
    """Return a one-line summary of :func:`machine_info`."""
    env = ', '.join(f'{k}={v}' for k, v in info['thread_env'].items() if v is not None)
    blas = info['blas'].get('numpy_blas', info['blas'].get('threadpoolctl'))
    if isinstance(blas, dict):
        blas = f"{blas.get('name')} {blas.get('version')}"
    elif isinstance(blas, list) and blas:
        blas = ', '.join(f"{b.get('internal_api')} {b.get('version')} "
                         f"({b.get('num_threads')} threads)" for b in blas)
    load = info['load_average_1_5_15']
    load_text = 'n/a' if load is None else ' '.join(f'{v:.2f}' for v in load)
    return (f"{info['cpu_model']}, {info['logical_cpus']} logical CPUs, load avg "
            f"{load_text}; {info['implementation']} {info['python']}, numpy "
            f"{info['numpy']}, scipy {info['scipy']}, BLAS {blas}; "
            f"{env or 'no BLAS thread env vars set'}")


def row(metric: str, package: str, baseline: str = '-', ratio: Optional[float] = None,
        target: str = '-', met: Optional[bool] = None, **values: Any) -> dict:
    """
    Build one table row.

    package / baseline are formatted texts; ratio is baseline cost / package cost (> 1 means
    the package is faster) or None; met is None for rows without a target; values are raw
    numbers kept in the JSON.
    """
    return {'metric': metric, 'package': package, 'baseline': baseline, 'ratio': ratio,
            'target': target, 'met': met, 'values': values}


def result(name: str, quick: bool, rows: Sequence[dict], details: Optional[dict] = None,
           profile: Optional[dict] = None, notes: Sequence[str] = ()) -> dict:
    """Assemble the dict a benchmark's run() returns."""
    return {'name': name, 'quick': quick, 'machine': machine_info(),
            'finished_unix': time.time(), 'rows': list(rows), 'details': details or {},
            'profile': profile or {}, 'notes': list(notes)}


def write_result(res: dict) -> Path:
    """Write ``bench/results/<name>.json`` (NaN/inf as strings) and return its path."""
    RESULTS_DIR.mkdir(parents=True, exist_ok=True)
    path = RESULTS_DIR / f"{res['name']}.json"
    path.write_text(json.dumps(_jsonable(res), indent=1) + '\n')
    return path


def _jsonable(obj: Any) -> Any:
    """Convert numpy scalars/arrays and non-finite floats for json."""
    if isinstance(obj, dict):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return _jsonable(obj.tolist())
    if isinstance(obj, np.generic):
        return _jsonable(obj.item())
    if isinstance(obj, float) and not np.isfinite(obj):
        return repr(obj)
    return obj


def _cpu_seconds() -> float:
    """CPU time used so far by this process and its waited-for children (s)."""
    children = resource.getrusage(resource.RUSAGE_CHILDREN)
    return time.process_time() + children.ru_utime + children.ru_stime


def bench_main(name: str, run: Callable[[bool], dict], argv: Optional[list] = None) -> int:
    """Parse --quick, run the benchmark, write and print its result; return an exit code."""
    parser = argparse.ArgumentParser(description=f'benchmark {name} (writes '
                                                 f'bench/results/{name}.json)')
    parser.add_argument('--quick', action='store_true', help='short smoke run')
    args = parser.parse_args(argv)
    cpu0, wall0 = _cpu_seconds(), time.perf_counter()
    res = run(args.quick)
    # CPU time (this process and its children) / wall: well below 1 means a shared CPU.
    res['cpu_share'] = (_cpu_seconds() - cpu0) / (time.perf_counter() - wall0)
    path = write_result(res)
    print(format_rows(res['rows']))
    print(f'wrote {path}')
    return 0


def random_rotations(rng: np.random.Generator, n: int) -> np.ndarray:
    """Return n uniformly distributed rotation matrices (from normalised quaternions)."""
    q = rng.normal(size=(n, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    w, x, y, z = q.T
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
        np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
        np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
    ], axis=-2)


# --------------------------------------------------------------------------- timing


def percentiles_us(samples_ns: np.ndarray) -> dict:
    """Return p50, p90, p99, max and mean (microseconds) of per-call times in ns."""
    s = np.asarray(samples_ns, dtype=float) * 1e-3
    p50, p90, p99 = np.percentile(s, [50, 90, 99])
    return {'p50_us': float(p50), 'p90_us': float(p90), 'p99_us': float(p99),
            'max_us': float(s.max()), 'mean_us': float(s.mean()), 'calls': int(s.size)}


def timer_overhead_ns(calls: int = 20000) -> float:
    """Median cost of one ``perf_counter_ns()`` pair around an empty body (ns)."""
    clock = time.perf_counter_ns
    out = np.empty(calls)
    for i in range(calls):
        t0 = clock()
        out[i] = clock() - t0
    return float(np.median(out))


def timed(fn: Callable[[], Any]) -> tuple[float, Any]:
    """Run fn once; return (wall seconds, its result)."""
    t0 = time.perf_counter()
    value = fn()
    return time.perf_counter() - t0, value


def median(values: Sequence[float]) -> float:
    """Median of a non-empty sequence."""
    return float(statistics.median(values))


def profile_top(fn: Callable[[], Any], top: int = 15, sort: str = 'tottime') -> dict:
    """Run fn under cProfile; return its wall time and the top entries as text and rows."""
    prof = cProfile.Profile()
    t0 = time.perf_counter()
    prof.runcall(fn)
    wall = time.perf_counter() - t0
    stream = io.StringIO()
    stats = pstats.Stats(prof, stream=stream)
    stats.sort_stats(sort).print_stats(top)
    entries = []
    for (filename, line, func), (_cc, ncalls, tottime, cumtime, _callers) in sorted(
            stats.stats.items(), key=lambda kv: kv[1][2 if sort == 'tottime' else 3],
            reverse=True)[:top]:
        short = filename.replace(str(REPO_DIR) + os.sep, '')
        if 'site-packages' in short:
            short = short.split('site-packages' + os.sep, 1)[1]
        entries.append({'function': f'{short}:{line}({func})', 'ncalls': ncalls,
                        'tottime_s': round(tottime, 4), 'cumtime_s': round(cumtime, 4)})
    return {'wall_s_under_profile': wall, 'sort': sort, 'entries': entries,
            'text': stream.getvalue()}


def profile_table(prof: dict, limit: int = 12) -> str:
    """Format the entries of :func:`profile_top` as a markdown table."""
    lines = ['| ncalls | tottime (s) | cumtime (s) | function |', '|---:|---:|---:|---|']
    for e in prof['entries'][:limit]:
        lines.append(f"| {e['ncalls']} | {e['tottime_s']:.3f} | {e['cumtime_s']:.3f} | "
                     f"`{e['function']}` |")
    return '\n'.join(lines)


# --------------------------------------------------------------------------- formatting


def fmt_us(value: float) -> str:
    """Format microseconds."""
    return f'{value:.1f} us' if value < 1000 else f'{value / 1000:.2f} ms'


def fmt_s(value: float) -> str:
    """Format seconds."""
    return f'{value:.2f} s' if value >= 1 else f'{value * 1000:.1f} ms'


def fmt_rate(value: float) -> str:
    """Format a rate (per second) with an SI prefix."""
    for scale, prefix in ((1e9, 'G'), (1e6, 'M'), (1e3, 'k')):
        if value >= scale:
            return f'{value / scale:.2f} {prefix}/s'
    return f'{value:.1f} /s'


def fmt_ratio(ratio: Optional[float]) -> str:
    """Format a speed ratio."""
    if ratio is None:
        return '-'
    return f'{ratio:.1f}x' if ratio < 100 else f'{ratio:.0f}x'


def fmt_met(met: Optional[bool]) -> str:
    """Format the met? column."""
    return '-' if met is None else ('yes' if met else '**no**')


def format_rows(rows: Sequence[dict]) -> str:
    """Format rows as the markdown table of RESULTS.md."""
    lines = ['| metric | package | baseline | ratio | target | met? |',
             '|---|---|---|---:|---|---|']
    for r in rows:
        lines.append(f"| {r['metric']} | {r['package']} | {r['baseline']} | "
                     f"{fmt_ratio(r['ratio'])} | {r['target']} | {fmt_met(r['met'])} |")
    return '\n'.join(lines)
