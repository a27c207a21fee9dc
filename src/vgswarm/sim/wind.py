"""The air's velocity at each body, physics step by physics step: steady wind, Dryden
turbulence and discrete gusts.

Turbulence follows the MIL-F-8785C low-altitude Dryden forms (also in MIL-HDBK-1797): with
``h`` the flight altitude in feet (10 to 1000 ft), ``W20`` the wind speed at 20 ft (15, 30 or
45 knots for light, moderate and severe turbulence) and ``V`` the airspeed that carries the
frozen turbulence past the vehicle,

- scales: ``L_w = h``, ``L_u = L_v = h / (0.177 + 0.000823 h)^1.2``;
- intensities: ``sigma_w = 0.1 W20``, ``sigma_u = sigma_v = sigma_w / (0.177 + 0.000823 h)^0.4``;
- shaping filters, driven by white noise of unit one-sided spectral density:
  ``H_u(s) = sigma_u sqrt(2 L_u / (pi V)) / (1 + L_u s / V)`` and
  ``H_{v,w}(s) = sigma sqrt(L / (pi V)) (1 + sqrt(3) L s / V) / (1 + L s / V)^2``.

``u`` runs along the steady wind (world east when there is none), ``v`` across it, ``w`` up.
Each body flies through its own realisation (the bodies are metres apart, about the
turbulence's scale at a few metres' altitude). The filters are discretised with Tustin's
method (SciPy) and carry their state from tick to tick, so the wind is drawn as the episode
runs and costs no memory for long episodes.
"""

from __future__ import annotations

import math

import numpy as np
from scipy import signal

from vgswarm.config import WindSpec

KNOT_MPS = 0.514444
FOOT_M = 0.3048
WIND_AT_20_FT_KNOTS = {"light": 15.0, "moderate": 30.0, "severe": 45.0}


def dryden_filters(
    turbulence: str, altitude_m: float, airspeed_mps: float
) -> list[tuple[np.ndarray, np.ndarray]]:
    """Continuous shaping filters ``(numerator, denominator)`` for u, v and w."""
    h = min(max(altitude_m / FOOT_M, 10.0), 1000.0)
    spread = 0.177 + 0.000823 * h
    length_w = h * FOOT_M
    length_uv = h / spread**1.2 * FOOT_M
    sigma_w = 0.1 * WIND_AT_20_FT_KNOTS[turbulence] * KNOT_MPS
    sigma_uv = sigma_w / spread**0.4
    speed = airspeed_mps
    t_uv, t_w = length_uv / speed, length_w / speed
    along = (np.array([sigma_uv * math.sqrt(2.0 * length_uv / (math.pi * speed))]),
             np.array([t_uv, 1.0]))  # fmt: skip

    def second_order(sigma: float, length: float, t: float) -> tuple[np.ndarray, np.ndarray]:
        gain = sigma * math.sqrt(length / (math.pi * speed))
        return np.array([gain * math.sqrt(3.0) * t, gain]), np.array([t * t, 2.0 * t, 1.0])

    return [along, second_order(sigma_uv, length_uv, t_uv), second_order(sigma_w, length_w, t_w)]


class WindField:
    """The wind of ``spec`` at ``n_bodies`` bodies flying near ``altitude_m``, drawn from
    ``rng`` in physics steps of ``dt`` seconds by :meth:`next`."""

    def __init__(
        self,
        spec: WindSpec,
        n_bodies: int,
        dt: float,
        altitude_m: float,
        rng: np.random.Generator,
    ) -> None:
        self.spec = spec
        self.dt = float(dt)
        self.n_bodies = int(n_bodies)
        self.rng = rng
        self.steps = 0
        self.still = spec.turbulence == "none" and not spec.gusts and not any(spec.steady_mps)
        self._steady = np.asarray(spec.steady_mps, dtype=float)
        along = np.array([1.0, 0.0])  # east in still air
        if self._steady[:2].any():
            along = self._steady[:2] / float(np.hypot(*self._steady[:2]))
        # columns: the u (along), v (across) and w (up) directions in the world
        self._axes = np.array(
            [[along[0], -along[1], 0.0], [along[1], along[0], 0.0], [0.0, 0.0, 1.0]]
        )
        self._filters = []
        if spec.turbulence != "none":
            for num, den in dryden_filters(
                spec.turbulence, altitude_m, spec.turbulence_airspeed_mps
            ):
                b, a, _ = signal.cont2discrete((num, den), self.dt, method="bilinear")
                b, a = np.ravel(b), np.ravel(a)
                self._filters.append((b, a, np.zeros((max(len(a), len(b)) - 1, self.n_bodies))))

    def next(self, steps: int) -> np.ndarray:
        """The air's velocity ``(steps, n_bodies, 3)`` over the next ``steps`` physics steps."""
        out = np.empty((steps, self.n_bodies, 3))
        out[:] = self._steady
        if self.still:
            self.steps += steps
            return out
        if self._filters:
            local = np.empty((steps, self.n_bodies, 3))
            # white noise of unit one-sided density: variance pi / dt per sample
            # drawn step by step, so that the wind does not depend on how the steps are split
            noise = self.rng.normal(0.0, math.sqrt(math.pi / self.dt), (steps, self.n_bodies, 3))
            for axis, (b, a, state) in enumerate(self._filters):
                local[:, :, axis], state[:] = signal.lfilter(
                    b, a, noise[:, :, axis], axis=0, zi=state
                )
            out += local @ self._axes.T
        if self.spec.gusts:
            t = (self.steps + np.arange(steps)) * self.dt
            for gust in self.spec.gusts:
                phase = np.clip((t - gust.start_s) / gust.duration_s, 0.0, 1.0)
                shape = 0.5 * (1.0 - np.cos(2.0 * np.pi * phase))
                out += shape[:, None, None] * np.asarray(gust.velocity_mps)
        self.steps += steps
        return out
