"""
Finite-difference helpers: dL/dt along exact closed-loop curves (independent of the laws).

A curve through the state tangent to the closed-loop vector field is built from the plant,
exosystem and internal-model equations alone (X(h) = X expm(h U), X_d(h) = expm(h U_d) X_d,
w(h) = w + h S w, ...); the central difference of L along it equals dL/dt to O(h^2).
"""

import numpy as np
import scipy.linalg


def expm(A: np.ndarray) -> np.ndarray:
    """Matrix exponential by scipy (independent of the package's closed forms)."""
    return scipy.linalg.expm(A)


def central_difference(fun, h: float = 1e-5) -> float:
    """(f(h) - f(-h)) / 2h for a scalar function of the curve parameter."""
    return (fun(h) - fun(-h)) / (2.0 * h)


def random_rotation(rng: np.random.Generator) -> np.ndarray:
    """Uniform random rotation (QR of a Gaussian matrix with sign fix)."""
    q, r = np.linalg.qr(rng.normal(size=(3, 3)))
    q = q * np.sign(np.diag(r))
    if np.linalg.det(q) < 0:
        q[:, 0] = -q[:, 0]
    return q


def skew(v: np.ndarray) -> np.ndarray:
    """Return the paper's Omega_x, written out independently of lie.so3.hat."""
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])
