"""
Sampled-data components of the loop: reference generator and plant, as pure steps.

The same objects run in the sampled simulator (:mod:`.closed_loop`) and inside the ROS
nodes (exosystem_node, plant_node), so a lockstep ROS run reproduces the simulator exactly.
"""

from dataclasses import dataclass, replace
import math
from typing import Optional

import numpy as np

from ..config import PlantConfig
from ..control.exosystem import Exosystem
from ..lie import jit
from ..lie.base import MatrixLieGroup
from . import kernels
from .plants import RigidBody, step_kinematic, step_rigid_body

_NO_INERTIA = np.eye(3).ravel()
_GAUSS = (0.5 - math.sqrt(3.0) / 6.0, 0.5 + math.sqrt(3.0) / 6.0)


@dataclass(frozen=True)
class ReferenceState:
    """Exosystem state at time t: X_d (n, n) and w (m,)."""

    t: float
    X_d: np.ndarray
    w: np.ndarray


@dataclass(frozen=True, eq=False)
class ReferenceGenerator:
    """
    Exosystem (eq. ExoSystem) X_d' = mrp(C w) X_d, w' = S w, propagated exactly in w.

    X_d is advanced by the 4th-order Magnus integrator with w evaluated exactly at the two
    Gauss nodes (w(t) = expm(S t) w0): X_d stays in the group to round-off.
    """

    exo: Exosystem
    group: MatrixLieGroup
    y_ring: np.ndarray
    substeps: int = 1

    def initial_state(self, X_d0: np.ndarray, t0: float = 0.0) -> ReferenceState:
        """State at t0 with X_d(t0) = X_d0 and w(t0) = w0 of the exosystem."""
        return ReferenceState(float(t0), np.array(X_d0, dtype=float), self.exo.w0.copy())

    def __post_init__(self) -> None:
        """Pick the compiled path for SO(3) (the per-sample hot path of the exosystem node)."""
        object.__setattr__(self, '_so3', self.group.name == 'SO3'
                           and self.exo.velocity_dim == 3)
        object.__setattr__(self, '_per_dt', {})

    def warm_up(self, X_d0: np.ndarray, dt: float) -> float:
        """Compile or load the reference kernel (one step from X_d0); return the time in s."""
        return jit.timed(lambda: self.advance(self.initial_state(X_d0), float(dt)))

    def magnus_matrices(self, h: float) -> tuple:
        """Return [C Phi(c1 h); C Phi(c2 h); Phi(h)] (6 + m, m) for one Magnus step; cached."""
        mats = self._per_dt.get(h)
        if mats is None:
            exo = self.exo
            if len(self._per_dt) > 64:      # real-time callers jitter dt: stay bounded
                self._per_dt.clear()
            mats = self._per_dt[h] = np.vstack([exo.C @ exo.transition(_GAUSS[0] * h),
                                                exo.C @ exo.transition(_GAUSS[1] * h),
                                                exo.transition(h)])
        return mats

    def advance(self, state: ReferenceState, dt: float) -> ReferenceState:
        """Advance by dt (s) in `substeps` Magnus-4 steps."""
        g, exo = self.group, self.exo
        h = dt / self.substeps
        X_d, w = state.X_d, state.w
        if self._so3:
            # The compiled Magnus step (sim.kernels), the exosystem node's hot path.
            X_n, w_n = np.empty((3, 3)), np.empty(w.shape[0])
            kernels.reference_advance(np.ascontiguousarray(X_d, dtype=float).reshape(9),
                                      np.ascontiguousarray(w, dtype=float),
                                      self.magnus_matrices(h), h, self.substeps,
                                      X_n.reshape(9), w_n)
            return ReferenceState(state.t + dt, X_n, w_n)
        phi1, phi2, phi = (exo.transition(c * h) for c in (*_GAUSS, 1.0))
        for _ in range(self.substeps):
            A1 = g.hat(exo.velocity(phi1 @ w))
            A2 = g.hat(exo.velocity(phi2 @ w))
            omega = 0.5 * h * (A1 + A2) + (math.sqrt(3.0) / 12.0) * h * h * (A2 @ A1 - A1 @ A2)
            X_d = g.exp(g.vee(omega)) @ X_d
            w = phi @ w
        return ReferenceState(state.t + dt, X_d, w)

    def directions(self, state: ReferenceState) -> np.ndarray:
        """Inertial reference directions X_d y°_i, (nu, n)."""
        return self.y_ring @ state.X_d.T

    def velocity(self, state: ReferenceState) -> np.ndarray:
        """Inertial reference velocity vrp(U_d) = C w, (k,)."""
        return self.exo.velocity(state.w)


@dataclass(frozen=True)
class PlantState:
    """
    Plant state at time t: X (n, n) and body velocity (k,) (rigid body: Omega).

    For a kinematic plant `rate` is the velocity applied over the last period (what a
    velocity-controlled vehicle reports), zero before the first command.
    """

    t: float
    X: np.ndarray
    rate: np.ndarray


@dataclass(frozen=True, eq=False)
class SampledPlant:
    """
    Plant held at a zero-order-hold command between samples (rigid body or kinematic).

    ``kernel_inertia``: (J, J^-1) as the compiled plant step reads them (9 floats each,
    row-major; identities for a kinematic plant), shared by the plant node and the sampled
    simulator so that both step the same numbers.
    """

    config: PlantConfig
    group: MatrixLieGroup

    def __post_init__(self) -> None:
        """Precompute the rigid body (validates the inertia)."""
        body = RigidBody(self.config.inertia) if self.config.model == 'rigid_body' else None
        object.__setattr__(self, 'body', body)
        # SO(3): the compiled steps of sim.kernels (one vehicle per call, the plant node's
        # hot path).
        object.__setattr__(self, '_so3', self.group.name == 'SO3')
        d = np.asarray(self.config.disturbance_torque, dtype=float)
        object.__setattr__(self, '_disturbed', bool(np.any(d != 0.0)))
        object.__setattr__(self, '_disturbance', d.tolist())
        object.__setattr__(self, 'kernel_inertia', (_NO_INERTIA, _NO_INERTIA) if body is None
                           else (np.ascontiguousarray(body.J.ravel(), dtype=float),
                                 np.ascontiguousarray(body.J_inv.ravel(), dtype=float)))

    def warm_up(self, dt: float) -> float:
        """Compile or load the plant's kernels (a measurement and a step); time in s."""
        state = self.initial_state()
        n = self.group.matrix_dim

        def run() -> None:
            self.measure_lists(state, np.eye(n)[:2].tolist())
            self.advance(state, np.zeros(self.group.tangent_dim), float(dt))
        return jit.timed(run)

    def initial_state(self, t0: float = 0.0) -> PlantState:
        """State at t0 from the configuration."""
        rate = (np.array(self.config.initial_rate, dtype=float)
                if self.config.model == 'rigid_body' else np.zeros(self.group.tangent_dim))
        return PlantState(float(t0), np.array(self.config.initial_pose, dtype=float), rate)

    def measure(self, state: PlantState, inertial_directions: np.ndarray,
                rng: Optional[np.random.Generator] = None) -> tuple[np.ndarray, np.ndarray]:
        """
        Body measurements y_i = X^-1 (X_d y°_i) and the measured rate, with noise.

        inertial_directions: (nu, n); returns (y (nu, n), rate (k,)).  Noise (if the config
        has any) is drawn from `rng`.
        """
        if self._so3:
            y = self._body_directions(state, inertial_directions)
        else:
            y = np.linalg.solve(state.X, np.asarray(inertial_directions, dtype=float).T).T
        cfg = self.config
        if rng is not None and cfg.direction_noise_std > 0.0:
            y = y + cfg.direction_noise_std * rng.standard_normal(y.shape)
        return y, self.measure_rate(state, rng)

    def measure_rate(self, state: PlantState,
                     rng: Optional[np.random.Generator] = None) -> np.ndarray:
        """Return the measured rate: the body rate plus the white gyro noise (if any)."""
        cfg = self.config
        if rng is not None and cfg.rate_noise_std > 0.0:
            return state.rate + cfg.rate_noise_std * rng.standard_normal(state.rate.shape)
        return state.rate

    @staticmethod
    def _body_directions(state: PlantState, inertial) -> np.ndarray:
        """Return R^T d for each inertial direction d (SO(3)), (nu, 3)."""
        # the kernels' own R^T d (sim.kernels.body_frame), so the nodes' measurements equal
        # the sampled simulator's bit for bit
        d = np.ascontiguousarray(inertial, dtype=float)
        out = np.empty(d.shape)
        kernels.body_frame(np.ascontiguousarray(state.X, dtype=float).reshape(9), d, out)
        return out

    def measure_lists(self, state: PlantState, inertial_directions: list,
                      rng: Optional[np.random.Generator] = None) -> tuple[list, list]:
        """
        Return :meth:`measure` as nested float lists (the plant node's per-sample path).

        inertial_directions: nu lists of n floats.  Without noise on SO(3) no numpy call.
        """
        cfg = self.config
        noisy = rng is not None and (cfg.direction_noise_std > 0.0 or cfg.rate_noise_std > 0.0)
        if self._so3 and not noisy:
            return (self._body_directions(state, inertial_directions).tolist(),
                    state.rate.tolist())
        y, rate = self.measure(state, np.array(inertial_directions, dtype=float), rng)
        return y.tolist(), rate.tolist()

    def advance(self, state: PlantState, command: np.ndarray, dt: float) -> PlantState:
        """
        Apply `command` (torque or body velocity, (k,)) held over dt (s).

        A rigid body feels the command plus the configured disturbance_torque (a constant
        body-frame torque: centre-of-gravity offset, motor mismatch).
        """
        v = (command.tolist() if isinstance(command, np.ndarray) else
             list(command) if isinstance(command, (list, tuple)) else None)
        if self.body is not None and self._disturbed:
            if v is not None and len(v) == 3:
                v = [c + d for c, d in zip(v, self._disturbance)]
            command = np.asarray(command, dtype=float) + self.config.disturbance_torque
        if self._so3 and v is not None and len(v) == 3 and state.X.shape == (3, 3) and \
                all(type(c) is float for c in v):
            # Compiled path; anything non-finite takes the checked numpy path (which raises).
            rate = state.rate.tolist()
            if len(rate) == 3 and math.isfinite(sum(v) + sum(rate) + dt) and dt > 0.0:
                X_n, rate_n = np.empty((3, 3)), np.empty(3)
                kernels.plant_step(np.ascontiguousarray(state.X, dtype=float).reshape(9),
                                   np.array(rate), np.array(v), float(dt), *self.kernel_inertia,
                                   self.config.substeps, self.body is not None,
                                   X_n.reshape(9), rate_n)
                return PlantState(state.t + dt, X_n, rate_n)
        if self.body is not None:
            R, rate = step_rigid_body(state.X, state.rate, command, dt, self.body,
                                      substeps=self.config.substeps)
            return PlantState(state.t + dt, R, rate)
        X = step_kinematic(state.X, command, dt, self.group)
        return replace(state, t=state.t + dt, X=X, rate=np.array(command, dtype=float))
