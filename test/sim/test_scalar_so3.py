"""
The per-sample SO(3) steps (compiled, float) equal the numpy reference integrators.

The plant and exosystem nodes and the sampled simulator advance one vehicle per call
through :class:`SampledPlant` / :class:`ReferenceGenerator`; their SO(3) fast paths (the C
module ``_scalar_so3_native`` and the float fallback of ``scalar_so3``) must give what the
batched numpy kernels (:func:`step_rigid_body`, :func:`step_kinematic`, the generic Magnus
path) give, to round-off.
"""

import os
from pathlib import Path
import subprocess
import sys

from hypothesis import given, settings
from hypothesis import strategies as st
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from lie_regulator_ros import lie
from lie_regulator_ros.config import load_scenario, scenario_with
from lie_regulator_ros.sim import scalar_so3
from lie_regulator_ros.sim.components import PlantState, ReferenceGenerator, SampledPlant
from lie_regulator_ros.sim.plants import step_kinematic, step_rigid_body

CONFIG = Path(__file__).resolve().parents[2] / 'config'
SCENARIO = load_scenario(CONFIG / 'paper_so3_backstepping.yaml')
KINEMATIC = load_scenario(CONFIG / 'paper_so3_kinematic.yaml')
vec = st.lists(st.floats(-5.0, 5.0), min_size=3, max_size=3).map(np.array)
seeds = st.integers(0, 2**31 - 1)


@pytest.fixture(params=['native', 'python'])
def backend(request, monkeypatch):
    """Run a test on the compiled module and on the float fallback."""
    if request.param == 'python':
        monkeypatch.setattr(scalar_so3, 'NATIVE', None)
    elif scalar_so3.NATIVE is None:
        pytest.skip('the compiled _scalar_so3_native module is not built')
    return request.param


def test_native_module_is_built_in_ci():
    """CI builds the package with a compiler: the compiled path must be the one tested."""
    if os.environ.get('CI') and os.environ.get('LIE_REGULATOR_NATIVE', '1') != '0':
        assert scalar_so3.NATIVE is not None


@pytest.mark.parametrize('substeps', [1, 3])
def test_rigid_body_step_equals_numpy_reference(backend, substeps):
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


def test_kinematic_step_equals_numpy_reference(backend):
    plant = SampledPlant(KINEMATIC.plant, lie.SO3)
    rng = np.random.default_rng(1)
    for i in range(50):
        R = Rotation.random(random_state=i).as_matrix()
        v = rng.normal(size=3)
        out = plant.advance(PlantState(0.0, R, np.zeros(3)), v, 0.01)
        np.testing.assert_allclose(out.X, step_kinematic(R, v, 0.01, lie.SO3), atol=1e-14)
        np.testing.assert_array_equal(out.rate, v)


def test_rigid_body_bad_command_raises_named_error(backend):
    plant = SampledPlant(SCENARIO.plant, lie.SO3)
    state = plant.initial_state()
    with pytest.raises(ValueError, match='torque: contains NaN/Inf'):
        plant.advance(state, np.array([np.nan, 0.0, 0.0]), 0.01)
    with pytest.raises(ValueError, match='dt: must be a positive finite number'):
        plant.advance(state, np.zeros(3), 0.0)


@pytest.mark.parametrize('substeps', [1, 2])
def test_reference_step_equals_generic_magnus(backend, substeps):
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


@pytest.mark.skipif(scalar_so3.NATIVE is None, reason='compiled module not built')
def test_native_rejects_bad_arguments_with_named_errors():
    native = scalar_so3.NATIVE
    R, om = np.empty((3, 3)), np.empty(3)
    J = np.eye(3)
    with pytest.raises(ValueError, match='omega: expected 3 floats, got 2'):
        native.rigid_body_step(np.eye(3), [0.0, 1.0], [0.0] * 3, 0.01, J, J, 1, R, om)
    with pytest.raises(TypeError, match='torque: item 1 is not a number'):
        native.rigid_body_step(np.eye(3), [0.0] * 3, [0.0, 'x', 0.0], 0.01, J, J, 1, R, om)
    with pytest.raises(ValueError, match='need dt > 0'):
        native.rigid_body_step(np.eye(3), [0.0] * 3, [0.0] * 3, -1.0, J, J, 1, R, om)
    with pytest.raises(ValueError, match='R_out: expected a float64 array of 9 items'):
        native.rigid_body_step(np.eye(3), [0.0] * 3, [0.0] * 3, 0.01, J, J, 1, om, om)
    with pytest.raises(TypeError, match='reference_step: expected 7 arguments'):
        native.reference_step(np.eye(3))


def test_environment_switch_disables_native():
    code = ('from lie_regulator_ros.sim import scalar_so3; '
            'print(scalar_so3.NATIVE is None)')
    env = dict(os.environ, LIE_REGULATOR_NATIVE='0')
    out = subprocess.run([sys.executable, '-c', code], env=env, capture_output=True,
                         text=True, check=True)
    assert out.stdout.strip().splitlines()[-1] == 'True'
