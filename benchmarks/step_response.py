"""Velocity step response of every airframe preset, flown by its autopilot: rise time (10 to
90 %), overshoot, 5 % settling time, peak tilt and steady error, as a Markdown table.

    python benchmarks/step_response.py [--step 2.0] [--tau 0.3] [--accel 6.0]

The figures in docs/realism.md come from the defaults (the airsim profile's velocity response:
tau 0.3 s, 6 m/s^2).
"""

from __future__ import annotations

import argparse

import numpy as np

from vgswarm.config import VehicleSpec
from vgswarm.sim.airframes import PRESETS
from vgswarm.sim.vehicles import SoloFlight

DT = 0.005


def step_response(vehicle: VehicleSpec, step: float, seconds: float = 12.0) -> dict[str, float]:
    """Fly a forward velocity step of ``step`` m/s from hover; its response figures."""
    flight = SoloFlight(vehicle, DT, altitude_m=20.0)
    steps = round(seconds / DT)
    speed, tilt = np.empty(steps), np.empty(steps)
    for k in range(steps):
        flight.step((step, 0.0, 0.0))
        speed[k] = flight.bodies.velocity[0, 0]
        roll, pitch = flight.roll_pitch()
        tilt[k] = np.degrees(np.arccos(np.cos(roll) * np.cos(pitch)))
    t = np.arange(1, steps + 1) * DT
    outside = np.abs(speed - step) > 0.05 * step
    settle = t[np.nonzero(outside)[0][-1] + 1] if outside.any() else 0.0
    return {
        "rise_s": t[np.argmax(speed >= 0.9 * step)] - t[np.argmax(speed >= 0.1 * step)],
        "overshoot_pct": max(0.0, 100.0 * (speed.max() - step) / step),
        "settle_s": float(settle),
        "peak_tilt_deg": float(tilt.max()),
        "steady_error_pct": 100.0 * abs(speed[-1] - step) / step,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--step", type=float, default=2.0, help="velocity step (m/s)")
    parser.add_argument("--tau", type=float, default=0.3, help="velocity response tau_s (s)")
    parser.add_argument("--accel", type=float, default=6.0, help="max_accel_mps2")
    args = parser.parse_args()
    print(f"velocity step {args.step} m/s, tau_s {args.tau} s, max_accel_mps2 {args.accel}\n")
    print(
        "| preset | rise 10-90 % (s) | overshoot (%) | settling 5 % (s) | peak tilt (deg) "
        "| error after 12 s (%) |"
    )
    print("|---|---|---|---|---|---|")
    for name in PRESETS:
        vehicle = VehicleSpec(
            airframe=name,
            tau_s=args.tau,
            max_accel_mps2=args.accel,
            max_speed_mps=max(5.0, 2 * args.step),
        )
        r = step_response(vehicle, args.step)
        print(
            f"| {name} | {r['rise_s']:.2f} | {r['overshoot_pct']:.1f} | {r['settle_s']:.2f} "
            f"| {r['peak_tilt_deg']:.1f} | {r['steady_error_pct']:.1f} |"
        )


if __name__ == "__main__":
    main()
