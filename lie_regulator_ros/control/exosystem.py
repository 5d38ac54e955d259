"""
Exosystem of the paper, eq. (ExoSystem): X_d' = mrp(C w) X_d, w' = S w.

The builder :func:`harmonic_exosystem` produces an internal model whose S and C depend only
on the frequencies (what the regulator is assumed to know), while the amplitudes and phases
live in w(0) (what it has to learn).  For each frequency f and each velocity axis j the state
holds the pair (c, s) = A_j (cos(f t + phi_j), sin(f t + phi_j)), so the velocity component
A_j cos(f t + phi_j) is read by C from c.
"""

from dataclasses import dataclass, field
from typing import Optional, Sequence

import numpy as np
import scipy.linalg


@dataclass(frozen=True)
class Harmonic:
    """
    One harmonic of the reference velocity: amplitude * cos(frequency t + phase).

    frequency: rad/s (>= 0); amplitude: (k,) per velocity axis; phase: rad, scalar or (k,).
    """

    frequency: float
    amplitude: Sequence[float]
    phase: float | Sequence[float] = 0.0


@dataclass(frozen=True, eq=False)
class Exosystem:
    """
    Linear exosystem w' = S w with velocity vrp(U_d) = C w (eq. ExoSystem).

    S: (m, m) skew-symmetric; C: (k, m); w0: (m,) initial state w(0).
    """

    S: np.ndarray
    C: np.ndarray
    w0: np.ndarray
    _cache: dict = field(default_factory=dict, repr=False, compare=False)

    def __post_init__(self) -> None:
        """Validate shapes and skew-symmetry of S."""
        S = np.asarray(self.S, dtype=float)
        C = np.asarray(self.C, dtype=float)
        w0 = np.asarray(self.w0, dtype=float)
        if S.ndim != 2 or S.shape[0] != S.shape[1]:
            raise ValueError(f'S: expected a square (m, m) matrix, got shape {S.shape}')
        m = S.shape[0]
        if C.ndim != 2 or C.shape[1] != m:
            raise ValueError(f'C: expected shape (k, {m}) to match S, got {C.shape}')
        if w0.shape != (m,):
            raise ValueError(f'w0: expected shape ({m},) to match S, got {w0.shape}')
        for name, arr in (('S', S), ('C', C), ('w0', w0)):
            if not np.all(np.isfinite(arr)):
                raise ValueError(f'{name}: contains NaN or Inf')
        asym = float(np.max(np.abs(S + S.T))) if m else 0.0
        if asym > 1e-12 * max(1.0, float(np.max(np.abs(S))) if m else 1.0):
            raise ValueError(
                f'S: must be skew-symmetric (S = -S^T, paper eq. ExoSystem); '
                f'max |S + S^T| = {asym:.3e}')
        object.__setattr__(self, 'S', S)
        object.__setattr__(self, 'C', C)
        object.__setattr__(self, 'w0', w0)
        # Contiguous transposes: a strided operand sends small batched products through a
        # much slower BLAS path.
        object.__setattr__(self, 'S_T', np.ascontiguousarray(S.T))
        object.__setattr__(self, 'C_T', np.ascontiguousarray(C.T))

    @property
    def state_dim(self) -> int:
        """Dimension m of w."""
        return self.S.shape[0]

    @property
    def velocity_dim(self) -> int:
        """Dimension k of vrp(U_d) = C w."""
        return self.C.shape[0]

    def velocity(self, w: np.ndarray) -> np.ndarray:
        """Inertial velocity vrp(U_d) = C w; w (..., m) -> (..., k)."""
        return w @ self.C_T

    def _spectrum(self) -> tuple[np.ndarray, np.ndarray]:
        """Return (mu, U) with i S = U diag(mu) U^H (Hermitian, so U is unitary)."""
        spec = self._cache.get('spectrum')
        if spec is None:
            spec = self._cache['spectrum'] = np.linalg.eigh(1j * self.S)
        return spec

    def _cached(self, key: tuple, build) -> np.ndarray:
        # Real-time callers use many slightly different dt: keep the cache bounded.
        value = self._cache.get(key)
        if value is None:
            if len(self._cache) > 64:
                spectrum = self._cache.get('spectrum')
                self._cache.clear()
                if spectrum is not None:
                    self._cache['spectrum'] = spectrum
            value = self._cache[key] = build()
        return value

    def transition(self, dt: float) -> np.ndarray:
        """
        Return the exact transition matrix Phi = expm(S dt), (m, m); cached per dt.

        Computed in closed form from the spectrum of the skew S (S = U diag(-i mu) U^H):
        Phi = Re(U diag(exp(-i mu dt)) U^H), cheaper than a Pade expm.
        """
        def build() -> np.ndarray:
            mu, U = self._spectrum()
            return ((U * np.exp(-1j * mu * dt)) @ U.conj().T).real
        return self._cached(('phi', float(dt)), build)

    def zoh_input_matrix(self, dt: float) -> np.ndarray:
        """
        Return Psi = int_0^dt expm(S tau) d tau, (m, m): exact zero-order-hold input gain.

        Psi = Re(U diag(f(mu)) U^H) with f = (exp(-i mu dt) - 1) / (-i mu), f = dt at mu = 0.
        """
        def build() -> np.ndarray:
            mu, U = self._spectrum()
            lam = -1j * mu
            small = np.abs(mu) * dt < 1e-8
            f = np.where(small, dt + lam * dt * dt / 2.0,
                         np.expm1(lam * dt) / np.where(small, 1.0, lam))
            return ((U * f) @ U.conj().T).real
        return self._cached(('psi', float(dt)), build)

    def state_at(self, t: float | np.ndarray) -> np.ndarray:
        """Exact w(t) = expm(S t) w0; t scalar or (T,) -> (m,) or (T, m)."""
        t_arr = np.asarray(t, dtype=float)
        if t_arr.ndim == 0:
            return scipy.linalg.expm(self.S * float(t_arr)) @ self.w0
        return np.stack([scipy.linalg.expm(self.S * ti) @ self.w0 for ti in t_arr])


def harmonic_exosystem(harmonics: Sequence[Harmonic], velocity_dim: int,
                       constant: Optional[Sequence[float]] = None,
                       include_constant: Optional[bool] = None) -> Exosystem:
    """
    Build S, C, w(0) of eq. (ExoSystem) from a list of harmonics plus a constant term.

    Returns an Exosystem with m = 2 k n_harmonics (+ k with a constant term).  S and C depend
    only on the frequencies (and on whether a constant term is modelled); amplitudes, phases
    and the constant value go into w0.
    """
    k = int(velocity_dim)
    if k <= 0:
        raise ValueError(f'velocity_dim: must be a positive integer, got {velocity_dim}')
    if include_constant is None:
        include_constant = constant is not None
    # Harmonics of equal frequency are summed as phasors: a repeated mode would make the
    # internal model non-observable (w - delta could not converge).
    phasors: dict[float, np.ndarray] = {}
    for idx, h in enumerate(harmonics):
        f = float(h.frequency)
        if not np.isfinite(f) or f <= 0.0:
            raise ValueError(
                f'harmonics[{idx}].frequency: must be finite and > 0 rad/s (use the constant '
                f'term for frequency 0), got {f}')
        amp = np.asarray(h.amplitude, dtype=float).reshape(-1)
        if amp.shape != (k,):
            raise ValueError(
                f'harmonics[{idx}].amplitude: expected {k} values (one per velocity axis), '
                f'got {amp.size}')
        phase = np.broadcast_to(np.asarray(h.phase, dtype=float), (k,))
        if not (np.all(np.isfinite(amp)) and np.all(np.isfinite(phase))):
            raise ValueError(f'harmonics[{idx}]: amplitude and phase must be finite')
        phasors[f] = phasors.get(f, np.zeros(k, dtype=complex)) + amp * np.exp(1j * phase)
    blocks_S = []
    blocks_C = []
    w0 = []
    for f in sorted(phasors):
        for j in range(k):
            blocks_S.append(np.array([[0.0, -f], [f, 0.0]]))
            c_row = np.zeros((k, 2))
            c_row[j, 0] = 1.0
            blocks_C.append(c_row)
            w0.extend([phasors[f][j].real, phasors[f][j].imag])
    if include_constant:
        c = np.zeros(k) if constant is None else np.asarray(constant, dtype=float).reshape(-1)
        if c.shape != (k,) or not np.all(np.isfinite(c)):
            raise ValueError(f'constant: expected {k} finite values, got {np.asarray(constant)}')
        blocks_S.append(np.zeros((k, k)))
        blocks_C.append(np.eye(k))
        w0.extend(c.tolist())
    if not blocks_S:
        raise ValueError('harmonics: need at least one harmonic or a constant term')
    S = scipy.linalg.block_diag(*blocks_S)
    C = np.concatenate(blocks_C, axis=1)
    return Exosystem(S=S, C=C, w0=np.asarray(w0, dtype=float))


def constant_velocity_model(velocity_dim: int) -> Exosystem:
    """Build the internal model of the ACC15 PI regulator: S = 0, C = I (constant velocity)."""
    k = int(velocity_dim)
    return Exosystem(S=np.zeros((k, k)), C=np.eye(k), w0=np.zeros(k))


def paper_harmonics() -> list[Harmonic]:
    """Section 5 reference velocity: Omega_d(t) = (cos t, 2 cos 5t, 3 cos 7t) rad/s."""
    return [Harmonic(1.0, (1.0, 0.0, 0.0)), Harmonic(5.0, (0.0, 2.0, 0.0)),
            Harmonic(7.0, (0.0, 0.0, 3.0))]
