"""What each captor's own sensors say about itself, without GPS: odometry, gyro, barometer.

The truth goes in, the estimate comes out, one control tick at a time
(:class:`~vgswarm.config.OwnStateSpec` gives the standard deviations):

- velocity (body frame) from visual-inertial odometry: ``v + b + n``, the bias ``b`` a random
  walk (``velocity_bias_walk_mps`` per square root of a second), ``n`` white;
- yaw rate from the gyro: a constant bias drawn per captor plus white noise, so a heading
  integrated from it drifts;
- altitude from a barometer: a constant bias drawn per captor plus white noise;
- roll and pitch from the AHRS: a constant bias drawn per captor and axis plus white noise.

With every deviation zero it is the truth and draws nothing, so the ideal world's episodes
do not depend on it.
"""

from __future__ import annotations

import math

import numpy as np

from vgswarm.config import OwnStateSpec


class OwnStateSensors:
    """The own-state sensors of ``n`` captors, biases drawn from ``rng`` at construction."""

    def __init__(self, spec: OwnStateSpec, n: int, rng: np.random.Generator) -> None:
        self.spec = spec
        self.rng = rng
        self.exact = not any(spec.model_dump().values())
        self.velocity_bias = np.zeros((n, 3))
        self.yaw_rate_bias = np.zeros(n)
        self.altitude_bias = np.zeros(n)
        self.tilt_bias = np.zeros((n, 2))
        if not self.exact:
            self.yaw_rate_bias = rng.normal(0.0, math.radians(spec.yaw_rate_bias_dps), n)
            self.altitude_bias = rng.normal(0.0, spec.altitude_bias_m, n)
            self.tilt_bias = rng.normal(0.0, math.radians(spec.attitude_bias_deg), (n, 2))

    def read(
        self,
        velocity_body: np.ndarray,
        yaw_rate: np.ndarray,
        altitude: np.ndarray,
        tilt: np.ndarray,
        dt: float,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """The estimates of velocity ``(n, 3)``, yaw rate ``(n,)``, altitude ``(n,)`` and roll
        and pitch ``(n, 2)`` from their true values; ``dt`` is the time since the last
        reading."""
        if self.exact:
            return velocity_body, yaw_rate, altitude, tilt
        s, n = self.spec, len(yaw_rate)
        # One draw for the tick: the same numbers, in the same order, as a draw per reading
        # (a normal deviate is its standard deviation times a standard one).
        z = self.rng.standard_normal(n * (10 if s.attitude_noise_deg > 0 else 8))
        walk, noise = z[: 3 * n].reshape(n, 3), z[3 * n : 6 * n].reshape(n, 3)
        self.velocity_bias += s.velocity_bias_walk_mps * math.sqrt(dt) * walk
        velocity = velocity_body + self.velocity_bias + s.velocity_noise_mps * noise
        turn = yaw_rate + self.yaw_rate_bias + math.radians(s.yaw_rate_noise_dps) * z[6 * n : 7 * n]
        height = altitude + self.altitude_bias + s.altitude_noise_m * z[7 * n : 8 * n]
        attitude = tilt + self.tilt_bias
        if s.attitude_noise_deg > 0:
            attitude = attitude + math.radians(s.attitude_noise_deg) * z[8 * n :].reshape(n, 2)
        return velocity, turn, height, attitude
