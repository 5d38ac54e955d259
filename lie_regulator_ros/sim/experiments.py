"""
Experiments beyond a single run: internal-model comparison, Monte Carlo, equilibria.

* :func:`compare` runs one scenario under three regulators built from the same file by
  changing ``regulator.internal_model`` (:func:`~lie_regulator_ros.config.scenario_with`):
  ``none`` (proportional feedback only, k_I = 0, delta = 0), ``constant`` (S = 0, C = I: the
  constant-velocity PI regulator, the paper's ACC15 special case) and ``full`` (the
  exosystem's S, C).
* :func:`montecarlo` draws N initial attitudes R(0) uniformly (Haar measure) on SO(3) with
  :func:`uniform_rotations` and runs them in ONE batched, vectorised call of
  :func:`~lie_regulator_ros.sim.closed_loop.simulate`.  A run has converged when
  tr(I - R_e) < threshold (default 1e-3) at the end; its settling time is the first recorded
  time after which tr(I - R_e) stays below the threshold.  Since R_d(0) is fixed, R_e(0) =
  R(0)^T R_d(0) X_r^-1 is uniform as well.
* :func:`equilibrium_escape` starts next to the three unstable equilibria R_ej* of
  Proposition 2 (:func:`~lie_regulator_ros.control.assumptions.so3_equilibria`):
  R_e(0) = R_ej* exp(eps xi) with |xi| = 1, i.e. R(0) = R_d(0) X_r^-1 R_e(0)^T (from
  R_e = R^T R_d X_r^-1), with the internal model matched (delta(0) = w(0)) and, for the
  rigid body, Omega(0) = Omega^c(0), so that only the attitude is off the equilibrium.
"""

from dataclasses import dataclass
import time
from typing import Any, Callable, Optional

import numpy as np
from scipy.spatial.transform import Rotation

from ..config import Scenario, scenario_with
from ..control import so3 as so3_laws
from ..control.assumptions import check_assumption3, so3_equilibria
from ..control.measurements import so3_body_measurements
from . import closed_loop
from .report import STEADY_WINDOW, window_max

#: The regulators of :func:`compare`: (internal_model value, label).
VARIANTS = (
    ('none', 'proportional only (k_I = 0, delta = 0)'),
    ('constant', 'constant-velocity PI (S = 0, C = I, ACC15)'),
    ('full', 'full internal model (S, C of the exosystem)'),
)
#: Default convergence threshold on tr(I - R_e) for Monte-Carlo runs.
CONVERGED = 1e-3

Progress = Optional[Callable[[float], None]]


def _sub_progress(progress: Progress, i: int, n: int) -> Progress:
    if progress is None:
        return None
    return lambda f: progress((i + f) / n)


def record_step(dt: float, sample_period: float = 0.1) -> int:
    """Return the steps per recorded sample so that samples are ~`sample_period` s apart."""
    return max(1, int(round(sample_period / dt)))


def compare(scenario: Scenario, duration: Optional[float] = None, dt: Optional[float] = None,
            mode: Optional[str] = None, record_every: Optional[int] = None,
            progress: Progress = None, window: float = STEADY_WINDOW) -> dict[str, Any]:
    """
    Run `scenario` under the three regulators of :data:`VARIANTS`.

    Returns ``{'rows': [...], 'curves': {label: (t, attitude_error)}, ...}``; each row has
    ``variant``, ``label``, ``max_last_window`` (the maxima of the three metrics over the
    last `window` seconds), ``steady_attitude_error`` and ``steady_rate_error`` (the same
    maxima), ``final_attitude_error`` and ``wall_time_s``.  The scenario's own
    internal_model setting is ignored.
    """
    mode = mode or scenario.sim_mode
    duration = scenario.duration if duration is None else float(duration)
    step = dt or (scenario.sim_dt if mode == 'continuous' else scenario.control_period)
    every = record_every or record_step(step, 0.05)
    rows, curves = [], {}
    for i, (variant, label) in enumerate(VARIANTS):
        sc = scenario_with(scenario, 'regulator', name=f'{scenario.name}[{variant}]',
                           internal_model=variant)
        traj = closed_loop.simulate(sc, duration, dt, mode, record_every=every,
                                    full_state=False,
                                    progress=_sub_progress(progress, i, len(VARIANTS)))
        steady = window_max(traj, window)
        rows.append({'variant': variant, 'label': label, 'max_last_window': steady,
                     'steady_attitude_error': steady['attitude_error'],
                     'steady_rate_error': steady['rate_error'],
                     'final_attitude_error': float(traj.metrics['attitude_error'][-1]),
                     'wall_time_s': traj.wall_time_s})
        curves[label] = (traj.t, traj.metrics['attitude_error'])
    best = min(rows, key=lambda r: r['steady_attitude_error'])['variant']
    return {'scenario': scenario.name, 'mode': mode, 'duration': duration, 'dt': step,
            'window_s': float(window), 'rows': rows, 'best': best, 'curves': curves}


def uniform_rotations(n: int, seed: int) -> np.ndarray:
    """
    Draw n rotation matrices uniformly (Haar measure) on SO(3), reproducibly, (n, 3, 3).

    scipy's Rotation.random normalises 4-D standard Gaussian quaternions (uniform on S^3,
    hence Haar on SO(3)), drawn from numpy.random.default_rng(seed).
    """
    if n < 1:
        raise ValueError(f'n: must be >= 1, got {n}')
    rng = np.random.default_rng(seed)
    return Rotation.random(n, random_state=rng).as_matrix().reshape(n, 3, 3)


def settling_times(t: np.ndarray, err: np.ndarray, threshold: float) -> np.ndarray:
    """
    First recorded time after which err stays below threshold, per trajectory; NaN if never.

    t: (T,); err: (T, N) -> (N,) (vectorised: the last sample at or above the threshold).
    """
    err = np.asarray(err, dtype=float).reshape(len(t), -1)
    above = ~(err < threshold)                        # NaN counts as not settled
    T = len(t)
    last = T - 1 - np.argmax(above[::-1], axis=0)     # last index above (if any)
    idx = np.where(above.any(axis=0), last + 1, 0)
    out = np.full(err.shape[1], np.nan)
    ok = idx < T
    out[ok] = t[idx[ok]]
    return out


def _stats(v: np.ndarray) -> dict[str, Optional[float]]:
    v = np.asarray(v, dtype=float)
    v = v[np.isfinite(v)]
    if v.size == 0:
        return {'min': None, 'median': None, 'p90': None, 'max': None, 'mean': None}
    return {'min': float(v.min()), 'median': float(np.median(v)),
            'p90': float(np.percentile(v, 90)), 'max': float(v.max()),
            'mean': float(v.mean())}


@dataclass
class MonteCarloResult:
    """Outcome of :func:`montecarlo`: the JSON report and arrays for the plots."""

    report: dict[str, Any]
    t: np.ndarray
    attitude_error: np.ndarray
    settling: np.ndarray


def montecarlo(scenario: Scenario, n: int, duration: Optional[float] = None,
               seed: int = 0, threshold: float = CONVERGED, dt: Optional[float] = None,
               record_every: Optional[int] = None,
               progress: Progress = None) -> MonteCarloResult:
    """
    Run N uniformly random initial attitudes in one batched continuous-mode simulation.

    Converged: tr(I - R_e) < threshold at the end of the run; settling time as in
    :func:`settling_times`.  record_every defaults to one sample per 0.1 s.
    """
    duration = scenario.duration if duration is None else float(duration)
    if scenario.group.name != 'SO3':
        raise ValueError(f'/**.group: montecarlo samples SO(3) attitudes; the scenario '
                         f'group is {scenario.group.name}')
    step = dt or scenario.sim_dt
    every = record_every or record_step(step)
    R0 = uniform_rotations(n, seed)
    start = time.perf_counter()
    traj = closed_loop.simulate(scenario, duration, step, 'continuous', initial_poses=R0,
                                record_every=every, full_state=False, progress=progress)
    wall = time.perf_counter() - start
    err = traj.metrics['attitude_error']                 # (T, N)
    final = err[-1]
    converged = final < threshold
    settle = settling_times(traj.t, err, threshold)
    not_conv = np.flatnonzero(~converged)
    report = {
        'scenario': scenario.name, 'n': int(n), 'seed': int(seed),
        'sampler': 'scipy Rotation.random(n, random_state=numpy.random.default_rng(seed)): '
                   'Haar-uniform on SO(3)',
        'duration': duration, 'dt': step, 'record_every': every,
        'threshold': threshold,
        'converged_definition': f'tr(I - R_e) < {threshold:g} at t = {duration:g} s',
        'settling_definition': 'first recorded time after which tr(I - R_e) stays below '
                               'the threshold',
        'n_converged': int(converged.sum()),
        'fraction_converged': float(converged.mean()),
        'settling_time_s': _stats(settle),
        'initial_attitude_error': _stats(err[0]),
        'final_attitude_error': _stats(final),
        'not_converged': [{'index': int(i), 'final_attitude_error': float(final[i]),
                           'initial_attitude_error': float(err[0, i])}
                          for i in not_conv[:50]],
        'settling_times_s': [None if not np.isfinite(s) else float(s) for s in settle],
        'batched_calls': 1,
        'wall_time_s': wall,
    }
    return MonteCarloResult(report, traj.t, err, settle)


def _angle(R: np.ndarray) -> np.ndarray:
    """Rotation angle of a batch of rotation matrices, accurate near 0 (via scipy)."""
    shape = R.shape[:-2]
    return Rotation.from_matrix(R.reshape(-1, 3, 3)).magnitude().reshape(shape)


@dataclass
class EquilibriumResult:
    """Outcome of :func:`equilibrium_escape`: JSON report and arrays for the plot."""

    report: dict[str, Any]
    t: np.ndarray
    distance: np.ndarray
    attitude_error: np.ndarray
    labels: list[str]


def equilibrium_escape(scenario: Scenario, duration: float, perturbation: float = 1e-3,
                       per_equilibrium: int = 4, seed: int = 0, leave_angle: float = 0.1,
                       threshold: float = CONVERGED, dt: Optional[float] = None,
                       record_every: Optional[int] = None,
                       progress: Progress = None) -> EquilibriumResult:
    """
    Start next to the unstable equilibria R_ej*, j = 2, 3, 4, and measure the escape.

    per_equilibrium random directions xi per equilibrium, R_e(0) = R_ej* exp(perturbation
    xi) (see the module docstring); all 3 * per_equilibrium runs in one batched call.  A
    trajectory has left when the angle of R_ej*^T R_e exceeds leave_angle (rad).
    """
    if scenario.group.name != 'SO3':
        raise ValueError(f'/**.group: the equilibria of Proposition 2 are on SO(3); the '
                         f'scenario group is {scenario.group.name}')
    reg = scenario.regulator
    meas = reg.measurements
    eq = so3_equilibria(meas, reg.gains.k_p)[1:]                       # (3, 3, 3)
    rng = np.random.default_rng(seed)
    xi = rng.standard_normal((3 * per_equilibrium, 3))
    xi /= np.linalg.norm(xi, axis=1, keepdims=True)
    eq_b = np.repeat(eq, per_equilibrium, axis=0)                       # (B, 3, 3)
    R_e0 = eq_b @ Rotation.from_rotvec(perturbation * xi).as_matrix()
    X_r_inv = np.linalg.inv(meas.X_r)
    R_d0 = scenario.exosystem_initial
    R0 = np.einsum('ab,bc,ndc->nad', R_d0, X_r_inv, R_e0)            # R_d X_r^-1 R_e^T
    matched = closed_loop._has_internal_model(scenario)
    delta0 = scenario.exosystem.w0 if matched else None
    rates0 = None
    if scenario.plant.model == 'rigid_body':
        d0 = np.broadcast_to(scenario.exosystem.w0 if matched else
                             np.zeros(reg.internal_model.state_dim),
                             (len(R0), reg.internal_model.state_dim))
        y0 = so3_body_measurements(R0, np.broadcast_to(R_d0, R0.shape), meas.y_ring)
        rates0 = so3_laws.backstepping_law(R0, np.zeros((len(R0), 3)), y0, d0, reg.inertia,
                                           reg.gains, reg.internal_model, meas,
                                           law=reg.law).omega_c
    step = dt or scenario.sim_dt
    every = record_every or record_step(step)
    traj = closed_loop.simulate(scenario, duration, step, 'continuous', initial_poses=R0,
                                record_every=every, full_state=True, progress=progress,
                                initial_rates=rates0, initial_deltas=delta0)
    X, X_d = traj.states['X'], traj.states['X_d']                       # (T, B, 3, 3)
    R_e = np.swapaxes(X, -1, -2) @ X_d @ X_r_inv
    dist = _angle(np.swapaxes(eq_b, -1, -2) @ R_e)                      # (T, B)
    err = traj.metrics['attitude_error']
    left = dist > leave_angle
    t_leave = np.where(left.any(axis=0), traj.t[np.argmax(left, axis=0)], np.nan)
    final = err[-1]
    a3 = check_assumption3(meas, reg.gains.k_p)
    names = [f'R_e{j + 2}*: pi about u_{j + 1} = ('
             + ', '.join(f'{v:.2f}' for v in _axis(eq[j])) + ')' for j in range(3)]
    labels = [names[b // per_equilibrium] for b in range(len(R0))]
    per_eq = []
    for j in range(3):
        sl = slice(j * per_equilibrium, (j + 1) * per_equilibrium)
        tl = t_leave[sl]
        per_eq.append({
            'equilibrium': names[j],
            'axis': [float(v) for v in _axis(eq[j])],
            'R_ej_star': eq[j].tolist(),
            'attitude_error_at_equilibrium': float(3.0 - np.trace(eq[j])),
            'n': per_equilibrium,
            'n_left': int(np.isfinite(tl).sum()),
            'time_to_leave_s': {'min': _nanstat(np.nanmin, tl), 'max': _nanstat(np.nanmax, tl)},
            'final_attitude_error': {'min': float(final[sl].min()),
                                     'max': float(final[sl].max())},
            'n_converged': int((final[sl] < threshold).sum()),
        })
    report = {
        'scenario': scenario.name, 'duration': float(duration), 'dt': step,
        'perturbation_rad': perturbation, 'leave_angle_rad': leave_angle, 'seed': seed,
        'direction_weights': meas.weights.tolist(),
        'Y_eigenvalues': list(a3.eigenvalues), 'assumption3_ok': a3.ok,
        'assumption3': a3.message,
        'initial_state': ('R_e(0) = R_ej* exp(eps xi), R(0) = R_d(0) X_r^-1 R_e(0)^T, '
                          + ('delta(0) = w(0)' if matched else
                             'delta(0) = 0 (no full internal model: not an exact '
                             'equilibrium)')
                          + (', Omega(0) = Omega^c(0)' if rates0 is not None else '')),
        'equilibria': per_eq,
        'n_left': int(np.isfinite(t_leave).sum()), 'n': int(len(R0)),
        'wall_time_s': traj.wall_time_s,
    }
    if not a3.ok:
        report['note'] = ('Assumption 3 fails (repeated eigenvalues of Y): the equilibria '
                          'are not isolated (a continuum of pi rotations), so eigenvectors '
                          'u_j of the repeated eigenvalue are one arbitrary choice and '
                          'Proposition 2 does not guarantee that they are unstable; run with '
                          'unequal weights (--weights 1,0.5) for the setting of the '
                          'proposition.')
    return EquilibriumResult(report, traj.t, dist, err, labels)


def _axis(R: np.ndarray) -> np.ndarray:
    """Return the unit axis u of a rotation by pi, R = 2 u u^T - I (largest entry > 0)."""
    w, V = np.linalg.eigh(0.5 * (R + np.eye(3)))
    u = V[:, -1]
    return u if u[np.argmax(np.abs(u))] > 0 else -u


def _nanstat(fn: Callable, v: np.ndarray) -> Optional[float]:
    v = np.asarray(v, dtype=float)
    return None if not np.isfinite(v).any() else float(fn(v))
