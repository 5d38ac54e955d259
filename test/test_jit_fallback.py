"""
The kernels' pure-Python fallback stays correct: the jit_fallback tests with the JIT off.

``NUMBA_DISABLE_JIT=1`` makes every numba kernel of the package plain Python (the same
source); the tests marked ``jit_fallback`` (the kernels against the numpy reference) run
again in a child pytest with it set, and must all pass.
"""

import os
from pathlib import Path
import subprocess
import sys

ROOT = Path(__file__).resolve().parents[1]


def test_kernel_tests_pass_with_the_jit_disabled():
    """Run `pytest -m jit_fallback` with NUMBA_DISABLE_JIT=1; every selected test passes."""
    env = dict(os.environ, NUMBA_DISABLE_JIT='1')
    out = subprocess.run(
        [sys.executable, '-m', 'pytest', '-q', '-m', 'jit_fallback', '-p', 'no:cacheprovider',
         'test/lie', 'test/control', 'test/sim'],
        cwd=ROOT, env=env, capture_output=True, text=True, timeout=900)
    tail = out.stdout[-3000:] + out.stderr[-2000:]
    assert out.returncode == 0, tail
    last = out.stdout.strip().splitlines()[-1]
    assert ' passed' in last and 'failed' not in last and 'error' not in last, tail
