"""
The per-sample SO(3) steps of sim.kernels equal the numpy reference integrators.

The plant and exosystem nodes and the sampled simulator advance one vehicle per call
through :class:`SampledPlant` / :class:`ReferenceGenerator`; their SO(3) path (the compiled
kernels of ``sim.kernels``, plain Python with ``NUMBA_DISABLE_JIT=1``) must give what the
batched numpy kernels (:func:`step_rigid_body`, :func:`step_kinematic`, the generic Magnus
path) give, to round-off.
"""

from pathlib import Path

from hypothesis import given, settings
from hypothesis import strategies as st
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from lie_regulator_ros import lie
from lie_regulator_ros.config import load_scenario, scenario_with
from lie_regulator_ros.sim.components import PlantState, ReferenceGenerator, SampledPlant
from lie_regulator_ros.sim.plants import step_kinematic, step_rigid_body

CONFIG = Path(__file__).resolve().parents[2] / 'config'
SCENARIO = load_scenario(CONFIG / 'paper_so3_backstepping.yaml')
KINEMATIC = load_scenario(CONFIG / 'paper_so3_kinematic.yaml')
vec = st.lists(st.floats(-5.0, 5.0), min_size=3, max_size=3).map(np.array)
seeds = st.integers(0, 2**31 - 1)
pytestmark = pytest.mark.jit_fallback


@pytest.mark.parametrize('substeps', [1, 3])
def test_rigid_body_step_equals_numpy_reference(substeps):
    plant_cfg = scenario_with(SCENARIO, 'plant', integrator_substeps=substeps).plant
    plant = SampledPlant(plant_cfg, lie.SO3)

    @settings(max_examples=60, deadline=None)
    @given(seeds, vec, vec, st.floats(1e-4, 0.05))
    def check(seed, omega, torque, dt):
        R = Rotation.random(random_state=seed).as_matrix()
        out = plant.advance(PlantState(0.0, R, omega), torque, dt)
        R_ref, om_ref = step_rigid_body(R, omega, torque, dt, plant.body, substeps=substeps)
        np.testing.assert_allclose(out.X, R_ref, rtol=0, atol=1e-13)
        np.testing.assert_allclose(out.rate, om_ref, rtol=0, atol=1e-12)
        assert out.t == dt

    check()


def test_kinematic_step_equals_numpy_reference():
    plant = SampledPlant(KINEMATIC.plant, lie.SO3)
    rng = np.random.default_rng(1)
    for i in range(50):
        R = Rotation.random(random_state=i).as_matrix()
        v = rng.normal(size=3)
        out = plant.advance(PlantState(0.0, R, np.zeros(3)), v, 0.01)
        np.testing.assert_allclose(out.X, step_kinematic(R, v, 0.01, lie.SO3), atol=1e-14)
        np.testing.assert_array_equal(out.rate, v)


def test_rigid_body_bad_command_raises_named_error():
    plant = SampledPlant(SCENARIO.plant, lie.SO3)
    state = plant.initial_state()
    with pytest.raises(ValueError, match='torque: contains NaN/Inf'):
        plant.advance(state, np.array([np.nan, 0.0, 0.0]), 0.01)
    with pytest.raises(ValueError, match='dt: must be a positive finite number'):
        plant.advance(state, np.zeros(3), 0.0)


@pytest.mark.parametrize('substeps', [1, 2])
def test_reference_step_equals_generic_magnus(substeps):
    y_ring = SCENARIO.regulator.measurements.y_ring
    fast = ReferenceGenerator(SCENARIO.exosystem, lie.SO3, y_ring, substeps=substeps)
    generic = ReferenceGenerator(SCENARIO.exosystem, lie.SO3, y_ring, substeps=substeps)
    object.__setattr__(generic, '_so3', False)      # the generic (any group) numpy path
    a = b = fast.initial_state(SCENARIO.exosystem_initial)
    for k in range(500):
        dt = 0.01 if k % 7 else 0.0137            # real-time callers vary dt
        a, b = fast.advance(a, dt), generic.advance(b, dt)
    np.testing.assert_allclose(a.X_d, b.X_d, atol=1e-12)
    np.testing.assert_allclose(a.w, b.w, atol=1e-12)
    np.testing.assert_allclose(a.X_d @ a.X_d.T, np.eye(3), atol=1e-13)
    assert a.t == pytest.approx(b.t)
