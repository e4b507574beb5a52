"""The firmware's position-loop control laws (100 Hz), batched and pure.

Modelled on crazyflie-firmware ``src/modules/src/controller/position_controller_pid.c`` (default
PID gains in its ``pidInit`` tables), simplified:

- Height hold (zdistance and hover setpoints): z position P -> vz setpoint limited to
  +-vz_max; vz PI -> thrust = thrust_base + thrust_scale * out, clamped to
  [thrust_min, thrust_max]. The firmware's defaults: pidZ kp 2 (its ki 0.5 is left out: the
  vz integrator already removes the steady-state error), pidVZ kp 25 ki 15, thrustScale 1000,
  thrustMin 20000, thrust up to UINT16_MAX, zVelMax 1 m/s x velMaxOverhead 1.1. The
  firmware's thrustBase (36000) is tuned for the bare 27 g drone; here it defaults to the hover
  PWM of DroneParams (about 41,360 for 32.5 g), so the integrator starts at the right place.
- Hover velocity (hover setpoints): body-frame vx, vy PI -> pitch, roll setpoints, limited to
  +-20 deg (firmware pidVX/pidVY kp 25, ki 1 in deg per m/s, rLimit = pLimit = 20 deg).

Sign conventions as in dynamics.py: positive pitch accelerates +x (body), positive roll -y.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from .dynamics import DroneParams


def _default_base() -> float:
    return round(DroneParams().hover_pwm(), 1)


@dataclass(frozen=True)
class HeightHoldGains:
    """Gains of the height hold. Units: kp_z 1/s; kp_vz PWM-out units per (m/s) before
    thrust_scale (out = kp_vz * err + ki_vz * integral); thrusts in PWM 0..65535."""

    kp_z: float = 2.0  # (m/s) per m
    # limit of the vz setpoint: the firmware's pidZ output limit, zVelMax 1 m/s times its
    # velMaxOverhead 1.1 (position_controller_pid.c; it was 1.0 here before it was measured)
    vz_max_m_s: float = 1.1
    kp_vz: float = 25.0  # out per (m/s)
    ki_vz: float = 15.0  # out per m (integral of the vz error)
    vz_integ_limit_m: float = 1.0  # anti-windup clamp of the vz integral
    thrust_scale: float = 1000.0  # PWM per unit of out
    thrust_base: float = field(default_factory=_default_base)  # PWM, ~ hover
    thrust_min: float = 20000.0
    # the position loop saturates at UINT16_MAX (velocityController); 60000 is the RPYT
    # commander's limit of a pilot's thrust, not the height hold's (it was 60000 here)
    thrust_max: float = 65535.0


@dataclass(frozen=True)
class HoverVelocityGains:
    """Gains of the body-frame velocity loop of hover setpoints (rad per m/s, rad per m)."""

    kp: float = math.radians(25.0)
    ki: float = math.radians(1.0)
    integ_limit_m: float = 5.0
    tilt_limit_rad: float = math.radians(20.0)


def height_hold(z_m, vz_m_s, z_target_m, integ, gains: HeightHoldGains, dt_s: float):
    """One 100 Hz step of the height hold: arrays [N] -> (thrust_pwm [N], new_integ [N])."""
    g = gains
    vz_sp = np.clip(g.kp_z * (z_target_m - z_m), -g.vz_max_m_s, g.vz_max_m_s)
    return vz_hold(vz_m_s, vz_sp, integ, g, dt_s)


def vz_hold(vz_m_s, vz_sp_m_s, integ, gains: HeightHoldGains, dt_s: float):
    """The vertical-speed PI of the height hold alone (velocity setpoints: vz given, not z):
    arrays [N] -> (thrust_pwm [N], new_integ [N])."""
    g = gains
    err = vz_sp_m_s - vz_m_s
    integ1 = np.clip(integ + err * dt_s, -g.vz_integ_limit_m, g.vz_integ_limit_m)
    out = g.kp_vz * err + g.ki_vz * integ1
    thrust = np.clip(g.thrust_base + g.thrust_scale * out, g.thrust_min, g.thrust_max)
    return thrust, integ1


def hover_velocity(vx_body_m_s, vy_body_m_s, vx_sp, vy_sp, integ_xy, gains: HoverVelocityGains, dt_s: float):
    """One 100 Hz step of the velocity loop: body-frame velocities and setpoints [N], integ_xy [N, 2]
    -> (roll_sp_rad [N], pitch_sp_rad [N], new_integ_xy [N, 2])."""
    g = gains
    ex = np.asarray(vx_sp - vx_body_m_s, dtype=np.float64)
    ey = np.asarray(vy_sp - vy_body_m_s, dtype=np.float64)
    err = np.stack(np.broadcast_arrays(ex, ey), axis=-1)
    integ1 = np.clip(integ_xy + err * dt_s, -g.integ_limit_m, g.integ_limit_m)
    out = np.clip(g.kp * err + g.ki * integ1, -g.tilt_limit_rad, g.tilt_limit_rad)
    pitch = out[..., 0]  # forward velocity error -> nose down (+pitch) -> +x
    roll = -out[..., 1]  # leftward (+y) velocity error -> negative roll -> +y
    return roll, pitch, integ1


def _clip(v: float, lo: float, hi: float) -> float:
    return min(max(v, lo), hi)


def height_hold_one(z_m: float, vz_m_s: float, z_target_m: float, integ: float, gains: HeightHoldGains,
                    dt_s: float) -> tuple[float, float]:
    """`height_hold` for one drone on floats (the same operations in the same order): (thrust, integ)."""
    g = gains
    vz_sp = _clip(g.kp_z * (z_target_m - z_m), -g.vz_max_m_s, g.vz_max_m_s)
    return vz_hold_one(vz_m_s, vz_sp, integ, g, dt_s)


def vz_hold_one(vz_m_s: float, vz_sp_m_s: float, integ: float, gains: HeightHoldGains,
                dt_s: float) -> tuple[float, float]:
    """`vz_hold` for one drone on floats: (thrust_pwm, new_integ)."""
    g = gains
    err = vz_sp_m_s - vz_m_s
    integ1 = _clip(integ + err * dt_s, -g.vz_integ_limit_m, g.vz_integ_limit_m)
    out = g.kp_vz * err + g.ki_vz * integ1
    return _clip(g.thrust_base + g.thrust_scale * out, g.thrust_min, g.thrust_max), integ1


def hover_velocity_one(vx_body_m_s: float, vy_body_m_s: float, vx_sp: float, vy_sp: float, integ_x: float,
                       integ_y: float, gains: HoverVelocityGains, dt_s: float):
    """`hover_velocity` for one drone on floats: (roll_sp_rad, pitch_sp_rad, integ_x, integ_y)."""
    g = gains
    ex = vx_sp - vx_body_m_s
    ey = vy_sp - vy_body_m_s
    ix = _clip(integ_x + ex * dt_s, -g.integ_limit_m, g.integ_limit_m)
    iy = _clip(integ_y + ey * dt_s, -g.integ_limit_m, g.integ_limit_m)
    out_x = _clip(g.kp * ex + g.ki * ix, -g.tilt_limit_rad, g.tilt_limit_rad)
    out_y = _clip(g.kp * ey + g.ki * iy, -g.tilt_limit_rad, g.tilt_limit_rad)
    return -out_y, out_x, ix, iy
