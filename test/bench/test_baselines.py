"""
The benchmark baselines compute the same thing as the package (so the comparison is fair).

* bench/baseline_transcription.py (the printed equations, one numpy call per symbol) equals
  ``control.so3.backstepping_law`` for law='printed' and, with the corrected coefficients,
  for law='corrected'; its Theorem 1 transcription equals ``theorem1_law`` on SO(3);
* bench/baseline_ivp.py (the closed loop for solve_ivp) integrates to the package's
  continuous simulation;
* bench/bench_monte_carlo.py: the batched run and the loop of single runs agree;
* bench/run_all.py: every registered benchmark exists and the table renders.
"""

from pathlib import Path

import numpy as np
import pytest

from lie_regulator_ros.config import load_scenario
from lie_regulator_ros.control import so3 as so3_laws
from lie_regulator_ros.control.exosystem import harmonic_exosystem, Harmonic
from lie_regulator_ros.control.measurements import MeasurementModel, so3_body_measurements
from lie_regulator_ros.control.theorem1 import Gains, theorem1_law
from lie_regulator_ros.lie import so3 as so3_group
from lie_regulator_ros.sim.closed_loop import simulate

from . import bench_module

REPO = Path(__file__).resolve().parents[2]
SCENARIO = REPO / 'config' / 'paper_so3_backstepping.yaml'
TOL = 1e-12


bt = bench_module('baseline_transcription')
harness = bench_module('harness')


@pytest.fixture(scope='module')
def scenario():
    return load_scenario(SCENARIO)


def _random_cases(seed: int, count: int = 40):
    """Yield random laws and states: paper model and random directions, X_r, J, gains."""
    rng = np.random.default_rng(seed)
    sc = load_scenario(SCENARIO)
    for k in range(count):
        if k % 2 == 0:
            reg = sc.regulator
            gains, exo, meas, J = reg.gains, reg.internal_model, reg.measurements, reg.inertia
        else:
            nu = int(rng.integers(2, 5))
            dirs = rng.normal(size=(nu, 3))
            dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
            meas = MeasurementModel(dirs, X_r=harness.random_rotations(rng, 1)[0])
            A = rng.normal(size=(3, 3))
            J = A @ A.T + np.eye(3)
            gains = Gains(*rng.uniform(0.2, 3.0, 3))
            exo = harmonic_exosystem(
                [Harmonic(f, rng.normal(size=3)) for f in rng.uniform(0.5, 8.0, 2)], 3,
                include_constant=bool(k % 4 == 1))
        R, R_d = harness.random_rotations(rng, 2)
        y = so3_body_measurements(R, R_d, meas.y_ring)
        omega = rng.normal(size=3)
        delta = rng.normal(size=exo.state_dim)
        yield R, omega, y, delta, J, gains, exo, meas


def _close(a: np.ndarray, b: np.ndarray) -> float:
    """Largest difference relative to max(1, |b|)."""
    return float(np.max(np.abs(np.asarray(a) - b)) / max(1.0, float(np.max(np.abs(b)))))


@pytest.mark.parametrize('law, coefficients', [('printed', bt.PRINTED),
                                               ('corrected', bt.CORRECTED)])
def test_backstepping_transcription_equals_package(law, coefficients):
    for R, omega, y, delta, J, g, exo, meas in _random_cases(1):
        ref = so3_laws.backstepping_law(R, omega, y, delta, J, g, exo, meas, law=law)
        gamma, _beta, delta_dot = bt.backstepping_transcription(
            R, omega, y, delta, J, g.k_p, g.k_i, g.k_d, exo.S, exo.C, meas.y_ref, coefficients)
        assert _close(gamma, ref.torque) < TOL
        assert _close(delta_dot, ref.delta_dot) < TOL


def test_transcription_coefficients_are_the_package_ones():
    assert bt.PRINTED == so3_laws.LAW_COEFFICIENTS['printed']
    assert bt.CORRECTED == so3_laws.LAW_COEFFICIENTS['corrected']


def test_printed_and_corrected_transcriptions_differ():
    R, omega, y, delta, J, g, exo, meas = next(_random_cases(2))
    args = (R, omega, y, delta, J, g.k_p, g.k_i, g.k_d, exo.S, exo.C, meas.y_ref)
    printed = bt.backstepping_transcription(*args, bt.PRINTED)
    corrected = bt.backstepping_transcription(*args, bt.CORRECTED)
    assert np.max(np.abs(printed[0] - corrected[0])) > 1e-3


def test_theorem1_transcription_equals_package():
    for R, _omega, y, delta, _J, g, exo, meas in _random_cases(3):
        u, delta_dot = theorem1_law(so3_group.GROUP, R, y, delta, g, exo, meas)
        u_t, delta_dot_t = bt.theorem1_transcription(R, y, delta, g.k_p, g.k_i, exo.S, exo.C,
                                                     meas.y_ref)
        assert _close(u_t, u) < TOL
        assert _close(delta_dot_t, delta_dot) < TOL


def test_ivp_closed_loop_matches_package_simulation(scenario):
    bi = bench_module('baseline_ivp')
    final_ivp, _sol = bi.solve(scenario, 1.0)
    traj = simulate(scenario, duration=1.0, dt=0.0025, mode='continuous')
    final = {k: traj.states[k][-1] for k in ('X', 'X_d', 'rate', 'delta')}
    errors = bi.final_state_errors(final, final_ivp)
    assert max(errors.values()) < 1e-7, errors
    np.testing.assert_allclose(final_ivp['w'], scenario.exosystem.state_at(1.0), atol=1e-8)


def test_ivp_rhs_rejects_a_kinematic_scenario():
    bi = bench_module('baseline_ivp')
    with pytest.raises(ValueError, match='rigid_body'):
        bi.closed_loop_rhs(load_scenario(REPO / 'config' / 'paper_so3_kinematic.yaml'))


def test_monte_carlo_batched_equals_loop(scenario):
    mc = bench_module('bench_monte_carlo')
    poses = mc.initial_poses(3)
    _wall, loop = mc.loop_baseline(scenario, poses, 0.05, 0.01, full_state=True)
    _wall, loop_false = mc.loop_baseline(scenario, poses, 0.05, 0.01, full_state=False)
    batched = mc.child(3, 0.05, 0.01, check=3)
    assert len(loop) == 3 and set(loop[0]) == set(mc.METRICS)
    assert mc._max_diff(batched['final_metrics'], loop) < 1e-12
    assert mc._max_diff(loop_false, loop) < 1e-12
    assert batched['maxrss_peak_kib'] >= batched['maxrss_before_kib'] > 0


def test_registry_and_table():
    run_all = bench_module('run_all')
    for bench in run_all.BENCHMARKS:
        module = bench_module(f'bench_{bench.name}')
        assert callable(module.run) and callable(module.main)
        assert module.NAME == bench.name
    rows = [harness.row('m1', '1 us', '5 us', 5.0, '>= 5x', True),
            harness.row('m2', '2 s', ratio=None)]
    res = {'name': 'fake', 'quick': True, 'rows': rows, 'notes': ['a note'],
           'profile': {}, 'wall_s': 1.0}
    text = run_all.render([res], quick=True, total_s=1.0)
    assert '| metric | package | baseline | ratio | target | met? |' in text
    assert '| m1 | 1 us | 5 us | 5.0x | >= 5x | yes |' in text
    assert '| m2 | 2 s | - | - | - | - |' in text
    assert 'Targets met: 1 of 1' in text and 'fake: a note' in text
