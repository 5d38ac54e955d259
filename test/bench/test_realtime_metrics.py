"""
The real-time benchmark's counters (bench/bench_ros_realtime.py) count what they claim.

Missed periods from tick stamps on a jittered grid with known gaps, the cyclictest
histogram summary on a hand-written output, and (when rt-tests is installed) a short real
cyclictest run.
"""

import shutil

import numpy as np
import pytest

from . import bench_module


def test_grid_missed_counts_the_removed_periods():
    realtime = bench_module('bench_ros_realtime')
    rng = np.random.default_rng(3)
    dt_ns = 1_000_000
    phase = 123_456_789
    periods = np.arange(5000)
    removed = rng.choice(np.arange(1, 4999), size=37, replace=False)
    kept = np.setdiff1d(periods, removed)
    # Latency after the grid point: mostly small, some up to 0.9 of a period.
    latency = rng.exponential(40_000, kept.size).clip(0, 900_000).astype(np.int64)
    stamps = phase + kept * dt_ns + latency
    missed, gap = realtime._grid_missed(list(stamps), 1e-3)
    assert missed == removed.size
    assert gap == pytest.approx(np.diff(stamps).max() / 1e9)


CYCLICTEST_OUTPUT = """\
# /dev/cpu_dma_latency set to 0us
000000 000000 000000
000010 000900 000950
000499 000080 000040
000500 000010 000005
000999 000005 000002
001000 000003 000001
004000 000002 000000
# Total: 000001000 000000998
# Min Latencies: 00010 00010
# Avg Latencies: 00020 00021
# Max Latencies: 04000 21000
# Histogram Overflows: 00000 00002
"""


def test_parse_cyclictest_counts_late_wakeups():
    realtime = bench_module('bench_ros_realtime')
    out = realtime.parse_cyclictest(CYCLICTEST_OUTPUT, 1000)
    assert out['max_us'] == [4000, 21000]
    assert out['wakeups'] == [1000, 1000]
    assert out['missed_periods'] == [5, 3]            # >= 1000 us, overflows included
    assert out['late_half_period'] == [20, 10]        # >= 500 us


def test_parse_cyclictest_rejects_other_output():
    realtime = bench_module('bench_ros_realtime')
    with pytest.raises(ValueError, match='cyclictest output not understood'):
        realtime.parse_cyclictest('cyclictest: unknown option\n', 1000)


def test_steal_fraction_of_cpu_ticks():
    realtime = bench_module('bench_ros_realtime')
    steal, total = realtime.cpu_ticks()
    assert 0 <= steal <= total
    assert realtime.steal_fraction((10, 1000), (15, 1100)) == pytest.approx(0.05)


@pytest.mark.skipif(shutil.which('cyclictest') is None, reason='rt-tests not installed')
def test_machine_floor_runs_cyclictest():
    realtime = bench_module('bench_ros_realtime')
    out = realtime.machine_floor(0.2)
    if not out['available']:             # e.g. no permission for SCHED_FIFO
        pytest.skip(out['reason'])
    # The threads stop together when the first has its 200 loops.
    assert len(out['wakeups']) == len(out['max_us']) >= 1
    assert max(out['wakeups']) == 200 and min(out['wakeups']) >= 150
    assert all(0 <= m <= w for m, w in zip(out['missed_periods'], out['wakeups']))
    assert 0 <= out['steal_fraction'] < 1
