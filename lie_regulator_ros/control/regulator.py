"""
Sampled-data regulator: the one step function shared by simulator, node and replay.

At each control instant t_k the regulator receives the body measurements y_k and the
measured body velocity (angular rate) and returns the command held until t_{k+1}:

1. propagate its own estimate of the plant attitude X from the measured rates (a vehicle
   knows its attitude only through its gyro): 'zoh' X_k = X_{k-1} exp(dt v_k) when the
   reported rate is the one held over the last period (kinematic plants), 'coning'
   X_k = X_{k-1} exp(dt (v_{k-1} + v_k)/2 + dt^2/12 v_{k-1} x v_k) for a rigid body;
2. evaluate the law (Theorem 1, Proposition 2 or Proposition 3) at (X_k, y_k, v_k, delta_k);
3. advance the internal model exactly under a zero-order hold of beta:
   delta_{k+1} = Phi delta_k + Psi C^T Q vrp(beta_k), Phi = expm(S dt), Psi = int expm(S t).
"""

from dataclasses import dataclass, field, replace
import math
from typing import Optional

import numpy as np

from .. import lie
from ..lie.base import MatrixLieGroup
from . import so3 as so3_laws
from .exosystem import constant_velocity_model, Exosystem
from .measurements import MeasurementModel
from .so3_kernel import SO3Kernel
from .theorem1 import Gains, theorem1_law

MODES = ('backstepping', 'kinematic', 'general')
ATTITUDE_PROPAGATION = ('zoh', 'coning')
COMMAND_PREDICTION = ('linear', 'none')


@dataclass(frozen=True, eq=False)
class RegulatorConfig:
    """
    What the regulator knows: its law, gains, internal model (S, C) and measurement model.

    mode: 'backstepping' (Proposition 3, torque), 'kinematic' (Proposition 2, body rate) or
    'general' (Theorem 1 on `group`, body velocity); law: 'corrected' | 'printed' (backstepping
    only); inertia: (3, 3) the controller's J; attitude_propagation: 'zoh' | 'coning';
    command_limit: optional (k,) per-axis bound (> 0, inf = none) of |command|;
    anti_windup: skip the internal-model innovation while the command saturates;
    command_prediction: 'linear' sends u_k + (u_k - u_{k-1})/2, the law extrapolated to the
    middle of the hold period (removes the half-period delay of the zero-order hold to
    first order; docs/derivations.md), 'none' sends u_k.
    """

    mode: str
    gains: Gains
    internal_model: Exosystem
    measurements: MeasurementModel
    group: MatrixLieGroup = field(default_factory=lambda: lie.SO3)
    law: str = 'corrected'
    inertia: np.ndarray = field(default_factory=lambda: np.eye(3))
    attitude_propagation: Optional[str] = None
    command_limit: Optional[np.ndarray] = None
    anti_windup: bool = True
    command_prediction: str = 'linear'

    def __post_init__(self) -> None:
        """Validate the mode/law/group combination and dimensions."""
        if self.mode not in MODES:
            raise ValueError(f'mode: must be one of {MODES}, got {self.mode!r}')
        if self.law not in so3_laws.LAWS:
            raise ValueError(f'law: must be one of {so3_laws.LAWS}, got {self.law!r}')
        if self.mode != 'general' and self.group.name != 'SO3':
            raise ValueError(
                f"mode: '{self.mode}' is an SO(3) law; group {self.group.name} needs "
                f"mode 'general' (Theorem 1)")
        if self.internal_model.velocity_dim != self.group.tangent_dim:
            raise ValueError(
                f'internal_model: C has {self.internal_model.velocity_dim} rows but '
                f'{self.group.name} velocities have {self.group.tangent_dim} components')
        if self.measurements.y_ring.shape[1] != self.group.matrix_dim:
            raise ValueError(
                f'reference_directions: {self.group.name} acts on vectors of length '
                f'{self.group.matrix_dim}, got {self.measurements.y_ring.shape[1]}')
        J = np.asarray(self.inertia, dtype=float)
        if J.shape != (3, 3):
            raise ValueError(f'inertia: expected a (3, 3) matrix, got shape {J.shape}')
        object.__setattr__(self, 'inertia', J)
        prop = self.attitude_propagation
        if prop is None:
            prop = 'coning' if self.mode == 'backstepping' else 'zoh'
        if prop not in ATTITUDE_PROPAGATION:
            raise ValueError(
                f'attitude_propagation: must be one of {ATTITUDE_PROPAGATION}, got {prop!r}')
        object.__setattr__(self, 'attitude_propagation', prop)
        if self.command_prediction not in COMMAND_PREDICTION:
            raise ValueError(f'command_prediction: must be one of {COMMAND_PREDICTION}, '
                             f'got {self.command_prediction!r}')
        if self.command_limit is not None:
            limit = np.broadcast_to(np.asarray(self.command_limit, dtype=float),
                                    (self.command_dim,)).copy()
            if np.any(np.isnan(limit)) or np.any(limit <= 0.0):
                raise ValueError(f'command_limit: each axis must be > 0 (inf for none), '
                                 f'got {limit.tolist()}')
            object.__setattr__(self, 'command_limit',
                               None if np.all(np.isinf(limit)) else limit)

    @property
    def command_dim(self) -> int:
        """Length of the command vector (torque, body rate or body velocity)."""
        return 3 if self.mode != 'general' else self.group.tangent_dim


@dataclass(frozen=True)
class RegulatorState:
    """
    Internal state of the sampled regulator.

    delta: (m,) internal model state; attitude: (n, n) the regulator's estimate of X at the
    last step; last_rate: (k,) measured velocity at the last step (None before the first);
    last_command: (k,) the law's output at the last step (before prediction and saturation;
    None before the first and after a hold);
    steps: number of steps taken.
    """

    delta: np.ndarray
    attitude: np.ndarray
    last_rate: Optional[np.ndarray] = None
    steps: int = 0
    last_command: Optional[np.ndarray] = None


@dataclass(frozen=True)
class StepInfo:
    """
    Monitoring values of one step.

    cost (1/2) sum w|e|^2, rate error Omega~ and virtual command Omega^c (backstepping
    only, else None), whether the command was saturated and whether the step was a hold
    (safe command, internal model not innovated).
    """

    cost: float
    rate_error: Optional[np.ndarray]
    omega_c: Optional[np.ndarray]
    saturated: bool = False
    held: bool = False


def feedforward_law(cfg: RegulatorConfig, X: np.ndarray, rate: np.ndarray, y: np.ndarray,
                    velocity: np.ndarray, acceleration: np.ndarray
                    ) -> tuple[np.ndarray, Optional[np.ndarray], Optional[np.ndarray]]:
    """
    Evaluate the known-reference (feedforward) baseline of an SO(3) law.

    The controller is told the inertial reference velocity Omega_d (`velocity`, (3,)) and its
    derivative (`acceleration`, (3,)) and uses them where the internal model would use
    Delta = C delta and Delta' = C delta': Proposition 2 gives
    Omega^c = R^T Omega_d + (k_p/2) sigma; Proposition 3 gives its torque with
    Delta = Omega_d, Delta' = Omega_d'.  Nothing is learned (no beta).  X: (3, 3) attitude,
    rate: (3,) measured body rate, y: (nu, 3) body measurements.  Returns (command (3,),
    Omega~ or None, Omega^c or None).
    """
    if cfg.mode not in ('backstepping', 'kinematic'):
        raise ValueError(f"feedforward: needs mode 'backstepping' or 'kinematic' (SO(3)), "
                         f'got {cfg.mode!r}')
    known = constant_velocity_model(3)           # S = 0, C = I: Delta = delta = Omega_d
    gains = Gains(cfg.gains.k_p, 0.0, cfg.gains.k_d)
    velocity = np.asarray(velocity, dtype=float)
    if cfg.mode == 'kinematic':
        command, _ = so3_laws.kinematic_law(X, y, velocity, gains, known, cfg.measurements)
        return command, None, None
    out = so3_laws.backstepping_law(X, rate, y, velocity, cfg.inertia, gains, known,
                                    cfg.measurements, law=cfg.law)
    # With k_i = 0 and S = 0 the law saw Delta' = 0; add the known J R^T Omega_d' term.
    torque = out.torque + cfg.inertia @ (X.T @ np.asarray(acceleration, dtype=float))
    return torque, out.rate_error, out.omega_c


def _coning_increment(v0: np.ndarray, v1: np.ndarray, dt: float) -> np.ndarray:
    """Two-sample rotation vector for a rate varying linearly from v0 to v1 (4th-order Magnus)."""
    return 0.5 * dt * (v0 + v1) + (dt * dt / 12.0) * np.cross(v0, v1)


@dataclass(frozen=True, eq=False)
class SampledRegulator:
    """
    The regulator as a pure step function over RegulatorState (see module docstring).

    fast=True evaluates the SO(3) modes with :class:`.so3_kernel.SO3Kernel` (float
    arithmetic); fast=False with the batched numpy laws of :mod:`.so3` (the reference).
    native=True (with fast=True) runs the compiled step of ``_so3_native`` when it is
    available (:data:`.so3_kernel.BACKEND`), with the Python kernel as its fallback;
    native=False always uses the Python kernel.  :attr:`backend` tells which one runs.
    """

    config: RegulatorConfig
    fast: bool = True
    native: bool = True

    def __post_init__(self) -> None:
        """Build the fast SO(3) kernel for the SO(3) modes (same results, ~10x cheaper)."""
        cfg = self.config
        kernel = None
        if self.fast and cfg.mode in ('backstepping', 'kinematic'):
            kernel = SO3Kernel(cfg.mode, cfg.law, cfg.gains.k_p, cfg.gains.k_i, cfg.gains.k_d,
                               cfg.internal_model, cfg.measurements.y_ref,
                               cfg.measurements.weights, cfg.inertia,
                               coning=cfg.attitude_propagation == 'coning')
        object.__setattr__(self, '_kernel', kernel)
        # Hot-path constants of _output (the config is frozen).
        object.__setattr__(self, '_linear_prediction', cfg.command_prediction == 'linear')
        object.__setattr__(self, '_limit', None if cfg.command_limit is None
                           else cfg.command_limit.tolist())
        native_step = None
        if kernel is not None and self.native:
            native_step = kernel.native_step(self._linear_prediction, self._limit,
                                             cfg.anti_windup, RegulatorState, StepInfo)
        object.__setattr__(self, '_native_step', native_step)

    def __reduce__(self) -> tuple:
        """Pickle and copy by the constructor arguments (the compiled kernel is rebuilt)."""
        return type(self), (self.config, self.fast, self.native)

    @property
    def backend(self) -> str:
        """Which code takes a step: 'native' (compiled), 'python' (kernel) or 'numpy'."""
        if self._native_step is not None:
            return 'native'
        return 'numpy' if self._kernel is None else 'python'

    def initial_state(self, attitude: Optional[np.ndarray] = None,
                      delta: Optional[np.ndarray] = None) -> RegulatorState:
        """Fresh state: delta = 0 (or given) and the attitude estimate X(0) (identity)."""
        n = self.config.group.matrix_dim
        m = self.config.internal_model.state_dim
        X0 = np.eye(n) if attitude is None else np.array(attitude, dtype=float)
        d0 = np.zeros(m) if delta is None else np.array(delta, dtype=float)
        if d0.shape != (m,):
            raise ValueError(f'delta: expected shape ({m},), got {d0.shape}')
        return RegulatorState(delta=d0, attitude=X0)

    def propagate_attitude(self, state: RegulatorState, rate: np.ndarray,
                           dt: float) -> np.ndarray:
        """Attitude estimate at this step from the previous one and the measured rates."""
        if state.last_rate is None:
            return state.attitude
        group = self.config.group
        if self.config.attitude_propagation == 'coning' and group.tangent_dim == 3:
            inc = _coning_increment(state.last_rate, rate, dt)
        else:
            inc = dt * rate
        return state.attitude @ group.exp(inc)

    def step(self, state: RegulatorState, y: np.ndarray, rate: np.ndarray, dt: float,
             attitude: Optional[np.ndarray] = None
             ) -> tuple[np.ndarray, RegulatorState, StepInfo]:
        """
        One control step.

        y: (nu, n) body measurements; rate: (k,) measured body velocity; dt: control period
        (s) until the next step; attitude: optional externally measured X (n, n) that
        replaces the gyro-propagated estimate.  Returns (command (k,), next state, info).
        """
        if self._kernel is not None and attitude is None:
            if self._native_step is not None:
                # None: a case the compiled step leaves to the Python kernel (hold, odd input).
                out = self._native_step(state, y, rate, dt)
                if out is not None:
                    return out
            return self._kernel_step(state, y, rate, dt)
        cfg = self.config
        X = self.propagate_attitude(state, rate, dt) if attitude is None else attitude
        exo = cfg.internal_model
        if cfg.mode == 'backstepping':
            out = so3_laws.backstepping_law(X, rate, y, state.delta, cfg.inertia, cfg.gains,
                                            exo, cfg.measurements, law=cfg.law)
            command, delta_dot = out.torque, out.delta_dot
            rate_error, omega_c = out.rate_error, out.omega_c
        elif cfg.mode == 'kinematic':
            command, delta_dot = so3_laws.kinematic_law(X, y, state.delta, cfg.gains, exo,
                                                        cfg.measurements)
            rate_error = omega_c = None
        else:
            command, delta_dot = theorem1_law(cfg.group, X, y, state.delta, cfg.gains, exo,
                                              cfg.measurements)
            rate_error = omega_c = None
        raw = np.asarray(command, dtype=float)
        if not np.all(np.isfinite(raw)) or not np.all(np.isfinite(delta_dot)):
            return self.hold(state, rate, dt)
        out, saturated = self._output(raw.tolist(), state.last_command)
        command = np.array(out)
        if saturated and cfg.anti_windup:
            delta_next = exo.transition(dt) @ state.delta
        else:
            # delta' = S delta + b with b held over the period: exact ZOH discretisation.
            b = delta_dot - exo.S @ state.delta
            delta_next = exo.transition(dt) @ state.delta + exo.zoh_input_matrix(dt) @ b
        e = cfg.measurements.y_ref - y
        cost = 0.5 * float(np.einsum('i,ia,ia->', cfg.measurements.weights, e, e))
        next_state = replace(state, delta=delta_next, attitude=X,
                             last_rate=np.array(rate, dtype=float), steps=state.steps + 1,
                             last_command=raw)
        return command, next_state, StepInfo(cost, rate_error, omega_c, saturated=saturated)

    def _output(self, raw: list, last: Optional[np.ndarray]) -> tuple[list, bool]:
        """Apply the command prediction and the per-axis saturation to the law's output."""
        if self._linear_prediction and last is not None:
            out = [1.5 * r - 0.5 * p for r, p in zip(raw, last.tolist())]
        else:
            out = raw
        lim = self._limit
        if lim is None:
            return out, False
        saturated = any(abs(c) > m for c, m in zip(out, lim))
        return [min(max(c, -m), m) for c, m in zip(out, lim)], saturated

    def _kernel_step(self, state: RegulatorState, y: np.ndarray, rate: np.ndarray,
                     dt: float) -> tuple[np.ndarray, RegulatorState, StepInfo]:
        """Run :meth:`step` on the SO(3) kernel (identical results, fewer numpy calls)."""
        k = self._kernel
        cfg = self.config
        rate_l = rate.tolist() if isinstance(rate, np.ndarray) else [float(v) for v in rate]
        last = None if state.last_rate is None else state.last_rate.tolist()
        R = k.propagate(state.attitude.ravel().tolist(), last, rate_l, dt)
        command, beta, omega_c, rate_error, cost, prod, G = k.law(
            R, np.asarray(y, dtype=float).tolist(), rate_l, state.delta, dt)
        # NaN and Inf propagate into the sum (an overflowing sum also counts as bad).
        if not math.isfinite(sum(command) + sum(beta)):
            return self.hold(state, rate, dt)
        out, saturated = self._output(command, state.last_command)
        if saturated and cfg.anti_windup:
            delta_next = prod[6:]
        else:
            delta_next = prod[6:] + G @ np.array(beta)
        # One allocation for the five (3,) outputs; read-only since rows share a buffer.
        arrays = np.array([out, command, rate_l, omega_c, rate_error or omega_c])
        arrays.setflags(write=False)
        next_state = RegulatorState(delta_next, np.array(R).reshape(3, 3),
                                    arrays[2], state.steps + 1, arrays[1])
        return (arrays[0], next_state,
                StepInfo(cost, None if rate_error is None else arrays[4],
                         None if rate_error is None else arrays[3], saturated=saturated))

    def hold(self, state: RegulatorState, rate: Optional[np.ndarray], dt: float
             ) -> tuple[np.ndarray, RegulatorState, StepInfo]:
        """
        Safe step: zero command, internal model propagated by its own dynamics only.

        delta+ = expm(S dt) delta (no innovation: since S is skew, |w - delta| is preserved,
        so the model neither learns from bad data nor drifts out of phase).  The attitude
        estimate is propagated with `rate` if it is valid (finite), else with the last rate.
        """
        exo = self.config.internal_model
        valid_rate = rate is not None and bool(np.all(np.isfinite(rate)))
        use = np.array(rate, dtype=float) if valid_rate else state.last_rate
        X = state.attitude if use is None else self.propagate_attitude(state, use, dt)
        next_state = replace(state, delta=exo.transition(dt) @ state.delta, attitude=X,
                             last_rate=use, steps=state.steps + 1, last_command=None)
        zero = np.zeros(self.config.command_dim)
        return zero, next_state, StepInfo(float('nan'), None, None, held=True)

    def step_feedforward(self, state: RegulatorState, y: np.ndarray, rate: np.ndarray,
                         dt: float, velocity: np.ndarray, acceleration: np.ndarray,
                         attitude: Optional[np.ndarray] = None
                         ) -> tuple[np.ndarray, RegulatorState, StepInfo]:
        """
        Take one control step of the known-reference baseline (see :func:`feedforward_law`).

        Same as :meth:`step` except that the inertial reference velocity and its derivative
        are given and the internal model state delta is held (not used, not integrated).
        """
        cfg = self.config
        X = self.propagate_attitude(state, rate, dt) if attitude is None else attitude
        raw, rate_error, omega_c = feedforward_law(cfg, X, rate, y, velocity, acceleration)
        raw = np.asarray(raw, dtype=float)
        if not np.all(np.isfinite(raw)):
            return self.hold(state, rate, dt)
        out, saturated = self._output(raw.tolist(), state.last_command)
        command = np.array(out)
        e = cfg.measurements.y_ref - y
        cost = 0.5 * float(np.einsum('i,ia,ia->', cfg.measurements.weights, e, e))
        next_state = replace(state, attitude=X, last_rate=np.array(rate, dtype=float),
                             steps=state.steps + 1, last_command=raw)
        return command, next_state, StepInfo(cost, rate_error, omega_c, saturated=saturated)


#: Input keys of :func:`safe_step` besides the direction indices 0 .. nu-1.
RATE_KEY = 'imu'
VELOCITY_KEY = 'velocity'
ACCELERATION_KEY = 'acceleration'


def guard_command(command: np.ndarray, limit: Optional[np.ndarray]) -> Optional[np.ndarray]:
    """Return `command` clipped to `limit` (per axis), or None if it is not finite."""
    # Floats: this runs on every command of the regulator node.
    c = (command.tolist() if isinstance(command, np.ndarray)
         else [float(v) for v in command])
    if not all(map(math.isfinite, c)):
        return None
    if limit is not None:
        c = [min(max(v, -m), m) for v, m in zip(c, limit.tolist())]
    return np.array(c, dtype=float)


def safe_step(regulator: SampledRegulator, state: RegulatorState, selection: object,
              nu: int, dt: float, feedforward: bool = False
              ) -> tuple[np.ndarray, RegulatorState, StepInfo, str]:
    """
    Run one step on a gate's selection, or the safe hold; never raises on bad data.

    selection: an :class:`~.input_checks.Selection` with the directions under the keys
    0 .. nu-1, the rate under RATE_KEY (and, for the feedforward baseline, VELOCITY_KEY and
    ACCELERATION_KEY).  A selection that is not ok gives :meth:`SampledRegulator.hold`
    (zero command, internal model propagated without innovation) with the selection's
    reason; a law that raises or gives NaN/Inf also holds ('step_error',
    'law_nonfinite').  The command returned is finite and within command_limit.  Returns
    (command, next state, info, hold reason or '').
    """
    rate = selection.values.get(RATE_KEY)
    if selection.ok:
        try:
            y = np.array([selection.values[i] for i in range(nu)])
            if feedforward:
                command, nxt, info = regulator.step_feedforward(
                    state, y, rate, dt, selection.values[VELOCITY_KEY],
                    selection.values[ACCELERATION_KEY])
            else:
                command, nxt, info = regulator.step(state, y, rate, dt)
            reason = 'law_nonfinite' if info.held else ''
            command = guard_command(command, regulator.config.command_limit)
            if command is not None:
                return command, nxt, info, reason
            reason = 'law_nonfinite'
        except Exception:  # noqa: B902 - any failure of the law becomes a safe hold
            reason = 'step_error'
    else:
        reason = selection.reason or 'no_data'
    command, nxt, info = regulator.hold(state, rate, dt)
    return command, nxt, info, reason
