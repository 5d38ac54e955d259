"""The recorder benchmark's one-session probe (bench/bench_ros_lockstep.py) pairs as claimed."""

from . import bench_module


class _Future:
    def __init__(self) -> None:
        self.result = None

    def set_result(self, value) -> None:
        self.result = value


def test_windows_alternate_abba_and_pair_one_of_each(monkeypatch):
    lockstep = bench_module('bench_ros_lockstep')
    clock = {'t': 0.0, 'cpu': 0.0}
    monkeypatch.setattr(lockstep.time, 'perf_counter', lambda: clock['t'])
    monkeypatch.setattr(lockstep.time, 'process_time', lambda: clock['cpu'])
    states = []
    future = _Future()
    probe = lockstep.AlternatingProbe(0.5, 1.0, 8, states.append, future)
    k = 0
    recording = None
    while not probe.done:
        # 8 steps per second (exact in binary); a step costs 2 ms of CPU recording, 1 paused.
        clock['t'] += 0.125
        clock['cpu'] += 0.002 if recording else 0.001
        probe(k)
        recording = states[-1] if states else None
        k += 1
        assert k < 1000
    assert states == [True, False, False, True, True, False, False, True]
    assert future.result is True
    assert [w['recording'] for w in probe.results] == states
    assert all(w['steps'] == 8 for w in probe.results)
    ratios = probe.pair_ratios()
    assert len(ratios) == 4
    assert all(abs(r - 0.5) < 1e-9 for r in ratios)       # paused / recording CPU per step
