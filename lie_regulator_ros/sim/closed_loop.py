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
from ..control import so3 as so3_laws
from ..control.measurements import so3_body_measurements
from ..control.regulator import SampledRegulator
from ..control.theorem1 import theorem1_law
from .components import ReferenceGenerator, SampledPlant
from . import batched_so3
from .integrators import rkmk4_step
from .scalar_loop import run_scalar

MODES = ('continuous', 'sampled')
#: Continuous SO(3) batches up to this size run the float path once per trajectory: below
#: ~6 trajectories its ~90 us per trajectory-step beats the batched path's fixed ~0.5 ms
#: of numpy calls per step (bench/bench_monte_carlo.py).
SCALAR_MAX_BATCH = 4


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


class _ExactExosystemState:
    """w(t) = expm(S t) w0 in closed form from the eigen-decomposition of the skew S."""

    def __init__(self, S: np.ndarray, w0: np.ndarray) -> None:
        lam, V = np.linalg.eig(S)
        self._lam = lam
        self._V = V
        self._c = np.linalg.solve(V, w0.astype(complex))

    def __call__(self, t: float) -> np.ndarray:
        return (self._V @ (np.exp(self._lam * t) * self._c)).real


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


def _steps(duration: float, dt: float) -> int:
    if not (dt > 0.0 and math.isfinite(dt)):
        raise ValueError(f'dt: must be a finite step > 0 s, got {dt}')
    n = int(round(duration / dt))
    if n < 1:
        raise ValueError(f'duration: {duration} s is shorter than one step of {dt} s')
    return n


def _simulate_sampled(scenario: Scenario, duration: float, dt: float, record_every: int,
                      progress: Optional[Callable[[float], None]]) -> Trajectory:
    n = _steps(duration, dt)
    ref = ReferenceGenerator(scenario.exosystem, scenario.group, scenario.y_ring)
    plant = SampledPlant(scenario.plant, scenario.group)
    reg = SampledRegulator(scenario.regulator)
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
    t = np.asarray(rec['t'])
    backstepping = scenario.regulator.mode == 'backstepping'
    metrics = {
        'attitude_error': attitude_error(scenario, states['X'], states['X_d']),
        'rate_error': (_metric_norm(states['rate'] - states['omega_c']) if backstepping
                       else None),
        'internal_model_error': (_metric_norm(states['w'] - states['delta'])
                                 if _has_internal_model(scenario) else None),
    }
    return Trajectory(t, states, metrics, 'sampled', dt, wall, n)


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
    meas = reg.measurements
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
    w_pad = (1,) * len(batch)
    if rigid:
        rate0 = np.broadcast_to(
            scenario.plant.initial_rate if initial_rates is None
            else np.asarray(initial_rates, dtype=float), batch + (3,))

    def metrics_of(w, X, X_d, zz):
        # w: (..., m) exosystem state broadcastable against the batch of X, X_d, zz
        out: dict[str, Optional[np.ndarray]] = {
            'attitude_error': attitude_error(scenario, X, X_d)}
        delta = zz[..., 3:] if rigid else zz
        if rigid:
            y = so3_body_measurements(X, X_d, meas.y_ring)
            bs = so3_laws.backstepping_law(X, zz[..., :3], y, delta, reg.inertia, reg.gains,
                                           model, meas, law=reg.law)
            out['rate_error'] = _metric_norm(bs.rate_error)
        else:
            out['rate_error'] = None
        out['internal_model_error'] = _metric_norm(w - delta) if has_model else None
        return out

    start = time.perf_counter()
    if g.name == 'SO3':
        size = math.prod(batch)
        if batch == () or 0 < size <= SCALAR_MAX_BATCH:
            # One (or a few) trajectories: the float path (same scheme, same result to
            # round-off), one run per trajectory.
            def scalar_run(i: int) -> tuple:
                rec: dict[str, list] = {k: [] for k in ('t', 'X', 'X_d', 'z')}

                def on_record(k, X, X_d, rate, delta):
                    rec['t'].append(k * dt)
                    rec['X'].append(X)
                    rec['X_d'].append(X_d)
                    rec['z'].append(np.concatenate([rate, delta]))

                sub = (None if progress is None
                       else (lambda f: progress((i + f) / max(1, size))))
                run_scalar(scenario, n, dt, X0.reshape(-1, 3, 3)[i],
                           scenario.exosystem_initial,
                           rate0.reshape(-1, 3)[i] if rigid else None,
                           delta0.reshape(-1, m)[i],
                           lambda t: exo_true.velocity(w_of_t(t)), on_record, record_every,
                           sub)
                return tuple(np.asarray(rec[key]) for key in ('t', 'X', 'X_d', 'z'))

            runs = [scalar_run(i) for i in range(max(1, size))]
            wall = time.perf_counter() - start
            t = runs[0][0]
            X, X_d, zs = (np.stack([r[j] for r in runs], axis=1).reshape(
                (len(t),) + batch + runs[0][j].shape[1:]) for j in (1, 2, 3))
        else:
            # A batch: the structure-of-arrays path (shared reference, component rows).
            run = batched_so3.run_batch(
                scenario, n, dt, X0.reshape(size, 3, 3), scenario.exosystem_initial,
                rate0.reshape(size, 3) if rigid else None, delta0.reshape(size, m), w_of_t,
                record_every, full_state, has_model, progress)
            wall = time.perf_counter() - start
            t = run.t
            T = len(t)
            if not full_state:
                metrics = {key: None if v is None else v.reshape((T,) + batch)
                           for key, v in run.metrics.items()}
                return Trajectory(t, {}, metrics, 'continuous', dt, wall, n)
            X = run.X.reshape((T,) + batch + (3, 3))
            X_d = np.broadcast_to(run.X_d.reshape((T,) + w_pad + (3, 3)),
                                  X.shape).copy()
            zs = np.concatenate([run.rate, run.delta], axis=-1).reshape((T,) + batch + (-1,))
    else:
        X, X_d, zs, t, wall = _generic_continuous(scenario, n, dt, X0, X_d0, delta0, w_of_t,
                                                  record_every, progress, start)
    w = np.stack([w_of_t(ti) for ti in t])
    w_b = w.reshape(w.shape[:1] + w_pad + w.shape[1:])
    metrics = metrics_of(w_b, X, X_d, zs)
    if not full_state:
        return Trajectory(t, {}, metrics, 'continuous', dt, wall, n)
    states = {'X': X, 'X_d': X_d, 'w': w}
    states['delta'] = zs[..., 3:] if rigid else zs
    if rigid:
        states['rate'] = zs[..., :3]
    return Trajectory(t, states, metrics, 'continuous', dt, wall, n)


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
