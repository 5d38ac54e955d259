"""
Closed-loop simulation of a scenario: continuous or sampled-data, optionally batched.

* ``continuous``: the law is evaluated inside the RKMK4 stages with the true attitude (the
  paper's setting); batched over initial attitudes for Monte-Carlo campaigns.
* ``sampled``: the regulator runs at the control period with a zero-order hold, on its own
  gyro-propagated attitude, exactly as the ROS regulator node does (same step functions:
  :class:`~lie_regulator_ros.control.regulator.SampledRegulator`,
  :class:`.components.ReferenceGenerator`, :class:`.components.SampledPlant`).

Metrics (one value per recorded instant): attitude_error = tr(I - R_e) on SO(3)
(|log E_r| on other groups), rate_error = |Omega - Omega^c| (backstepping only),
internal_model_error = |w - delta| (full internal model only).
"""

from dataclasses import dataclass, field
import math
import time
from typing import Callable, Optional

import numpy as np

from ..config import Scenario
from ..control import kernels as reg_kernels
from ..control.regulator import model_matrices, pack_params, pack_refs, SampledRegulator
from ..control.theorem1 import theorem1_law
from ..lie import jit
from . import kernels
from . import se2_kernels
from .components import ReferenceGenerator, SampledPlant
from .sensors import SensorErrors
from .integrators import rkmk4_step

MODES = ('continuous', 'sampled')
#: Steps per compiled call of a whole-trajectory kernel: progress is reported, and the
#: per-chunk tables (reference velocity, noise) stay bounded, between chunks.
CHUNK_STEPS = 4096


@dataclass
class Trajectory:
    """
    Recorded run: times (T,) and arrays with a leading time axis (then batch axes).

    states: 'X' (T, ..., n, n), 'X_d' (T, n, n), 'rate' (T, ..., k), 'delta' (T, ..., m),
    'w' (T, m), 'command' (T, ..., k) (sampled only); metrics: 'attitude_error',
    'rate_error', 'internal_model_error' (T, ...) or None where not defined.
    """

    t: np.ndarray
    states: dict[str, np.ndarray]
    metrics: dict[str, Optional[np.ndarray]]
    mode: str
    dt: float
    wall_time_s: float = 0.0
    steps: int = 0
    extra: dict = field(default_factory=dict)
    compile_time_s: float = 0.0


class _ExactExosystemState:
    """w(t) = expm(S t) w0 in closed form from the eigen-decomposition of the skew S."""

    def __init__(self, S: np.ndarray, w0: np.ndarray) -> None:
        lam, V = np.linalg.eig(S)
        self._lam = lam
        self._V = V
        self._c = np.linalg.solve(V, w0.astype(complex))

    def __call__(self, t: float) -> np.ndarray:
        return (self._V @ (np.exp(self._lam * t) * self._c)).real

    def at(self, t: np.ndarray) -> np.ndarray:
        """Return w at each time of t, (...,) -> (..., m)."""
        t = np.asarray(t, dtype=float)
        e = np.exp(np.multiply.outer(t, self._lam)) * self._c
        return (e @ self._V.T).real

    def output(self, C: np.ndarray) -> Callable[[np.ndarray], np.ndarray]:
        """
        Return t (...,) -> C w(t) (..., k), evaluated from the distinct eigenvalues only.

        C w(t) = Re(sum_u exp(u t) A_u), A_u = sum_{j: lam_j = u} (C V)_j c_j: the harmonic
        exosystem repeats each frequency on every axis, so this evaluates a third of the
        exponentials of :meth:`at` and never forms the m-dimensional state.
        """
        unique, index = np.unique(np.round(self._lam, 12), return_inverse=True)
        A = np.zeros((unique.size, C.shape[0]), dtype=complex)
        np.add.at(A, index.ravel(), ((C @ self._V) * self._c).T)

        def at(t: np.ndarray) -> np.ndarray:
            return (np.exp(np.multiply.outer(np.asarray(t, dtype=float), unique)) @ A).real
        return at


def attitude_error(scenario: Scenario, X: np.ndarray, X_d: np.ndarray) -> np.ndarray:
    """Return tr(I - R_e), R_e = X^-1 X_d X_r^-1, on SO(3); |log(E_r)| on other groups."""
    X_r_inv = np.linalg.inv(scenario.regulator.measurements.X_r)
    E_r = np.linalg.solve(X, X_d) @ X_r_inv
    if scenario.group.name == 'SO3':
        return 3.0 - np.trace(E_r, axis1=-2, axis2=-1)
    return np.linalg.norm(scenario.group.log(E_r), axis=-1)


def _metric_norm(a: Optional[np.ndarray]) -> Optional[np.ndarray]:
    return None if a is None else np.linalg.norm(a, axis=-1)


def _has_internal_model(scenario: Scenario) -> bool:
    return (scenario.values['regulator']['internal_model'] == 'full'
            and scenario.regulator.internal_model.state_dim == scenario.exosystem.state_dim)


def simulate(scenario: Scenario, duration: Optional[float] = None, dt: Optional[float] = None,
             mode: Optional[str] = None, initial_poses: Optional[np.ndarray] = None,
             record_every: int = 1, full_state: bool = True,
             progress: Optional[Callable[[float], None]] = None,
             initial_rates: Optional[np.ndarray] = None,
             initial_deltas: Optional[np.ndarray] = None) -> Trajectory:
    """
    Run a scenario; duration/dt/mode default to the scenario's simulation section.

    initial_poses: optional (B, n, n) batch of initial plant attitudes (continuous mode).
    initial_rates (rigid body, (..., 3)) and initial_deltas (internal model, (..., m))
    override Omega(0) = plant.initial_rate and delta(0) = 0, broadcast over the batch
    (continuous mode only).  record_every: keep one sample in that many steps;
    full_state=False keeps only the metrics (computed at each recorded sample, so a large
    batch needs no memory for the states); progress(fraction) is called ~100x.
    """
    mode = mode or scenario.sim_mode
    if mode not in MODES:
        raise ValueError(f'mode: must be one of {MODES}, got {mode!r}')
    duration = scenario.duration if duration is None else float(duration)
    vehicle = vehicle_features(scenario)
    if vehicle and (mode == 'continuous' or scenario.group.name != 'SO3'):
        raise ValueError(f'{vehicle[0]}: the vehicle\'s sensors, estimator and disturbance '
                         f'run in mode sampled on SO3 only (mode {mode}, group '
                         f'{scenario.group.name})')
    if mode == 'sampled':
        for name, value in (('initial_poses', initial_poses), ('initial_rates', initial_rates),
                            ('initial_deltas', initial_deltas)):
            if value is not None:
                raise ValueError(f'{name}: only supported in mode continuous')
        return _simulate_sampled(scenario, duration, dt or scenario.control_period,
                                 record_every, progress)
    return _simulate_continuous(scenario, duration, dt or scenario.sim_dt, initial_poses,
                                record_every, full_state, progress, initial_rates,
                                initial_deltas)


def vehicle_features(scenario: Scenario) -> list[str]:
    """Return the parameters of a scenario that configure a vehicle's sensors or torque."""
    cfg, values = scenario.plant, scenario.values
    out = []
    if cfg.has_sensor_errors:
        out.append('plant.gyro_bias')
    if cfg.estimator:
        out.append('plant.estimator')
    if np.any(cfg.disturbance_torque != 0.0):
        out.append('plant.disturbance_torque')
    if values['regulator']['attitude_source'] == 'estimator':
        out.append('regulator.attitude_source')
    if scenario.regulator.disturbance_estimate:
        out.append('regulator.disturbance_estimate')
    return out


def _steps(duration: float, dt: float) -> int:
    if not (dt > 0.0 and math.isfinite(dt)):
        raise ValueError(f'dt: must be a finite step > 0 s, got {dt}')
    n = int(round(duration / dt))
    if n < 1:
        raise ValueError(f'duration: {duration} s is shorter than one step of {dt} s')
    return n


def _chunks(n: int, progress: Optional[Callable[[float], None]]):
    """Yield (k0, k1) chunks of at most CHUNK_STEPS steps covering 0 .. n; report k0 / n."""
    for k0 in range(0, n, CHUNK_STEPS):
        if progress is not None:
            progress(k0 / n)
        yield k0, min(n, k0 + CHUNK_STEPS)


def _simulate_sampled(scenario: Scenario, duration: float, dt: float, record_every: int,
                      progress: Optional[Callable[[float], None]]) -> Trajectory:
    n = _steps(duration, dt)
    ref = ReferenceGenerator(scenario.exosystem, scenario.group, scenario.y_ring)
    plant = SampledPlant(scenario.plant, scenario.group)
    reg = SampledRegulator(scenario.regulator)
    if reg.backend != 'numpy' and scenario.group.name == 'SO3':
        return _sampled_so3(scenario, n, dt, record_every, progress, ref, plant, reg)
    rng = np.random.default_rng(scenario.plant.noise_seed)
    rs = ref.initial_state(scenario.exosystem_initial)
    ps = plant.initial_state()
    gs = reg.initial_state(attitude=scenario.plant.initial_pose)
    rec: dict[str, list] = {k: [] for k in ('t', 'X', 'X_d', 'rate', 'delta', 'w', 'command',
                                            'omega_c', 'X_hat')}
    start = time.perf_counter()
    for k in range(n + 1):
        y, rate = plant.measure(ps, ref.directions(rs), rng)
        command, gs_next, info = reg.step(gs, y, rate, dt)
        if k % record_every == 0 or k == n:
            rec['t'].append(k * dt)
            rec['X'].append(ps.X)
            rec['X_d'].append(rs.X_d)
            rec['rate'].append(ps.rate)
            rec['delta'].append(gs.delta)
            rec['w'].append(rs.w)
            rec['command'].append(command)
            rec['omega_c'].append(info.omega_c if info.omega_c is not None else
                                  np.full(3, np.nan))
            rec['X_hat'].append(gs_next.attitude)
        if k == n:
            break
        ps = plant.advance(ps, command, dt)
        rs = ref.advance(rs, dt)
        gs = gs_next
        if progress is not None and k % max(1, n // 100) == 0:
            progress(k / n)
    wall = time.perf_counter() - start
    states = {key: np.asarray(v) for key, v in rec.items() if key != 't'}
    return _sampled_trajectory(scenario, np.asarray(rec['t']), states, dt, wall, n, 0.0)


def _sampled_trajectory(scenario: Scenario, t: np.ndarray, states: dict, dt: float,
                        wall: float, n: int, compile_s: float) -> Trajectory:
    backstepping = scenario.regulator.mode == 'backstepping'
    metrics = {
        'attitude_error': attitude_error(scenario, states['X'], states['X_d']),
        'rate_error': (_metric_norm(states['rate'] - states['omega_c']) if backstepping
                       else None),
        'internal_model_error': (_metric_norm(states['w'] - states['delta'])
                                 if _has_internal_model(scenario) else None),
    }
    return Trajectory(t, states, metrics, 'sampled', dt, wall, n, compile_time_s=compile_s)


def _sampled_so3(scenario: Scenario, n: int, dt: float, every: int,
                 progress: Optional[Callable[[float], None]], ref: ReferenceGenerator,
                 plant: SampledPlant, reg: SampledRegulator) -> Trajectory:
    """Run the sampled loop on SO(3): sim.kernels.sampled_run, one compiled call per chunk."""
    cfg = scenario.plant
    rigid = cfg.model == 'rigid_body'
    rng = np.random.default_rng(cfg.noise_seed)
    sensors = SensorErrors(cfg, dt)
    use_estimate = scenario.values['regulator']['attitude_source'] == 'estimator'
    disturbance = np.ascontiguousarray(cfg.disturbance_torque, dtype=float)
    consts = reg.kernel_constants(dt)
    gs = reg.initial_state(attitude=cfg.initial_pose).buffer()
    ps0 = plant.initial_state()
    ps = np.concatenate([ps0.X.ravel(), ps0.rate]).astype(float)
    rd = np.array(scenario.exosystem_initial, dtype=float).ravel()
    w = scenario.exosystem.w0.astype(float).copy()
    m, mw = scenario.regulator.internal_model.state_dim, w.size
    nu = scenario.y_ring.shape[0]
    rec = np.full((kernels.record_rows(n, every), 37 + m + mw), np.nan)
    J, J_inv = plant.kernel_inertia
    ref_stacked = ref.magnus_matrices(dt)
    empty = np.zeros((0, 0))
    args = (scenario.y_ring.astype(float), J, J_inv, rigid, cfg.substeps)

    def run(k0: int, k1: int, noise_y: np.ndarray, noise_rate: np.ndarray) -> None:
        count = k1 - k0 + (1 if k1 == n else 0)
        if sensors.active or use_estimate:
            bias, eps = sensors.periods(count)
            offsets = sensors.rate_offset(bias)
        else:
            offsets = eps = empty
        kernels.sampled_run(consts, gs, ps, rd, w, ref_stacked, *args, k0, k1, n, dt,
                            noise_y, noise_rate, offsets, eps, use_estimate, disturbance,
                            every, rec)

    def noise(count: int) -> tuple[np.ndarray, np.ndarray]:
        # The draws of SampledPlant.measure, step after step: directions, then the rate.
        sy, sr = cfg.direction_noise_std > 0.0, cfg.rate_noise_std > 0.0
        if not (sy or sr):
            return empty, empty
        width = 3 * nu * sy + 3 * sr
        d = rng.standard_normal((count, width))
        ny = cfg.direction_noise_std * d[:, :3 * nu] if sy else empty
        nr = cfg.rate_noise_std * d[:, 3 * nu * sy:] if sr else empty
        return np.ascontiguousarray(ny), np.ascontiguousarray(nr)

    def warm() -> None:
        # the same argument types on copies: compiles (or loads) before the clock starts
        kernels.sampled_run(consts, gs.copy(), ps.copy(), rd.copy(), w.copy(), ref_stacked,
                            *args, 0, 1, n, dt, *noise(0), empty, empty, use_estimate,
                            disturbance, every, rec.copy())

    compile_s = jit.timed(warm)
    start = time.perf_counter()
    for k0, k1 in _chunks(n, progress):
        run(k0, k1, *noise(k1 - k0 + (1 if k1 == n else 0)))
    wall = time.perf_counter() - start
    o = 22 + m + mw
    T = rec.shape[0]
    states = {'X': rec[:, 1:10].reshape(T, 3, 3), 'X_d': rec[:, 10:19].reshape(T, 3, 3),
              'rate': rec[:, 19:22], 'delta': rec[:, 22:22 + m],
              'w': rec[:, 22 + m:o], 'command': rec[:, o:o + 3],
              'omega_c': rec[:, o + 3:o + 6], 'X_hat': rec[:, o + 6:o + 15].reshape(T, 3, 3)}
    states = {k: np.ascontiguousarray(v) for k, v in states.items()}
    return _sampled_trajectory(scenario, rec[:, 0].copy(), states, dt, wall, n, compile_s)


def _simulate_continuous(scenario: Scenario, duration: float, dt: float,
                         initial_poses: Optional[np.ndarray], record_every: int,
                         full_state: bool,
                         progress: Optional[Callable[[float], None]],
                         initial_rates: Optional[np.ndarray] = None,
                         initial_deltas: Optional[np.ndarray] = None) -> Trajectory:
    n = _steps(duration, dt)
    g = scenario.group
    reg = scenario.regulator
    exo_true, model = scenario.exosystem, reg.internal_model
    w_of_t = _ExactExosystemState(exo_true.S, exo_true.w0)
    m = model.state_dim
    X0 = scenario.plant.initial_pose if initial_poses is None else np.asarray(initial_poses)
    batch = X0.shape[:-2]
    X_d0 = np.broadcast_to(scenario.exosystem_initial, batch + X0.shape[-2:])
    delta0 = np.zeros(batch + (m,))
    if initial_deltas is not None:
        delta0 = np.broadcast_to(np.asarray(initial_deltas, dtype=float), batch + (m,))
    rigid = scenario.plant.model == 'rigid_body'
    if initial_rates is not None and not rigid:
        raise ValueError('initial_rates: only for a rigid_body plant')
    has_model = _has_internal_model(scenario)
    if rigid:
        rate0 = np.broadcast_to(
            scenario.plant.initial_rate if initial_rates is None
            else np.asarray(initial_rates, dtype=float), batch + (3,))

    if g.name == 'SO3':
        size = math.prod(batch)
        run = _continuous_so3(scenario, n, dt, X0.reshape(size, 3, 3),
                              rate0.reshape(size, 3) if rigid else None,
                              delta0.reshape(size, m), w_of_t, record_every, full_state,
                              progress)
        t, w, Z, met, wall, compile_s = run
        T = len(t)
        metrics = {'attitude_error': met[..., 0].reshape((T,) + batch),
                   'rate_error': met[..., 1].reshape((T,) + batch) if rigid else None,
                   'internal_model_error': (met[..., 2].reshape((T,) + batch) if has_model
                                            else None)}
        if not full_state:
            return Trajectory(t, {}, metrics, 'continuous', dt, wall, n,
                              compile_time_s=compile_s)
        states = {'X': Z[..., 0:9].reshape((T,) + batch + (3, 3)),
                  'X_d': Z[..., 9:18].reshape((T,) + batch + (3, 3)),
                  'w': w, 'delta': Z[..., 21:].reshape((T,) + batch + (m,))}
        if rigid:
            states['rate'] = Z[..., 18:21].reshape((T,) + batch + (3,))
        states = {k: np.ascontiguousarray(v) for k, v in states.items()}
        return Trajectory(t, states, metrics, 'continuous', dt, wall, n,
                          compile_time_s=compile_s)
    compile_s = 0.0
    if g.name == 'SE2':
        # The compiled Theorem 1 loop on SE(2) (sim.se2_kernels).
        X, X_d, delta, t, wall, compile_s = se2_kernels.simulate_se2(
            scenario, n, dt, X0, X_d0, delta0, w_of_t, record_every)
    else:
        # Other groups (kinematic plants): the generic numpy RKMK4 of the Theorem 1 loop.
        X, X_d, delta, t, wall = _generic_continuous(scenario, n, dt, X0, X_d0, delta0,
                                                     w_of_t, record_every, progress,
                                                     time.perf_counter())
    w = np.stack([w_of_t(ti) for ti in t])
    w_b = w.reshape(w.shape[:1] + (1,) * len(batch) + w.shape[1:])
    metrics = {'attitude_error': attitude_error(scenario, X, X_d), 'rate_error': None,
               'internal_model_error': _metric_norm(w_b - delta) if has_model else None}
    if not full_state:
        return Trajectory(t, {}, metrics, 'continuous', dt, wall, n, compile_time_s=compile_s)
    return Trajectory(t, {'X': X, 'X_d': X_d, 'w': w, 'delta': delta}, metrics,
                      'continuous', dt, wall, n, compile_time_s=compile_s)


def _continuous_so3(scenario: Scenario, n: int, dt: float, X0: np.ndarray,
                    rate0: Optional[np.ndarray], delta0: np.ndarray,
                    w_of_t: _ExactExosystemState, every: int, full_state: bool,
                    progress: Optional[Callable[[float], None]]) -> tuple:
    """
    Integrate N SO(3) trajectories with sim.kernels.continuous_chunk (parallel, compiled).

    X0 (N, 3, 3), rate0 (N, 3) or None (kinematic plant), delta0 (N, m).  Returns (t (T,),
    the exosystem's w (T, m_w), states (T, N, 21 + m) or None, metrics (T, N, 3), loop wall
    time, compile time).
    """
    reg = scenario.regulator
    meas = reg.measurements
    rigid = rate0 is not None
    N, m = X0.shape[0], delta0.shape[-1]
    p, refs = pack_params(reg), pack_refs(meas)
    stacked, G = model_matrices(reg.internal_model, None)
    model = reg_kernels.sparse_model(stacked)
    J = np.ascontiguousarray(scenario.plant.inertia, dtype=float).ravel()
    J_inv = np.ascontiguousarray(np.linalg.inv(scenario.plant.inertia), dtype=float).ravel()
    y_ring = np.ascontiguousarray(meas.y_ring, dtype=float)
    xr_inv = np.ascontiguousarray(np.linalg.inv(meas.X_r), dtype=float).ravel()
    exo_true = scenario.exosystem
    Z = np.zeros((N, 21 + m))
    Z[:, 0:9] = X0.reshape(N, 9)
    Z[:, 9:18] = np.asarray(scenario.exosystem_initial, dtype=float).ravel()
    if rigid:
        Z[:, 18:21] = rate0
    Z[:, 21:] = delta0
    T = kernels.record_rows(n, every)
    ks = np.minimum(np.arange(T) * every, n)
    t = ks * dt
    w = np.ascontiguousarray(w_of_t.at(t))
    velocity_at = w_of_t.output(exo_true.C)
    # no metric |w - delta| without a model of the exosystem's dimension
    w_rec = w if w.shape[1] == m else np.zeros((T, 0))
    met = np.zeros((T, N, 3))
    states = np.zeros((T, N, 21 + m)) if full_state else np.zeros((0, 0, 0))
    consts = (p, refs, model, G, y_ring, J, J_inv, rigid, xr_inv)

    def stages(k0: int, k1: int, Rd: np.ndarray) -> np.ndarray:
        # the shared reference, integrated once for the batch (sim.kernels.reference_stages)
        ref = np.empty((k1 - k0 + 1, 4, 9))
        kernels.reference_stages(Rd, kernels.stage_velocities(velocity_at, k0, k1, dt), dt,
                                 ref)
        return ref

    def warm() -> None:
        kernels.continuous_chunk(*consts, stages(0, 1, Z[0, 9:18].copy()), w_rec, 0, 1, n, dt,
                                 every, Z[:1].copy(), met.copy(), states[:, :1].copy())

    compile_s = jit.timed(warm)
    start = time.perf_counter()
    Rd = Z[0, 9:18].copy()
    for k0, k1 in _chunks(n, progress):
        ref = stages(k0, k1, Rd)
        kernels.continuous_chunk(*consts, ref, w_rec, k0, k1, n, dt, every, Z, met, states)
        Rd = ref[k1 - k0, 0].copy()
    wall = time.perf_counter() - start
    return t, w, (states if full_state else None), met, wall, compile_s


def _generic_continuous(scenario: Scenario, n: int, dt: float, X0: np.ndarray,
                        X_d0: np.ndarray, delta0: np.ndarray,
                        w_of_t: _ExactExosystemState, record_every: int,
                        progress: Optional[Callable[[float], None]],
                        start: float) -> tuple:
    """
    Integrate a kinematic plant on any matrix group with the generic RKMK4 step.

    Returns the recorded (X (T, ..., n, n), X_d (T, ..., n, n), delta (T, ..., m), t (T,),
    wall time since start).
    """
    g = scenario.group
    reg = scenario.regulator
    exo_true, model, meas = scenario.exosystem, reg.internal_model, reg.measurements

    def gen_field(t, Xs, d):
        X, X_d = Xs
        y = np.einsum('...ab,ib->...ia', np.linalg.solve(X, X_d), meas.y_ring)
        u, d_dot = theorem1_law(g, X, y, d, reg.gains, model, meas)
        u_d = g.hat(exo_true.velocity(w_of_t(t)))
        xi_d = g.vee(g.adjoint(g.inverse(X_d), u_d))
        return (u, xi_d), d_dot

    rec: dict[str, list] = {k: [] for k in ('t', 'X', 'X_d', 'z')}

    def record(k, Xs, zz):
        rec['t'].append(k * dt)
        rec['X'].append(Xs[0])
        rec['X_d'].append(Xs[1])
        rec['z'].append(zz)

    state = (X0, X_d0), delta0
    record(0, *state)
    for k in range(n):
        Xs, zz = rkmk4_step(gen_field, k * dt, state[0], state[1], dt, (g, g))
        state = (tuple(Xs), zz)
        if (k + 1) % record_every == 0 or k + 1 == n:
            record(k + 1, *state)
        if progress is not None and k % max(1, n // 100) == 0:
            progress(k / n)
    wall = time.perf_counter() - start
    X, X_d, zs = (np.asarray(rec[key]) for key in ('X', 'X_d', 'z'))
    return X, X_d, zs, np.asarray(rec['t']), wall
