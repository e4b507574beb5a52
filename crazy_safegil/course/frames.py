"""Frames, the state and ToF layout, and the sign conventions: the one place that says which way is which.

World frame: x forward, y left, z up; metres, seconds. Angles are right-handed about x, y, z.

The 9-value state, in this column order everywhere (the simulator's state and estimate, the
`stateEstimate` log group, the dataset's `observation.state`, the onboard app's input):
x, y, z (m), vx, vy, vz (m/s), roll, pitch, yaw (rad inside the simulator, deg elsewhere).

The ToF row: 8 zones of the forward VL53L5CX, d0 leftmost, logged as `tofrow.d0..d7` (uint16 mm),
recorded in m; 4 m (4000 mm) means nothing in range.

Two pitch senses (shared/reference/crazyflie.md):
- user sense: positive pitch = nose down = accelerates +x. cflib's `send_setpoint`, the
  dataset (`observation.state`, `action`, `guidance.d`), the policy's outputs, the guidance
  model and the simulator's internal state use it.
- log/wire sense: positive pitch = nose up (the firmware's legacy sense): the `stateEstimate.pitch`
  and `stabilizer.pitch` logs, the pitch field of a zdistance setpoint (cflib sends it as given,
  while `send_setpoint` negates it), the attitude setpoint an onboard app hands the commander.
Roll has one sense everywhere: positive roll accelerates towards -y.
The yaw rate of a setpoint is negated on decoding (positive cflib yaw rate turns clockwise seen
from above); the simulator's internal yaw rate is counter-clockwise positive.

With height held, the planar model of the paper: vx' = g tan(pitch), vy' = -g tan(roll).
"""
from __future__ import annotations

import math

import numpy as np

X, Y, Z, VX, VY, VZ, ROLL, PITCH, YAW = range(9)
STATE_DIM = 9
STATE_NAMES = ("x", "y", "z", "vx", "vy", "vz", "roll", "pitch", "yaw")
STATE_LOG_VARS = tuple(f"stateEstimate.{n}" for n in STATE_NAMES)

TOF_ZONES = 8
TOF_NAMES = tuple(f"d{i}" for i in range(TOF_ZONES))
TOF_LOG_VARS = tuple(f"tofrow.{n}" for n in TOF_NAMES)
TOF_MAX_M = 4.0                 # the sensor's range; also what "nothing seen" reads
TOF_PERIOD_S = 1.0 / 15.0       # a new row at 15 Hz (VL53L5CX at 8x8)
TOF_FOV_DEG = 45.0              # the row's horizontal field of view, split into TOF_ZONES equal zones

DEG = math.pi / 180.0
RAD = 180.0 / math.pi


def wire_pitch(user_pitch):
    """User-sense pitch (nose down +) -> log/wire sense (nose up +); its own inverse."""
    return -user_pitch


user_pitch = wire_pitch   # log/wire sense -> user sense: the same negation


def log_state(est: np.ndarray) -> np.ndarray:
    """Simulator state or estimate [N, 9] (rad, user-sense pitch) -> the `stateEstimate` log
    convention [N, 9] (deg, pitch nose up +), what an onboard app reads."""
    s = np.array(est, dtype=np.float64, copy=True)
    s[:, ROLL] = est[:, ROLL] / DEG
    s[:, PITCH] = wire_pitch(est[:, PITCH]) / DEG
    s[:, YAW] = est[:, YAW] / DEG
    return s


def attitude_rad_from_wire(roll_deg, wire_pitch_deg):
    """An attitude setpoint as the firmware receives it (deg, wire pitch) -> the simulator's
    internal (roll_rad, pitch_rad), user-sense pitch."""
    return roll_deg * DEG, wire_pitch(wire_pitch_deg) * DEG


def lean_towards(ax_sign, ay_sign, angle_deg):
    """(roll, pitch) in the user sense, each +-angle_deg (or 0), that accelerate the drone along
    (sign x, sign y): pitch drives vx with +g, roll drives vy with -g."""
    return -angle_deg * ay_sign, angle_deg * ax_sign


def planar_acceleration(roll_deg, pitch_deg, g_m_s2: float = 9.81):
    """The paper's planar model with height held: (ax, ay) in m/s^2 of a (roll, pitch) lean in the
    user sense, deg: ax = g tan(pitch), ay = -g tan(roll). Arrays broadcast."""
    return g_m_s2 * np.tan(np.radians(pitch_deg)), -g_m_s2 * np.tan(np.radians(roll_deg))


def tof_zone_angles_rad(n_zones: int = TOF_ZONES, fov_deg: float = TOF_FOV_DEG) -> np.ndarray:
    """[n_zones] the centre of each zone's view, rad from the nose, counter-clockwise: zone 0 is the
    leftmost (+y side; +19.7 deg for the row's 8 zones over 45 deg), zone n-1 the rightmost."""
    w = math.radians(fov_deg) / n_zones
    return math.radians(fov_deg) / 2.0 - (np.arange(n_zones) + 0.5) * w
