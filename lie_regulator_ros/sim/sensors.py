"""
The vehicle's sensor errors: gyro bias (constant plus random walk) and estimator attitude.

A real vehicle measures its rate with a biased gyro and knows its attitude through an
estimator (an EKF or AHRS: e.g. MAVROS ``imu/data``).  :class:`SensorErrors` draws the
error processes of :class:`~lie_regulator_ros.config.PlantConfig`, seeded, at the IMU
rate (imu_rate_multiple samples per control period; sample s at t = s dt / K):

* gyro bias b_s = b_0 + q_b sqrt(h) sum_{r <= s} n_r (b_0 = gyro_bias, q_b =
  gyro_bias_random_walk, h = dt / K, n_r standard normal);
* the estimator attitude R_est = R exp(eps_s), with eps_s = q_e sqrt(h) sum_{r <= s} m_r +
  sigma_e u_s: a slow random walk (estimator_attitude_drift) plus white noise
  (estimator_attitude_noise);
* the rate offset of what the regulator receives on ``imu``: the bias b_s for a vehicle
  without an estimator (the raw gyro), the estimator's residual bias otherwise.

The white gyro noise (rate_noise_std) and the direction noise keep their own stream (the
plant's noise_seed generator, :meth:`.components.SampledPlant.measure`); these errors use
a second stream of the same seed, so adding them changes no earlier draw.  The same
object serves the sampled simulator (a chunk of periods per call) and the plant node (one
period per call): both draw the same numbers for a seed.  The kernels apply them
(:func:`.kernels.imu_sample`).
"""

import math

import numpy as np

from ..config import PlantConfig
from . import kernels

#: Second stream of the plant's noise_seed (the first is the measurement noise).
SENSOR_STREAM = 1
#: Normals per IMU sample: bias increment (3), attitude drift increment (3), white (3).
DRAWS = 9


class SensorErrors:
    """The seeded error processes of one vehicle's IMU and estimator (module docstring)."""

    def __init__(self, cfg: PlantConfig, dt: float) -> None:
        """Start at sample 0 of a control period dt (s)."""
        self.cfg = cfg
        self.per_period = int(cfg.imu_rate_multiple)
        h = dt / self.per_period
        self._rng = np.random.default_rng([cfg.noise_seed, SENSOR_STREAM])
        self._q_bias = cfg.gyro_bias_random_walk * math.sqrt(h)
        self._q_drift = cfg.estimator_attitude_drift * math.sqrt(h)
        self._bias = np.asarray(cfg.gyro_bias, dtype=float).copy()
        self._drift = np.zeros(3)
        self._next = 0                      # next IMU sample index to draw

    @property
    def active(self) -> bool:
        """Return whether the errors change anything (else the loop skips them)."""
        return self.cfg.has_sensor_errors

    def samples(self, count: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """
        Return (bias, eps, residual) of the next `count` IMU samples, each (count, 3).

        bias: the raw gyro's bias b_s; eps: the estimator attitude error (rotation
        vector); residual: the estimator rate's residual bias (constant).  Every sample
        draws the same normals whatever is configured, so the stream does not depend on it.
        """
        z = self._rng.standard_normal((count, DRAWS))
        # running sums from the last value: the same additions whatever the call sizes
        bias = np.cumsum(np.vstack([self._bias, self._q_bias * z[:, 0:3]]), axis=0)[1:]
        drift = np.cumsum(np.vstack([self._drift, self._q_drift * z[:, 3:6]]), axis=0)[1:]
        if count:
            self._bias, self._drift = bias[-1].copy(), drift[-1].copy()
        self._next += count
        eps = drift + self.cfg.estimator_attitude_noise * z[:, 6:9]
        residual = np.broadcast_to(np.asarray(self.cfg.estimator_rate_bias, dtype=float),
                                   (count, 3))
        return bias, eps, np.ascontiguousarray(residual)

    def next_sample(self) -> tuple[np.ndarray, np.ndarray]:
        """Return (bias, eps) of the next IMU sample, (3,) each (eps zero without estimator)."""
        bias, eps, _ = self.samples(1)
        return bias[0], (eps[0] if self.cfg.estimator else np.zeros(3))

    def rate_offset(self, bias: np.ndarray) -> np.ndarray:
        """
        Return what the ``imu`` rate carries besides Omega and the white noise, (count, 3).

        The gyro bias (a vehicle without an estimator: the raw gyro), or the estimator's
        residual bias (its bias-corrected rate).
        """
        if self.cfg.estimator:
            return np.ascontiguousarray(np.broadcast_to(
                np.asarray(self.cfg.estimator_rate_bias, dtype=float), bias.shape))
        return bias

    def periods(self, count: int) -> tuple[np.ndarray, np.ndarray]:
        """
        Return (bias, eps) at the next `count` control instants, each (count, 3).

        The control instant k is IMU sample k K (the samples between are drawn and, in the
        lockstep loop and the simulator, not sent).  bias: the raw gyro's bias; eps: the
        estimator attitude error, zeros without an estimator.
        """
        K = self.per_period
        # sample indices of the control instants among the draws of this call
        if self._next == 0:
            n = 1 + (count - 1) * K if count else 0
            picks = np.arange(count) * K
        else:
            n = count * K
            picks = np.arange(1, count + 1) * K - 1
        bias, eps, _ = self.samples(n)
        if not self.cfg.estimator:
            eps = np.zeros_like(eps)
        return np.ascontiguousarray(bias[picks]), np.ascontiguousarray(eps[picks])

    def imu(self, X: np.ndarray, rate: list, control_instant: bool) -> tuple[list, list, list]:
        """
        Return what one IMU sample reports: (imu rate, estimate q (x, y, z, w), raw rate).

        X: the attitude (3, 3); rate: the body rate with the white gyro noise;
        control_instant: the sample of a control period (:meth:`periods`, the simulator's
        draws), else the next IMU sample.  The imu rate carries :meth:`rate_offset`, the
        raw one the bias; applied by the simulator's kernel (``kernels.plant_sense``).
        """
        bias, eps = (v[0] for v in self.periods(1)) if control_instant else self.next_sample()
        x = np.ascontiguousarray(X, dtype=float).reshape(9)
        r, zero = np.array(rate, dtype=float), np.zeros(3)
        out, q, raw = np.empty(3), np.empty(4), np.empty(3)
        kernels.plant_sense(x, r, zero, self.rate_offset(bias[None])[0], eps, out, q)
        kernels.plant_sense(x, r, zero, bias, eps, raw, np.empty(4))
        return out.tolist(), q.tolist(), raw.tolist()
