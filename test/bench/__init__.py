"""Tests that the benchmark baselines and counters (bench/) compute what they claim."""

import importlib
from pathlib import Path
import sys
from types import ModuleType

BENCH = Path(__file__).resolve().parents[2] / 'bench'


def bench_module(name: str) -> ModuleType:
    """Import bench/<name>.py (bench/ is a scripts directory, not a package)."""
    if str(BENCH) not in sys.path:
        sys.path.insert(0, str(BENCH))
    return importlib.import_module(name)
