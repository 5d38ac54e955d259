"""The compiled SO(3) step equals the Python kernel and the numpy reference path."""

import copy
import dataclasses
import itertools
import json
import math
import os
import pickle
import subprocess
import sys
import tracemalloc
from typing import Optional

from hypothesis import given, settings
from hypothesis import strategies as st
import numpy as np
import pytest

from lie_regulator_ros.control import so3_kernel
from lie_regulator_ros.control.exosystem import harmonic_exosystem, paper_harmonics
from lie_regulator_ros.control.measurements import MeasurementModel
from lie_regulator_ros.control.regulator import (RegulatorConfig, RegulatorState,
                                                 SampledRegulator, StepInfo)
from lie_regulator_ros.control.theorem1 import Gains

from .closed_loop_fd import random_rotation

EXO = harmonic_exosystem(paper_harmonics(), 3, include_constant=True)
J = np.array([[2.0, 0.1, 0.0], [0.1, 1.5, 0.2], [0.0, 0.2, 1.0]])
TOL = 1e-12
SETTINGS = settings(max_examples=8, deadline=None)

needs_native = pytest.mark.skipif(
    so3_kernel.native_module is None,
    reason=f'native SO(3) kernel unavailable: {so3_kernel.NATIVE_UNAVAILABLE}')

MODES = [('backstepping', 'corrected'), ('backstepping', 'printed'),
         ('kinematic', 'corrected')]
# None; tight (saturates nearly always); mixed with an unbounded axis (saturates sometimes)
LIMITS = [None, [0.3, 0.3, 0.3], [2.0, np.inf, 1.0]]


def make_config(mode: str = 'backstepping', law: str = 'corrected',
                propagation: Optional[str] = 'coning', limit=None, anti_windup: bool = True,
                prediction: str = 'linear', seed: int = 0) -> RegulatorConfig:
    """Build a regulator configuration with three weighted directions and a full J."""
    rng = np.random.default_rng(seed)
    meas = MeasurementModel(np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.6, 0.0, 0.8]]),
                            X_r=random_rotation(rng), weights=np.array([1.0, 0.5, 0.8]))
    return RegulatorConfig(mode=mode, gains=Gains(2.0, 0.4, 2.0), internal_model=EXO,
                           measurements=meas, law=law, inertia=J,
                           attitude_propagation=propagation, command_limit=limit,
                           anti_windup=anti_windup, command_prediction=prediction)


def random_inputs(rng: np.random.Generator, n: int, bad: frozenset = frozenset()) -> list:
    """Return n (y (3, 3), rate (3,), dt) inputs; steps in `bad` get a NaN or Inf entry."""
    out = []
    for k in range(n):
        y = np.stack([random_rotation(rng)[:, 0] for _ in range(3)])
        rate = rng.normal(size=3)
        if k in bad:
            target = y if rng.random() < 0.5 else rate
            target.flat[rng.integers(target.size)] = rng.choice([np.nan, np.inf, -np.inf])
        out.append((y, rate, 0.01 if k % 3 else 0.013))
    return out


def assert_same_step(a: tuple, b: tuple) -> None:
    """Check two (command, state, info) results agree to TOL (NaN equal to NaN)."""
    (ua, sa, ia), (ub, sb, ib) = a, b
    np.testing.assert_allclose(ua, ub, atol=TOL, rtol=TOL)
    np.testing.assert_allclose(sa.delta, sb.delta, atol=TOL, rtol=TOL)
    np.testing.assert_allclose(sa.attitude, sb.attitude, atol=TOL, rtol=TOL)
    assert sa.steps == sb.steps
    for name in ('last_rate', 'last_command'):
        va, vb = getattr(sa, name), getattr(sb, name)
        assert (va is None) == (vb is None), name
        if va is not None:
            np.testing.assert_allclose(va, vb, atol=TOL, rtol=TOL)
    assert ia.saturated == ib.saturated and ia.held == ib.held
    assert (math.isnan(ia.cost) and math.isnan(ib.cost)) or ia.cost == pytest.approx(
        ib.cost, rel=TOL, abs=TOL)
    for name in ('rate_error', 'omega_c'):
        va, vb = getattr(ia, name), getattr(ib, name)
        assert (va is None) == (vb is None), name
        if va is not None:
            np.testing.assert_allclose(va, vb, atol=TOL, rtol=TOL)


def run_three(cfg: RegulatorConfig, seed: int, n: int, bad: frozenset = frozenset()) -> int:
    """Step native, Python-kernel and numpy regulators side by side; return native steps."""
    native = SampledRegulator(cfg)
    python = SampledRegulator(cfg, native=False)
    numpy_ref = SampledRegulator(cfg, fast=False)
    assert (native.backend, python.backend, numpy_ref.backend) == ('native', 'python', 'numpy')
    rng = np.random.default_rng(seed)
    s0 = native.initial_state(attitude=random_rotation(rng),
                              delta=rng.normal(size=EXO.state_dim))
    sn = sp = sr = s0
    taken = 0
    for y, rate, dt in random_inputs(rng, n, bad):
        direct = native._native_step(sn, y, rate, dt)
        # The compiled step covers every finite step; only non-finite ones may go to Python
        # (the kinematic law ignores the rate: a NaN rate on a first step is a normal step).
        finite = all(np.all(np.isfinite(v)) for v in (y, rate, sn.attitude)
                     if v is not None) and (sn.last_rate is None
                                            or np.all(np.isfinite(sn.last_rate)))
        assert direct is not None or not finite
        taken += direct is not None
        rn = native.step(sn, y, rate, dt)
        rp = python.step(sp, y, rate, dt)
        rr = numpy_ref.step(sr, y, rate, dt)
        if direct is not None:
            assert_same_step(direct, rn)
        assert_same_step(rn, rp)
        assert_same_step(rn, rr)
        sn, sp, sr = rn[1], rp[1], rr[1]
    return taken


@needs_native
@pytest.mark.parametrize('mode, law', MODES)
@pytest.mark.parametrize('propagation', ['coning', 'zoh'])
@pytest.mark.parametrize('prediction', ['linear', 'none'])
@SETTINGS
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(1, 25))
def test_native_matches_python_and_numpy(mode, law, propagation, prediction, seed, n):
    cfg = make_config(mode, law, propagation, prediction=prediction, seed=seed)
    assert run_three(cfg, seed, n) == n


@needs_native
@pytest.mark.parametrize('limit', LIMITS[1:], ids=['tight', 'mixed'])
@pytest.mark.parametrize('anti_windup', [True, False])
@pytest.mark.parametrize('mode, law', [MODES[0], MODES[2]])
@pytest.mark.parametrize('prediction', ['linear', 'none'])
@SETTINGS
@given(seed=st.integers(0, 2**32 - 1))
def test_native_saturation_and_anti_windup(limit, anti_windup, mode, law, prediction, seed):
    cfg = make_config(mode, law, limit=limit, anti_windup=anti_windup,
                      prediction=prediction, seed=seed)
    assert run_three(cfg, seed, 20) == 20


@needs_native
def test_saturation_cases_occur():
    """The limits above make both saturated and unsaturated native steps."""
    reg = SampledRegulator(make_config(limit=LIMITS[2]))
    rng = np.random.default_rng(3)
    state = reg.initial_state()
    seen = set()
    for y, rate, dt in random_inputs(rng, 60):
        _u, state, info = reg._native_step(state, y, rate, dt)
        seen.add(info.saturated)
    assert seen == {True, False}


@needs_native
# the numpy reference path warns on the NaN it propagates before it holds
@pytest.mark.filterwarnings('ignore:invalid value encountered:RuntimeWarning')
@pytest.mark.parametrize('mode, law', MODES)
@SETTINGS
@given(seed=st.integers(0, 2**32 - 1),
       bad=st.frozensets(st.integers(0, 19), min_size=1, max_size=6))
def test_native_nonfinite_inputs_hold(mode, law, seed, bad):
    # Default propagation of the mode (coning / zoh).  Every bad step holds and the next
    # one is native again, except after a bad rate on the kinematic first step: the
    # kinematic law does not use the rate, so that step is a normal (native) one that
    # stores the NaN as last rate, and a later hold that falls back to it leaves a NaN
    # attitude (all three paths alike; in the node the input gate rejects NaN first).
    cfg = make_config(mode, law, propagation=None, limit=LIMITS[2], seed=seed)
    taken, expected = run_three(cfg, seed, 20, bad), 20 - len(bad)
    if mode == 'kinematic' and 0 in bad:
        assert taken <= expected + 1
    else:
        assert taken == expected


@needs_native
def test_native_first_step_and_state_fields():
    """First step (no last rate) and the returned dataclasses are the usual ones."""
    reg = SampledRegulator(make_config())
    python = SampledRegulator(make_config(), native=False)
    state = reg.initial_state()
    y, rate, dt = random_inputs(np.random.default_rng(1), 1)[0]
    direct = reg._native_step(state, y, rate, dt)
    assert direct is not None
    assert_same_step(direct, python.step(state, y, rate, dt))
    u, nxt, info = direct
    assert type(nxt) is RegulatorState and type(info) is StepInfo
    np.testing.assert_array_equal(nxt.attitude, state.attitude)   # no rate before: no motion
    for f in dataclasses.fields(nxt):
        value = getattr(nxt, f.name)
        if f.name == 'steps':
            assert value == 1
        else:
            assert isinstance(value, np.ndarray) and value.dtype == np.float64
    assert nxt.attitude.shape == (3, 3) and nxt.delta.shape == (EXO.state_dim,)
    assert isinstance(info.cost, float) and info.held is False
    with pytest.raises(dataclasses.FrozenInstanceError):
        nxt.steps = 5
    # fresh arrays: writing the command does not touch the state
    u[:] = 0.0
    assert not np.all(nxt.last_command == 0.0)
    assert dataclasses.replace(nxt, steps=7).steps == 7 and 'RegulatorState(' in repr(nxt)


@needs_native
def test_native_leaves_other_inputs_to_python():
    """Lists, float32 and int dt: the compiled step declines and the Python kernel runs."""
    reg = SampledRegulator(make_config())
    ref = SampledRegulator(make_config(), fast=False)
    rng = np.random.default_rng(2)
    state = reg.initial_state()
    for y, rate, dt in random_inputs(rng, 3):
        for args in ((y.tolist(), rate, dt), (y, rate.tolist(), dt),
                     (y.astype(np.float32), rate, dt), (y, rate, 1)):
            assert reg._native_step(state, *args) is None
            # the numpy reference path takes float64 arrays only
            as_arrays = (np.asarray(args[0], dtype=float), np.asarray(args[1], dtype=float),
                         float(args[2]))
            assert_same_step(reg.step(state, *args), ref.step(state, *as_arrays))
        # strided (non-contiguous) arrays are read by the compiled step
        yt = np.asfortranarray(y)
        rate_s = np.repeat(rate, 2)[::2]
        direct = reg._native_step(state, yt, rate_s, dt)
        assert direct is not None
        assert_same_step(direct, ref.step(state, y, rate, dt))
        state = direct[1]


@needs_native
def test_native_step_does_not_leak():
    reg = SampledRegulator(make_config(limit=LIMITS[2]))
    inputs = random_inputs(np.random.default_rng(4), 50, bad=frozenset({7, 30}))
    state = reg.initial_state()

    def run(k: int) -> None:
        nonlocal state
        for y, rate, dt in itertools.islice(itertools.cycle(inputs), k):
            _u, state, _info = reg.step(state, y, rate, dt)

    run(500)
    tracemalloc.start()
    try:
        before = tracemalloc.get_traced_memory()[0]
        run(20_000)
        grown = tracemalloc.get_traced_memory()[0] - before
    finally:
        tracemalloc.stop()
    # a leaked array per step would be > 1 MB here
    assert grown < 100_000, grown


@needs_native
def test_regulator_pickles_and_copies_with_its_backend():
    """A SampledRegulator holding the compiled kernel still pickles (rebuilt on load)."""
    reg = SampledRegulator(make_config(limit=LIMITS[2]))
    for clone in (pickle.loads(pickle.dumps(reg)), copy.deepcopy(reg), copy.copy(reg)):
        assert clone.backend == 'native'
        assert_same_step(clone.step(clone.initial_state(), *random_inputs(
            np.random.default_rng(6), 1)[0]), reg.step(reg.initial_state(), *random_inputs(
                np.random.default_rng(6), 1)[0]))
    python = pickle.loads(pickle.dumps(SampledRegulator(make_config(), native=False)))
    assert python.backend == 'python'


def _trajectory(reg: SampledRegulator) -> list:
    """Return the commands and deltas of a fixed 40-step run with holds, as lists."""
    inputs = random_inputs(np.random.default_rng(5), 40, bad=frozenset({3, 17}))
    state = reg.initial_state()
    rows = []
    for y, rate, dt in inputs:
        u, state, info = reg.step(state, y, rate, dt)
        rows.append([u.tolist(), state.delta.tolist(), state.attitude.ravel().tolist(),
                     info.held])
    return rows


@needs_native
def test_env_var_forces_python_kernel_with_same_results(tmp_path):
    """LIE_REGULATOR_NATIVE=0 gives the Python kernel, and the same trajectory."""
    script = (
        'import json, sys\n'
        'from lie_regulator_ros.control import so3_kernel\n'
        'from lie_regulator_ros.control.regulator import SampledRegulator\n'
        'from control.test_so3_native import make_config, _trajectory\n'
        'reg = SampledRegulator(make_config(limit=[2.0, 3.0, 1.0]))\n'
        'json.dump({"backend": so3_kernel.BACKEND, "reg": reg.backend,\n'
        '           "why": so3_kernel.NATIVE_UNAVAILABLE, "rows": _trajectory(reg)},\n'
        '          sys.stdout)\n')
    env = dict(os.environ, LIE_REGULATOR_NATIVE='0')
    # test/ on the path: this module imports as control.test_so3_native (as under pytest)
    tests = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    env['PYTHONPATH'] = os.pathsep.join(
        [os.path.dirname(tests), tests] + [p for p in [env.get('PYTHONPATH')] if p])
    proc = subprocess.run([sys.executable, '-c', script], env=env, cwd=tmp_path,
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    got = json.loads(proc.stdout)
    assert (got['backend'], got['reg']) == ('python', 'python')
    assert 'LIE_REGULATOR_NATIVE' in got['why']
    native = SampledRegulator(make_config(limit=[2.0, 3.0, 1.0]))
    assert native.backend == 'native'
    want = _trajectory(native)
    assert [r[3] for r in got['rows']] == [r[3] for r in want]
    for a, b in zip(got['rows'], want):
        for va, vb in zip(a[:3], b[:3]):
            np.testing.assert_allclose(va, vb, atol=TOL, rtol=TOL)


def test_native_module_built_in_ci():
    """The extension must be built where CI is set (this repository's CI builds it)."""
    try:
        from lie_regulator_ros.control import _so3_native
    except ImportError as exc:
        if os.environ.get('CI'):
            pytest.fail(f'CI is set but the native SO(3) kernel is not built: {exc}')
        pytest.skip(f'native SO(3) kernel not built: {exc}')
    assert hasattr(_so3_native, 'Kernel')
    if os.environ.get(so3_kernel.NATIVE_ENV, '').strip() != '0':
        assert so3_kernel.BACKEND == 'native'
