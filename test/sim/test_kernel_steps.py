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
from lie_regulator_ros.control import so3 as laws
from lie_regulator_ros.control.kernels import sparse_model
from lie_regulator_ros.control.measurements import so3_body_measurements
from lie_regulator_ros.control.regulator import (model_matrices, pack_params, pack_refs,
                                                 SampledRegulator)
from lie_regulator_ros.sim import kernels
from lie_regulator_ros.sim.closed_loop import simulate
from lie_regulator_ros.sim.components import PlantState, ReferenceGenerator, SampledPlant
from lie_regulator_ros.sim.integrators import so3_rkmk4_step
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


def _closed_loop_field(scenario, velocity):
    """Return the continuous closed loop on the numpy laws (the reference of sim.kernels)."""
    reg, plant = scenario.regulator, scenario.plant
    model, meas = reg.internal_model, reg.measurements
    J, J_inv = plant.inertia, np.linalg.inv(plant.inertia)

    def field(t, R, z):
        X, X_d = R[0], R[1]
        y = so3_body_measurements(X, X_d, meas.y_ring)
        om, delta = z[:3], z[3:]
        out = laws.backstepping_law(X, om, y, delta, reg.inertia, reg.gains, model, meas,
                                    law=reg.law)
        om_dot = J_inv @ (out.torque - np.cross(om, J @ om))
        return np.stack([om, X_d.T @ velocity(t)]), np.concatenate([om_dot, out.delta_dot])
    return field


@settings(max_examples=40, deadline=None)
@given(seeds, vec, st.floats(1e-3, 0.05), st.sampled_from(['corrected', 'printed']))
def test_rkmk4_step_equals_numpy_reference(seed, omega, h, law):
    """One compiled closed-loop RKMK4 step (kernels.rkmk4_step) = so3_rkmk4_step, to 1e-12."""
    scenario = scenario_with(SCENARIO, 'regulator', law=law, direction_weights=[1.0, 0.6])
    reg = scenario.regulator
    rng = np.random.default_rng(seed)
    X = Rotation.random(random_state=seed).as_matrix()
    X_d = Rotation.random(random_state=seed + 1).as_matrix()
    m = reg.internal_model.state_dim
    delta = rng.normal(size=m)
    u = rng.normal(size=(3, 3))                  # Omega_d at t, t + h/2, t + h

    def velocity(t):
        return u[0] if t == 0.0 else u[1] if t == 0.5 * h else u[2]

    R_ref, z_ref = so3_rkmk4_step(_closed_loop_field(scenario, velocity), 0.0,
                                  np.stack([X, X_d]), np.concatenate([omega, delta]), h)
    p, refs = pack_params(reg), pack_refs(reg.measurements)
    stacked, G = model_matrices(reg.internal_model, None)
    stages = np.empty((2, 4, 9))
    kernels.reference_stages(X_d.ravel(), u[None], h, stages)
    z = np.concatenate([X.ravel(), X_d.ravel(), omega, delta])
    J = np.ascontiguousarray(scenario.plant.inertia).ravel()
    J_inv = np.linalg.inv(scenario.plant.inertia).ravel()
    y_ring = np.ascontiguousarray(reg.measurements.y_ring)
    kernels.rkmk4_step(p, refs, sparse_model(stacked), G, y_ring, J, J_inv, True, stages[0],
                       stages[1, 0], z, h, np.empty((2, 3)),
                       np.empty((5, m)))
    np.testing.assert_allclose(z[0:9].reshape(3, 3), R_ref[0], rtol=0, atol=1e-12)
    np.testing.assert_allclose(z[9:18].reshape(3, 3), R_ref[1], rtol=0, atol=1e-12)
    np.testing.assert_allclose(z[18:], z_ref, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize('name', ['paper_so3_backstepping', 'paper_so3_kinematic'])
def test_sampled_loop_equals_the_step_by_step_numpy_loop(name):
    """sim.kernels.sampled_run = plant, reference and the numpy regulator step by step."""
    scenario = scenario_with(load_scenario(CONFIG / f'{name}.yaml'), 'plant',
                             direction_noise_std=0.01, rate_noise_std=0.002)
    dt, n = scenario.control_period, 60
    traj = simulate(scenario, duration=n * dt, mode='sampled')
    ref = ReferenceGenerator(scenario.exosystem, scenario.group, scenario.y_ring)
    plant = SampledPlant(scenario.plant, scenario.group)
    reg = SampledRegulator(scenario.regulator, fast=False)
    rng = np.random.default_rng(scenario.plant.noise_seed)
    rs, ps = ref.initial_state(scenario.exosystem_initial), plant.initial_state()
    gs = reg.initial_state(attitude=scenario.plant.initial_pose)
    for k in range(n + 1):
        y, rate = plant.measure(ps, ref.directions(rs), rng)
        command, gs, _ = reg.step(gs, y, rate, dt)
        np.testing.assert_allclose(traj.states['X'][k], ps.X, rtol=0, atol=1e-12)
        np.testing.assert_allclose(traj.states['command'][k], command, rtol=1e-12,
                                   atol=1e-12)
        np.testing.assert_allclose(traj.states['X_hat'][k], gs.attitude, rtol=0, atol=1e-12)
        if k < n:
            ps, rs = plant.advance(ps, command, dt), ref.advance(rs, dt)
