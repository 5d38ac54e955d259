"""
Instructions per Monte-Carlo trajectory-step, counted by cachegrind (a diagnostic).

Wall-clock figures on a shared machine vary by tens of percent; an instruction count does
not.  This runs the Monte-Carlo benchmark's child (``bench_monte_carlo.py --child``: the
batched continuous run of the paper's backstepping scenario, 1 s at dt 0.01) under
``valgrind --tool=cachegrind --cache-sim=no`` on one thread at two batch sizes and divides
the difference of the two totals by the difference of their trajectory-steps, so that
start-up, compilation and the shared reference cancel.  ``--slp`` counts with numba's SLP
vectoriser on (``NUMBA_SLP_VECTORIZE=1``, off by default in numba).  Needs valgrind; not
part of ``make bench`` (it takes about 10 minutes: under valgrind the kernels are compiled
for valgrind's CPU model, in a cache folder of their own, by a first run not counted).  Writes
bench/results/instructions[_slp].json.  docs/architecture.md ("Hot paths") cites it.

Usage: ``count_instructions.py [--slp] [--sizes N1 N2]``.
"""

import argparse
import json
import os
import re
import shutil
import subprocess
import sys
import tempfile

import bench_monte_carlo
import harness

STEPS = 100   # 1 s at dt 0.01


def count(n: int, slp: bool, cache_dir: str) -> int:
    """Return the instructions cachegrind counts for one child run of n trajectories."""
    env = dict(os.environ, NUMBA_NUM_THREADS='1', NUMBA_SLP_VECTORIZE='1' if slp else '0',
               NUMBA_CACHE_DIR=cache_dir)
    cmd = ['valgrind', '--tool=cachegrind', '--cache-sim=no', '--cachegrind-out-file=/dev/null',
           # the ROS wheels' bootstrapper re-executes the interpreter; JIT code needs the
           # self-modifying-code check
           '--trace-children=yes', '--smc-check=all-non-file',
           *bench_monte_carlo.child_command(n, 1.0, 0.01, 1)]
    proc = subprocess.run(cmd, capture_output=True, text=True, env=env, check=False,
                          cwd=str(harness.REPO_DIR))
    refs = re.findall(r'I\s+refs:\s+([\d,]+)', proc.stderr)
    if proc.returncode != 0 or not refs:
        raise RuntimeError(f'cachegrind run (n = {n}) failed:\n{proc.stderr[-2000:]}')
    return int(refs[-1].replace(',', ''))


def main() -> None:
    """Count both sizes, print and write the per-step figure."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[1])
    parser.add_argument('--slp', action='store_true', help='NUMBA_SLP_VECTORIZE=1')
    parser.add_argument('--sizes', type=int, nargs=2, default=(200, 10_000), metavar='N')
    args = parser.parse_args()
    if shutil.which('valgrind') is None:
        sys.exit('count_instructions: valgrind is not installed')
    small, large = sorted(args.sizes)
    if small == large:
        sys.exit('--sizes: two different batch sizes are needed')
    with tempfile.TemporaryDirectory(prefix='lie-regulator-cachegrind-') as cache_dir:
        count(small, args.slp, cache_dir)     # compiles for valgrind's CPU model: not counted
        totals = {n: count(n, args.slp, cache_dir) for n in (small, large)}
    per_step = (totals[large] - totals[small]) / ((large - small) * STEPS)
    result = {'slp_vectorize': args.slp, 'steps': STEPS, 'totals': totals,
              'instructions_per_trajectory_step': per_step}
    name = 'instructions_slp.json' if args.slp else 'instructions.json'
    (harness.RESULTS_DIR / name).write_text(json.dumps(result, indent=2) + '\n')
    print(f'{per_step:.0f} instructions per trajectory-step '
          f'(SLP {"on" if args.slp else "off"}; totals {totals})')


if __name__ == '__main__':
    main()
