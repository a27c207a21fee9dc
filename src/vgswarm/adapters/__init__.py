"""Adapters that fly vgswarm controllers outside the built-in simulator.

* :mod:`vgswarm.adapters.airsim`: a Cosys-AirSim server (four camera images per captor in,
  body-frame velocity commands out, the simulation stepped in lock-step), over the msgpack-RPC
  client of :mod:`vgswarm.adapters.rpc` (needs ``msgpack``: the ``airsim`` extra). See
  docs/airsim.md.
* :mod:`vgswarm.adapters.px4`: PX4 autopilots in offboard velocity control over MAVLink with
  ``pymavlink`` (the ``px4`` extra): arming, OFFBOARD mode, setpoint streaming, telemetry as own
  motion, hold on perception loss. See docs/px4.md.
* :mod:`vgswarm.adapters.common`: frames (vgswarm body frame <-> FRD <-> NED) and odometry.
* :mod:`vgswarm.adapters.fakes`: fake peers speaking the real protocols (a msgpack-RPC AirSim
  server in a separate process, a pymavlink PX4), used by the tests.

Nothing here is imported by the rest of vgswarm; each module imports its optional dependency
when it is used, so ``import vgswarm.adapters`` always works.
"""
