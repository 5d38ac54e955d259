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

from dataclasses import dataclass, field
import functools
import math
from typing import Callable, Optional, Sequence

import numpy as np

from .. import lie
from ..lie import jit
from ..lie import kernels as lie_kernels
from ..lie.base import MatrixLieGroup
from . import kernels
from . import so3 as so3_laws
from .exosystem import constant_velocity_model, Exosystem
from .measurements import MeasurementModel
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
    first order; docs/derivations.md), 'none' sends u_k;
    disturbance_estimate (backstepping only): estimate a constant body-frame torque d_hat,
    d_hat' = k_gamma Omega~, subtracted from the torque (:mod:`.so3`), each axis bounded by
    disturbance_limit (None: no bound) and not innovated while the command saturates when
    anti_windup is on; estimator_gain kappa in (0, 1]: with an externally measured
    attitude (an estimator's), the step uses the gyro propagation corrected by the
    fraction kappa towards it (1: the measured attitude as is; :meth:`SampledRegulator.
    measured_attitude`).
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
    disturbance_estimate: bool = False
    k_gamma: float = 0.0
    disturbance_limit: Optional[np.ndarray] = None
    estimator_gain: float = 1.0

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
        if self.disturbance_estimate:
            if self.mode != 'backstepping':
                raise ValueError(f"disturbance_estimate: needs mode 'backstepping' (a torque "
                                 f'input), got mode {self.mode!r}')
            if not (math.isfinite(self.k_gamma) and self.k_gamma > 0.0):
                raise ValueError(f'k_gamma: must be finite and > 0 with the disturbance '
                                 f'estimate on, got {self.k_gamma}')
        if not (0.0 < self.estimator_gain <= 1.0):
            raise ValueError(f'estimator_gain: must be > 0 and <= 1, got {self.estimator_gain}')
        if self.disturbance_limit is not None:
            dl = np.broadcast_to(np.asarray(self.disturbance_limit, dtype=float), (3,)).copy()
            if np.any(np.isnan(dl)) or np.any(dl <= 0.0):
                raise ValueError(f'disturbance_limit: each axis must be > 0 (inf for none), '
                                 f'got {dl.tolist()}')
            object.__setattr__(self, 'disturbance_limit',
                               None if np.all(np.isinf(dl)) else dl)

    @property
    def command_dim(self) -> int:
        """Length of the command vector (torque, body rate or body velocity)."""
        return 3 if self.mode != 'general' else self.group.tangent_dim


class RegulatorState:
    """
    Internal state of the sampled regulator (immutable).

    delta: (m,) internal model state; attitude: (n, n) the regulator's estimate of X at the
    last step; last_rate: (k,) measured velocity at the last step (None before the first);
    last_command: (k,) the law's output at the last step (before prediction and saturation;
    None before the first and after a hold); steps: number of steps taken; disturbance:
    (k,) the disturbance estimate d_hat (zeros unless the estimate is on).

    The values live in one float64 buffer, laid out as the compiled SO(3) step reads and
    writes it (:mod:`.kernels`): delta, attitude (row-major), last rate, last command,
    steps, has-last-rate, has-last-command, disturbance, and the layout tags (m, n, k) at
    its end.  A
    compiled step therefore returns its next state without copying; the fields are
    read-only views.
    """

    __slots__ = ('_buf',)
    _FIELDS = ('delta', 'attitude', 'last_rate', 'steps', 'last_command', 'disturbance')

    def __init__(self, delta: np.ndarray, attitude: np.ndarray,
                 last_rate: Optional[np.ndarray] = None, steps: int = 0,
                 last_command: Optional[np.ndarray] = None,
                 disturbance: Optional[np.ndarray] = None, *,
                 velocity_dim: Optional[int] = None) -> None:
        """Pack the fields (velocity_dim k: from the rates, else 3 for 3 x 3 attitudes)."""
        d = np.asarray(delta, dtype=float).ravel()
        X = np.asarray(attitude, dtype=float)
        if X.ndim != 2 or X.shape[0] != X.shape[1]:
            raise ValueError(f'attitude: expected a square (n, n) matrix, got shape {X.shape}')
        n = X.shape[0]
        k = velocity_dim
        for v in (last_rate, last_command):
            if v is not None and k is None:
                k = np.asarray(v).size
        if k is None:
            k = 3 if n == 3 else n * n
        m = d.size
        buf = np.zeros(m + n * n + 3 * k + 3 + kernels.TAGS)
        buf[:m] = d
        buf[m:m + n * n] = X.ravel()
        o = m + n * n
        for v, i, flag in ((last_rate, o, o + 2 * k + 1), (last_command, o + k, o + 2 * k + 2)):
            if v is not None:
                a = np.asarray(v, dtype=float).ravel()
                if a.size != k:
                    raise ValueError(f'velocity: expected {k} components, got {a.size}')
                buf[i:i + k] = a
                buf[flag] = 1.0
        buf[o + 2 * k] = float(steps)
        if disturbance is not None:
            a = np.asarray(disturbance, dtype=float).ravel()
            if a.size != k:
                raise ValueError(f'disturbance: expected {k} components, got {a.size}')
            buf[o + 2 * k + 3:o + 3 * k + 3] = a
        buf[-3:] = m, n, k
        self._buf = buf

    def buffer(self) -> np.ndarray:
        """Return a copy of the packed state (the layout of :mod:`.kernels`, tags included)."""
        return self._buf.copy()

    @property
    def _layout(self) -> tuple[int, int, int]:
        b = self._buf
        return int(b[-3]), int(b[-2]), int(b[-1])

    def _view(self, start: int, stop: int) -> np.ndarray:
        v = self._buf[start:stop]
        v.flags.writeable = False
        return v

    @property
    def delta(self) -> np.ndarray:
        """Return the internal model state delta, (m,)."""
        return self._view(0, self._layout[0])

    @property
    def attitude(self) -> np.ndarray:
        """Return the regulator's attitude estimate X, (n, n)."""
        m, n, _ = self._layout
        return self._view(m, m + n * n).reshape(n, n)

    @property
    def last_rate(self) -> Optional[np.ndarray]:
        """Return the measured velocity at the last step, (k,), or None."""
        m, n, k = self._layout
        o = m + n * n
        return self._view(o, o + k) if self._buf[o + 2 * k + 1] != 0.0 else None

    @property
    def last_command(self) -> Optional[np.ndarray]:
        """Return the law's output at the last step, (k,), or None."""
        m, n, k = self._layout
        o = m + n * n
        return self._view(o + k, o + 2 * k) if self._buf[o + 2 * k + 2] != 0.0 else None

    @property
    def disturbance(self) -> np.ndarray:
        """Return the disturbance estimate d_hat, (k,)."""
        m, n, k = self._layout
        o = m + n * n + 2 * k + 3
        return self._view(o, o + k)

    @property
    def steps(self) -> int:
        """Return the number of steps taken."""
        m, n, k = self._layout
        return int(self._buf[m + n * n + 2 * k])

    def replace(self, **changes) -> 'RegulatorState':
        """Return a copy with the given fields replaced (as dataclasses.replace)."""
        fields = {name: getattr(self, name) for name in self._FIELDS}
        unknown = set(changes) - set(fields)
        if unknown:
            raise TypeError(f'RegulatorState has no field(s) {sorted(unknown)}')
        fields.update(changes)
        return RegulatorState(**fields, velocity_dim=self._layout[2])

    __replace__ = replace

    def __reduce__(self) -> tuple:
        """Pickle and copy by the fields."""
        return (_state_from_fields, (*(getattr(self, f) for f in self._FIELDS),
                                     self._layout[2]))

    def __repr__(self) -> str:
        """RegulatorState(delta=..., attitude=..., ...)."""
        inner = ', '.join(f'{f}={getattr(self, f)!r}' for f in self._FIELDS)
        return f'RegulatorState({inner})'


def _state_from_fields(delta, attitude, last_rate, steps, last_command, disturbance,
                       k) -> RegulatorState:
    return RegulatorState(delta, attitude, last_rate, steps, last_command, disturbance,
                          velocity_dim=k)


class StepInfo:
    """
    Monitoring values of one step (immutable).

    cost (1/2) sum w|e|^2, rate error Omega~ and virtual command Omega^c (backstepping
    only, else None), whether the command was saturated and whether the step was a hold
    (safe command, internal model not innovated).
    """

    __slots__ = ('_fields',)
    _NAMES = ('cost', 'rate_error', 'omega_c', 'saturated', 'held')

    def __init__(self, cost: float, rate_error: Optional[np.ndarray],
                 omega_c: Optional[np.ndarray], saturated: bool = False,
                 held: bool = False) -> None:
        """Store the values."""
        self._fields = (float(cost), rate_error, omega_c, bool(saturated), bool(held))

    def _get(self, i: int):
        return self._fields[i]

    cost = property(lambda self: self._get(0), doc='(1/2) sum_i w_i |e_i|^2 (NaN on a hold).')
    rate_error = property(lambda self: self._get(1), doc='Omega~ (backstepping), or None.')
    omega_c = property(lambda self: self._get(2), doc='Omega^c (backstepping), or None.')
    saturated = property(lambda self: self._get(3), doc='The command was saturated.')
    held = property(lambda self: self._get(4), doc='The step was a safe hold.')

    def __reduce__(self) -> tuple:
        """Pickle by the values."""
        return StepInfo, tuple(self._get(i) for i in range(5))

    def __repr__(self) -> str:
        """StepInfo(cost=..., ...)."""
        inner = ', '.join(f'{n}={self._get(i)!r}' for i, n in enumerate(self._NAMES))
        return f'StepInfo({inner})'


class _KernelStepInfo(StepInfo):
    """A :class:`StepInfo` read from a compiled step's output buffer (its info block)."""

    __slots__ = ('_buf',)

    def _get(self, i: int):
        b = self._buf
        o = b.shape[0] - kernels.TAGS - kernels.INFO_SIZE
        if i == 0:
            return float(b[o + kernels.COST])
        if i in (1, 2):
            if b[o + kernels.DEFINED] == 0.0:          # not backstepping, or a hold
                return None
            s = o + (kernels.RATE_ERR if i == 1 else kernels.OMEGA_C)
            return self._view(s)
        return bool(b[o + (kernels.SATURATED if i == 3 else kernels.HELD)] != 0.0)

    def _view(self, s: int) -> np.ndarray:
        v = self._buf[s:s + 3]
        v.flags.writeable = False
        return v


_new = object.__new__


def _compiled_result(out: np.ndarray) -> tuple[np.ndarray, RegulatorState, StepInfo]:
    """Wrap a compiled step's output buffer as (command, next state, info) without copies."""
    state = _new(RegulatorState)
    state._buf = out
    info = _new(_KernelStepInfo)
    info._buf = out
    n = out.shape[0] - kernels.TAGS - kernels.INFO_SIZE
    return out[n:n + 3], state, info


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


def pack_params(cfg: RegulatorConfig) -> np.ndarray:
    """Return the constants of an SO(3) configuration as the kernels' params array."""
    p = np.zeros(kernels.P_SIZE)
    p[kernels.BACKSTEPPING] = cfg.mode == 'backstepping'
    p[kernels.C_SIGMA:kernels.C_BETA + 1] = so3_laws.LAW_COEFFICIENTS[cfg.law]
    p[kernels.K_P], p[kernels.K_I], p[kernels.K_D] = cfg.gains.k_p, cfg.gains.k_i, cfg.gains.k_d
    p[kernels.CONING] = cfg.attitude_propagation == 'coning'
    p[kernels.LINEAR_PREDICTION] = cfg.command_prediction == 'linear'
    p[kernels.ANTI_WINDUP] = cfg.anti_windup
    if cfg.command_limit is not None:
        p[kernels.HAS_LIMIT] = 1.0
        p[kernels.LIMIT:kernels.LIMIT + 3] = cfg.command_limit
    p[kernels.INERTIA:kernels.INERTIA + 9] = cfg.inertia.ravel()
    C = cfg.internal_model.C
    p[kernels.CC:kernels.CC + 9] = (2.0 * C @ C.T).ravel()
    p[kernels.ESTIMATOR_GAIN] = cfg.estimator_gain
    p[kernels.DISTURBANCE] = cfg.disturbance_estimate
    p[kernels.K_GAMMA] = cfg.k_gamma
    p[kernels.D_LIMIT:kernels.D_LIMIT + 3] = (math.inf if cfg.disturbance_limit is None
                                              else cfg.disturbance_limit)
    return p


def pack_refs(meas: MeasurementModel) -> np.ndarray:
    """Return the (nu, 4) rows (w_i, y_i^r) the kernels read."""
    return np.ascontiguousarray(np.column_stack([meas.weights, meas.y_ref]), dtype=float)


def model_matrices(exo: Exosystem, dt: Optional[float]) -> tuple[np.ndarray, np.ndarray]:
    """
    Return (stacked, G) of :mod:`.kernels`: stacked @ delta = [C delta; C S delta; A delta].

    dt a control period: A = Phi = expm(S dt), G = 2 Psi C^T (A delta + G beta is the exact
    ZOH update); dt None (continuous time): A = S, G = 2 C^T (A delta + G beta = delta').
    """
    if dt is None:
        A, G = exo.S, 2.0 * exo.C.T
    else:
        A, G = exo.transition(dt), 2.0 * exo.zoh_input_matrix(dt) @ exo.C.T
    return (np.ascontiguousarray(np.vstack([exo.C, exo.C @ exo.S, A]), dtype=float),
            np.ascontiguousarray(G, dtype=float))


_EMPTY = np.zeros(0)


def _kernel_array(a: np.ndarray) -> np.ndarray:
    """Return `a` (float64) as a writable C-contiguous array, the kernels' argument type."""
    return a if a.flags.c_contiguous and a.flags.writeable else np.array(a, order='C')


@dataclass(frozen=True, eq=False)
class SampledRegulator:
    """
    The regulator as a pure step function over RegulatorState (see module docstring).

    fast=True (the default) runs the SO(3) modes on the compiled scalar kernel of
    :mod:`.kernels` (numba; plain Python with ``NUMBA_DISABLE_JIT=1``); fast=False, and
    the 'general' mode, on the batched numpy transcription (:mod:`.so3`,
    :mod:`.theorem1`), the reference.  :attr:`backend` tells which one runs.
    """

    config: RegulatorConfig
    fast: bool = True

    def __post_init__(self) -> None:
        """Pack the SO(3) constants for the compiled kernel."""
        cfg = self.config
        fast = self.fast and cfg.mode in ('backstepping', 'kinematic')
        object.__setattr__(self, '_fast', fast)
        object.__setattr__(self, '_params', pack_params(cfg) if fast else None)
        object.__setattr__(self, '_refs', pack_refs(cfg.measurements) if fast else None)
        m = cfg.internal_model.state_dim
        object.__setattr__(self, '_out_len', kernels.output_size(m))
        object.__setattr__(self, '_per_dt', {})
        object.__setattr__(self, '_info_off', kernels.state_size(m))
        if fast:
            # The compiled path replaces the step method on this instance (see step).
            object.__setattr__(self, 'step', self._make_fast_step())
        # Hot-path constants of the numpy path's _output (the config is frozen).
        object.__setattr__(self, '_linear_prediction', cfg.command_prediction == 'linear')
        object.__setattr__(self, '_limit', None if cfg.command_limit is None
                           else cfg.command_limit.tolist())

    def __reduce__(self) -> tuple:
        """Pickle and copy by the constructor arguments."""
        return type(self), (self.config, self.fast)

    @property
    def backend(self) -> str:
        """Which code takes a step: 'numba' (compiled), 'python' (JIT disabled) or 'numpy'."""
        if not self._fast:
            return 'numpy'
        return 'numba' if jit.ENABLED else 'python'

    def warm_up(self, dt: float) -> float:
        """Compile or load the step kernels (one step and one hold); return the time in s."""
        def run() -> None:
            if not self._fast:
                return
            state = self.initial_state()
            y = np.array(self.config.measurements.y_ref)
            rate = np.zeros(3)
            _, nxt, _ = self.step(state, y, rate, float(dt))
            self.step(nxt, y, rate, float(dt), attitude=np.eye(3))
            self.hold(nxt, rate, float(dt))
            self.step_feedforward(nxt, y, rate, float(dt), np.zeros(3), np.zeros(3))
        return jit.timed(run)

    def kernel_constants(self, dt: float) -> np.ndarray:
        """Return the compiled step's constants for a period dt (cached, bounded)."""
        consts = self._per_dt.get(dt)
        if consts is None:
            if len(self._per_dt) > 64:      # real-time callers jitter dt: stay bounded
                self._per_dt.clear()
            consts = self._per_dt[dt] = kernels.pack(
                self._params, self._refs, *model_matrices(self.config.internal_model, dt))
        return consts

    def initial_state(self, attitude: Optional[np.ndarray] = None,
                      delta: Optional[np.ndarray] = None) -> RegulatorState:
        """Fresh state: delta = 0 (or given) and the attitude estimate X(0) (identity)."""
        n = self.config.group.matrix_dim
        m = self.config.internal_model.state_dim
        X0 = np.eye(n) if attitude is None else np.array(attitude, dtype=float)
        d0 = np.zeros(m) if delta is None else np.array(delta, dtype=float)
        if d0.shape != (m,):
            raise ValueError(f'delta: expected shape ({m},), got {d0.shape}')
        if X0.shape != (n, n):
            raise ValueError(f'attitude: expected shape ({n}, {n}), got {X0.shape}')
        return RegulatorState(delta=d0, attitude=X0,
                              velocity_dim=self.config.group.tangent_dim)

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

    def measured_attitude(self, state: RegulatorState, attitude: np.ndarray,
                          rate: np.ndarray, dt: float) -> np.ndarray:
        """
        Attitude used at a step given an estimator's attitude (n, n): see estimator_gain.

        kappa = estimator_gain; kappa = 1, or no previous step (initialised from the first
        estimate): the estimate itself; else X_p exp(kappa log(X_p^-1 X_m)), X_p the
        propagated attitude (a complementary filter of gyro and estimator).
        """
        kappa = self.config.estimator_gain
        if kappa >= 1.0 or state.last_rate is None:
            return attitude
        group = self.config.group
        Xp = self.propagate_attitude(state, rate, dt)
        return Xp @ group.exp(kappa * group.log(np.linalg.solve(Xp, attitude)))

    def step(self, state: RegulatorState, y: np.ndarray, rate: np.ndarray, dt: float,
             attitude: Optional[np.ndarray] = None
             ) -> tuple[np.ndarray, RegulatorState, StepInfo]:
        """
        One control step.

        y: (nu, n) body measurements; rate: (k,) measured body velocity; dt: control period
        (s) until the next step; attitude: optional externally measured X (n, n) that
        replaces the gyro-propagated estimate.  Returns (command (k,), next state, info).

        This method is the numpy reference; for the SO(3) modes with fast=True,
        __post_init__ binds the compiled path (:meth:`_make_fast_step`) as the instance's
        ``step``, which falls back to this method for inputs the kernel refuses.
        """
        return self._numpy_step(state, y, rate, dt, attitude)

    def _make_fast_step(self) -> Callable:
        """
        Build the compiled path of :meth:`step` as a closure (the node's hot path).

        A call does only what the compiled step cannot: look up the constants of dt,
        allocate the next state's buffer and wrap it (the next state, its info and the
        command are views of that one buffer).  The argument types are checked by numba's
        dispatcher, in C: :func:`.jit.lock` has stopped it compiling for new types, so an
        input that is not a float64 C array (a list, an int array, a read-only or strided
        view) raises TypeError at once and takes :meth:`_converting_step`, as do a given
        attitude and a new dt; a shape the kernel refuses takes the numpy path, which
        raises the error.  With the JIT disabled every call takes :meth:`_converting_step`.
        """
        converting = self._converting_step
        if not jit.ENABLED:
            return converting
        per_dt, numpy_step = self._per_dt, self._numpy_step
        out_len, command = self._out_len, slice(self._info_off, self._info_off + 3)
        node_step, empty = kernels.node_step, np.empty
        new_state = functools.partial(_new, RegulatorState)
        new_info = functools.partial(_new, _KernelStepInfo)

        def fast_step(state: RegulatorState, y: np.ndarray, rate: np.ndarray, dt: float,
                      attitude: Optional[np.ndarray] = None
                      ) -> tuple[np.ndarray, RegulatorState, StepInfo]:
            consts = per_dt.get(dt)
            if consts is None or attitude is not None:
                return converting(state, y, rate, dt, attitude)
            out = empty(out_len)
            try:
                ok = node_step(consts, state._buf, y, rate, dt, out)
            except TypeError:           # no compiled step for these argument types
                return converting(state, y, rate, dt, attitude)
            if ok < 0:                  # shapes or state layout refused
                return numpy_step(state, y, rate, dt, attitude)
            new = new_state()
            new._buf = out
            info = new_info()
            info._buf = out
            return out[command], new, info

        return fast_step

    def _converting_step(self, state: RegulatorState, y: np.ndarray, rate: np.ndarray,
                         dt: float, attitude: Optional[np.ndarray] = None
                         ) -> tuple[np.ndarray, RegulatorState, StepInfo]:
        """
        :meth:`step` on the compiled kernel for any array-like inputs, converted first.

        y and rate become writable float64 C arrays and dt a float, the one argument type
        of ``kernels.node_step`` (locked to it after its first call, see
        :meth:`_make_fast_step`); an attitude takes ``node_step_ext``.
        """
        y = np.asarray(y, dtype=float)
        rate = np.asarray(rate, dtype=float)
        if y.ndim != 2 or rate.ndim != 1:
            return self._numpy_step(state, y, rate, dt, attitude)
        y, rate, dt = _kernel_array(y), _kernel_array(rate), float(dt)
        consts = self.kernel_constants(dt)
        out = np.empty(self._out_len)
        if attitude is None:
            ok = kernels.node_step(consts, state._buf, y, rate, dt, out)
            jit.lock(kernels.node_step)
        else:
            ok = kernels.node_step_ext(consts, state._buf, y, rate, dt,
                                       self._attitude_arg(attitude), _EMPTY, out)
        if ok < 0:
            return self._numpy_step(state, y, rate, dt, attitude)
        return _compiled_result(out)

    @staticmethod
    def _attitude_arg(attitude) -> np.ndarray:
        a = np.asarray(attitude, dtype=float)
        # a wrong shape makes the compiled step refuse (then the numpy path raises)
        return np.ascontiguousarray(a).ravel() if a.shape == (3, 3) else a.ravel()[:1]

    def _numpy_step(self, state: RegulatorState, y: np.ndarray, rate: np.ndarray, dt: float,
                    attitude: Optional[np.ndarray]
                    ) -> tuple[np.ndarray, RegulatorState, StepInfo]:
        """:meth:`step` on the batched numpy laws (the reference)."""
        cfg = self.config
        X = (self.propagate_attitude(state, rate, dt) if attitude is None
             else self.measured_attitude(state, np.asarray(attitude, dtype=float), rate, dt))
        exo = cfg.internal_model
        d_dot = None
        if cfg.mode == 'backstepping':
            out = so3_laws.backstepping_law(
                X, rate, y, state.delta, cfg.inertia, cfg.gains, exo, cfg.measurements,
                law=cfg.law, disturbance=state.disturbance if cfg.disturbance_estimate
                else None, k_gamma=cfg.k_gamma)
            command, delta_dot = out.torque, out.delta_dot
            rate_error, omega_c = out.rate_error, out.omega_c
            d_dot = out.disturbance_dot if cfg.disturbance_estimate else None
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
        innovate = not (saturated and cfg.anti_windup)
        disturbance = state.disturbance
        if d_dot is not None and innovate:
            # d_hat' = k_gamma Omega~ held over the period, bounded per axis
            lim = np.inf if cfg.disturbance_limit is None else cfg.disturbance_limit
            disturbance = np.clip(disturbance + dt * d_dot, -lim, lim)
        if not innovate:
            delta_next = exo.transition(dt) @ state.delta
        else:
            # delta' = S delta + b with b held over the period: exact ZOH discretisation.
            b = delta_dot - exo.S @ state.delta
            delta_next = exo.transition(dt) @ state.delta + exo.zoh_input_matrix(dt) @ b
        e = cfg.measurements.y_ref - y
        cost = 0.5 * float(np.einsum('i,ia,ia->', cfg.measurements.weights, e, e))
        next_state = state.replace(delta=delta_next, attitude=X,
                                   last_rate=np.array(rate, dtype=float),
                                   steps=state.steps + 1, last_command=raw,
                                   disturbance=disturbance)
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

    def hold(self, state: RegulatorState, rate: Optional[np.ndarray], dt: float
             ) -> tuple[np.ndarray, RegulatorState, StepInfo]:
        """
        Safe step: zero command, internal model propagated by its own dynamics only.

        delta+ = expm(S dt) delta (no innovation: since S is skew, |w - delta| is preserved,
        so the model neither learns from bad data nor drifts out of phase).  The attitude
        estimate is propagated with `rate` if it is valid (finite), else with the last rate.
        """
        if self._fast:
            r = np.full(3, np.nan) if rate is None else np.asarray(rate, dtype=float).ravel()
            out = np.empty(self._out_len)
            if kernels.node_hold(self.kernel_constants(float(dt)), state._buf, r, float(dt),
                                 out) >= 0:
                return _compiled_result(out)
        exo = self.config.internal_model
        valid_rate = rate is not None and bool(np.all(np.isfinite(rate)))
        use = np.array(rate, dtype=float) if valid_rate else state.last_rate
        X = state.attitude if use is None else self.propagate_attitude(state, use, dt)
        next_state = state.replace(delta=exo.transition(dt) @ state.delta, attitude=X,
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
        feed = np.concatenate([np.asarray(velocity, dtype=float).ravel(),
                               np.asarray(acceleration, dtype=float).ravel()])
        y_a, rate_a = np.asarray(y, dtype=float), np.asarray(rate, dtype=float)
        att = _EMPTY if attitude is None else self._attitude_arg(attitude)
        if self._fast and feed.shape == (6,) and y_a.ndim == 2 and rate_a.ndim == 1:
            out = np.empty(self._out_len)
            consts = self.kernel_constants(float(dt))
            if kernels.node_step_ext(consts, state._buf, y_a, rate_a, float(dt), att, feed,
                                     out) >= 0:
                return _compiled_result(out)
        cfg = self.config
        X = (self.propagate_attitude(state, rate, dt) if attitude is None
             else self.measured_attitude(state, np.asarray(attitude, dtype=float), rate, dt))
        raw, rate_error, omega_c = feedforward_law(cfg, X, rate, y, velocity, acceleration)
        raw = np.asarray(raw, dtype=float)
        if not np.all(np.isfinite(raw)):
            return self.hold(state, rate, dt)
        out, saturated = self._output(raw.tolist(), state.last_command)
        command = np.array(out)
        e = cfg.measurements.y_ref - y
        cost = 0.5 * float(np.einsum('i,ia,ia->', cfg.measurements.weights, e, e))
        next_state = state.replace(attitude=X, last_rate=np.array(rate, dtype=float),
                                   steps=state.steps + 1, last_command=raw)
        return command, next_state, StepInfo(cost, rate_error, omega_c, saturated=saturated)


#: Input keys of :func:`safe_step` besides the direction indices 0 .. nu-1.
RATE_KEY = 'imu'
ATTITUDE_KEY = 'attitude'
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


def estimator_attitude(q: Sequence[float], stamp_ns: int, rate: Sequence[float],
                       rate_stamp_ns: int) -> np.ndarray:
    """
    Return an estimator's attitude (3, 3) at the rate's stamp, from its quaternion.

    q (x, y, z, w) stamped stamp_ns (REP 145: the body frame's orientation in the world
    frame); the rate stamped rate_stamp_ns.  The same stamp (an Imu carries both): the
    quaternion's rotation (:func:`..lie.kernels.from_quaternion`, what the simulator
    computes); else propagated by the rate over the stamp difference, R exp((t_rate -
    t_q) Omega), so attitude and rate refer to one instant.
    """
    R = lie_kernels.from_quaternion(float(q[0]), float(q[1]), float(q[2]), float(q[3]))
    if stamp_ns != rate_stamp_ns:
        h = (rate_stamp_ns - stamp_ns) / 1e9
        R = lie_kernels.mul(R, lie_kernels.exp(h * float(rate[0]), h * float(rate[1]),
                                               h * float(rate[2])))
    return np.array(R).reshape(3, 3)


def safe_step(regulator: SampledRegulator, state: RegulatorState, selection: object,
              nu: int, dt: float, feedforward: bool = False,
              attitude: Optional[np.ndarray] = None
              ) -> tuple[np.ndarray, RegulatorState, StepInfo, str]:
    """
    Run one step on a gate's selection, or the safe hold; never raises on bad data.

    selection: an :class:`~.input_checks.Selection` with the directions under the keys
    0 .. nu-1, the rate under RATE_KEY (and, for the feedforward baseline, VELOCITY_KEY and
    ACCELERATION_KEY).  A selection that is not ok gives :meth:`SampledRegulator.hold`
    (zero command, internal model propagated without innovation) with the selection's
    reason; a law that raises or gives NaN/Inf also holds ('step_error',
    'law_nonfinite').  attitude: an estimator's attitude (3, 3) for this step (None: the
    gyro propagation).  The command returned is finite and within command_limit.
    Returns (command, next state, info, hold reason or '').
    """
    rate = selection.values.get(RATE_KEY)
    if selection.ok:
        try:
            y = np.array([selection.values[i] for i in range(nu)])
            if feedforward:
                command, nxt, info = regulator.step_feedforward(
                    state, y, rate, dt, selection.values[VELOCITY_KEY],
                    selection.values[ACCELERATION_KEY], attitude=attitude)
            else:
                command, nxt, info = regulator.step(state, y, rate, dt, attitude=attitude)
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
