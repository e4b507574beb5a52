"""Rigid body of a Crazyflie 2.1 with the firmware's inner (attitude) loops as a low-order model.

Pure, batched: every function takes arrays with a leading batch dimension N and returns new
arrays. Conventions (see docs/simulator.md, "Physics, control and sensors"):

- World frame x forward, y left, z up; metres, seconds, radians.
- State: float64 array [N, 9], columns X, Y, Z, VX, VY, VZ, ROLL, PITCH, YAW (course/frames.py).
- Roll, pitch, yaw are right-handed about x, y, z (ZYX Euler order, R = Rz(yaw) Ry(pitch) Rx(roll)).
  Positive pitch tilts the nose down and accelerates +x (it equals the cflib user pitch of
  ``send_setpoint``); positive roll accelerates -y. With height held,
  vx' = g tan(pitch) and vy' = -g tan(roll) / cos(pitch) (= -g tan(roll) for pitch 0).
- Commands: absolute roll/pitch setpoints (rad), a yaw-rate setpoint (rad/s) and a thrust command
  in the firmware's PWM units 0..65535 (0 = motors off), all four the same for the 4 motors.

The attitude controller of the firmware (attitude PID at 500 Hz, rate PID at 1000 Hz) is modelled
as a first-order lag of roll/pitch to the (tilt-limited) setpoint with a tilt-rate limit; yaw
follows the yaw-rate setpoint directly (the state has no yaw-rate slot; the firmware's yaw-rate
loop settles in a few tens of ms, which the 9-state model neglects).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from crazy_safegil.course.body import DRONE_RADIUS_M, FLOOR_IMPACT_SPEED_M_S, FLOOR_IMPACT_TILT_RAD, MAX_TILT_DEG
from crazy_safegil.course.frames import PITCH, ROLL, STATE_DIM, VX, VY, VZ, YAW, X, Y, Z

_COS_IMPACT_TILT = math.cos(FLOOR_IMPACT_TILT_RAD)
_TWO_PI = 2.0 * math.pi


@dataclass(frozen=True)
class DroneParams:
    """Physical and inner-loop constants of a Crazyflie 2.1 with a Flow deck v2 and a ToF deck.

    Sources:
    - Mass: Crazyflie 2.1 27 g (Bitcraze datasheet) + Flow deck v2 1.6 g (datasheet) + a
      multizone VL53L5CX ToF deck about 3-4 g: 0.032-0.034 kg; we take 0.0325 kg.
    - Thrust: per-motor quadratic fit of J. Foerster, "System Identification of the Crazyflie 2.0
      Nano Quadrocopter", ETH Zurich 2015 (BSc thesis; static thrust map, widely reused):
      F = 2.130295e-11 * pwm^2 + 1.032633e-6 * pwm + 5.484560e-4  [N per motor], pwm 0..65535.
      With 4 motors the hover command is about 41,360 for 32.5 g (hover_pwm()).
    - Drag: the same thesis identifies rotor drag F = K * omega_sum * v with
      K_xy = 9.1785e-7, K_z = 10.311e-7 N s/(m rad) per rotor; at hover (omega ~ 2080 rad/s per
      rotor, omega = 0.04076521 pwm + 380.8359) that is ~7.6e-3 N/(m/s) horizontally and
      ~8.6e-3 N/(m/s) vertically: the linear coefficients below.
    - Attitude loop: the firmware's cascaded attitude/rate PIDs (controllerPid, closed around a
      rigid body with this thrust map and 20 ms motors; benchmarks/firmware_vs_python.py) answer
      a 10 deg roll/pitch step with ~15 ms of delay and a ~0.12 s time constant (63 % at 0.14 s,
      10 % overshoot); the first-order lag closest to it over 0.5 s has tau_att_s = 0.125 s (it
      was 0.08 s, a guess, before it was measured: docs/simulator.md, "Measured against the
      firmware"). Tilt limited to the firmware's/cfclient's 30 deg attitude limit; tilt rate
      limited to 720 deg/s.
    - radius_m: collision radius, half the 92 mm motor-to-motor diagonal plus the propellers
      (~ 0.06 m).
    """

    mass_kg: float = 0.0325
    gravity_m_s2: float = 9.81
    # per-motor thrust fit F = a pwm^2 + b pwm + c  [N], Foerster 2015
    thrust_a: float = 2.130295e-11
    thrust_b: float = 1.032633e-6
    thrust_c: float = 5.484560e-4
    n_motors: int = 4
    pwm_max: float = 65535.0
    tau_att_s: float = 0.125
    max_tilt_rad: float = math.radians(MAX_TILT_DEG)
    max_tilt_rate_rad_s: float = math.radians(720.0)
    drag_xy_n_per_m_s: float = 7.6e-3
    drag_z_n_per_m_s: float = 8.6e-3
    radius_m: float = DRONE_RADIUS_M

    def thrust_n(self, pwm):
        """Total thrust (N) of the 4 motors at command pwm (scalar or array); 0 for pwm <= 0."""
        p = np.clip(np.asarray(pwm, dtype=np.float64), 0.0, self.pwm_max)
        f = self.n_motors * ((self.thrust_a * p + self.thrust_b) * p + self.thrust_c)
        return np.where(p > 0.0, f, 0.0)

    def hover_pwm(self) -> float:
        """The PWM command whose thrust equals the weight (the inverse of the fit)."""
        f = self.mass_kg * self.gravity_m_s2 / self.n_motors - self.thrust_c
        a, b = self.thrust_a, self.thrust_b
        return (-b + math.sqrt(b * b + 4.0 * a * f)) / (2.0 * a)


def initial_state(xy_m, z_m=0.0, yaw_rad=0.0) -> np.ndarray:
    """A state [N, 9] at rest at positions xy_m [N, 2], height z_m and heading yaw_rad (scalars or [N])."""
    xy = np.asarray(xy_m, dtype=np.float64).reshape(-1, 2)
    s = np.zeros((xy.shape[0], STATE_DIM), order="F")  # F order: step() works on contiguous columns
    s[:, X:Y + 1] = xy
    s[:, Z] = z_m
    s[:, YAW] = yaw_rad
    return s


def step(state, roll_sp_rad, pitch_sp_rad, yawrate_sp_rad_s, thrust_pwm, params: DroneParams, dt_s: float):
    """Advance the state [N, 9] by dt_s (1-2 ms) under the commands (arrays [N] or scalars). Pure.

    Semi-implicit Euler: attitude first (first-order lag to the clipped setpoint, rate-limited),
    then accelerations from the new attitude (thrust along body z from the PWM fit, gravity,
    linear drag), then velocity, then position from the new velocity.

    Floor (z = 0): a drone that ends a step below the floor is put on it. It lands softly (all
    velocity zeroed, roll/pitch levelled, x/y kept) if it was already resting there or it arrives
    slower than FLOOR_IMPACT_SPEED_M_S with tilt under 45 deg; otherwise the impact velocity and
    attitude are kept for this step so that course.geometry.collisions() reports a floor impact.
    N = 1 takes a scalar fast path that performs the same IEEE operations in the same order
    (tested equal, bit for bit, to the batched path).
    """
    if state.shape[0] == 1:
        return _step1(state, roll_sp_rad, pitch_sp_rad, yawrate_sp_rad_s, thrust_pwm, params, dt_s)
    return _step_n(state, roll_sp_rad, pitch_sp_rad, yawrate_sp_rad_s, thrust_pwm, params, dt_s)


def _consts(p: DroneParams, dt: float):
    alpha = 1.0 - math.exp(-dt / p.tau_att_s)
    dmax = p.max_tilt_rate_rad_s * dt
    ka = p.n_motors * p.thrust_a / p.mass_kg
    kb = p.n_motors * p.thrust_b / p.mass_kg
    kc = p.n_motors * p.thrust_c / p.mass_kg
    kdxy = p.drag_xy_n_per_m_s / p.mass_kg
    kdz = p.drag_z_n_per_m_s / p.mass_kg
    return alpha, dmax, ka, kb, kc, kdxy, kdz


def _step_n(state, roll_sp, pitch_sp, yawrate_sp, thrust, p: DroneParams, dt: float):
    # Works on the transposed state [9, N] (contiguous rows when the input is Fortran-ordered,
    # as the returned state is) and returns a [N, 9] view of a fresh [9, N] array.
    alpha, dmax, ka, kb, kc, kdxy, kdz = _consts(p, dt)
    mt = p.max_tilt_rad
    s = np.asarray(state, dtype=np.float64).T
    n = s.shape[1]
    o = np.empty((STATE_DIM, n))
    att0 = s[ROLL:PITCH + 1]
    sp = np.empty((2, n))
    sp[0] = roll_sp
    sp[1] = pitch_sp
    np.clip(sp, -mt, mt, out=sp)
    sp -= att0
    sp *= alpha
    np.clip(sp, -dmax, dmax, out=sp)
    np.add(att0, sp, out=o[ROLL:PITCH + 1])
    yaw1 = s[YAW] + yawrate_sp * dt
    yaw1 += math.pi
    yaw1 %= _TWO_PI
    np.subtract(yaw1, math.pi, out=o[YAW])
    ang = o[ROLL:YAW + 1]
    sr, sp_, sy = np.sin(ang)
    cr, cp, cy = np.cos(ang)
    pwm = np.clip(thrust, 0.0, p.pwm_max)
    acc = np.where(pwm > 0.0, (ka * pwm + kb) * pwm + kc, 0.0)
    bx = cy * sp_ * cr + sy * sr
    by = sy * sp_ * cr - cy * sr
    bz = cp * cr
    vx0, vy0, vz0 = s[VX], s[VY], s[VZ]
    vx1 = o[VX]
    vy1 = o[VY]
    vz1 = o[VZ]
    np.add(vx0, (acc * bx - kdxy * vx0) * dt, out=vx1)
    np.add(vy0, (acc * by - kdxy * vy0) * dt, out=vy1)
    np.add(vz0, (acc * bz - kdz * vz0 - p.gravity_m_s2) * dt, out=vz1)
    np.add(s[X], vx1 * dt, out=o[X])
    np.add(s[Y], vy1 * dt, out=o[Y])
    np.add(s[Z], vz1 * dt, out=o[Z])
    contact = o[Z] <= 0.0
    if contact.any():
        soft = contact & ((s[Z] <= 0.0) | ((vz1 >= -FLOOR_IMPACT_SPEED_M_S) & (bz >= _COS_IMPACT_TILT)))
        o[Z, contact] = 0.0
        o[X:Y + 1, soft] = s[X:Y + 1, soft]
        o[VX:PITCH + 1, soft] = 0.0
    return o.T


def _step1(state, roll_sp, pitch_sp, yawrate_sp, thrust, p: DroneParams, dt: float):
    return np.array([step_one(state[0].tolist(), _f(roll_sp), _f(pitch_sp), _f(yawrate_sp), _f(thrust),
                              p, dt)])


_CONSTS: dict = {}


def step_one(s: list, roll_sp: float, pitch_sp: float, yawrate_sp: float, thrust: float,
             p: DroneParams, dt: float) -> list:
    """`step` for one drone whose state is a list of 9 floats; returns the new list.

    The scalar twin of the batched path: the same operations in the same order on Python floats
    (IEEE double, no fused operations), so the numbers are identical (tests/test_sim_physics.py).
    The single simulated Crazyflie steps on lists, which saves the array round trip per 2 ms.
    """
    hit = _CONSTS.get((id(p), dt))      # by identity: hashing a DroneParams costs more than a step
    if hit is None or hit[0] is not p:
        if len(_CONSTS) > 64:
            _CONSTS.clear()
        hit = _CONSTS[(id(p), dt)] = (p, _consts(p, dt) + (p.max_tilt_rad, p.pwm_max, p.gravity_m_s2))
    alpha, dmax, ka, kb, kc, kdxy, kdz, mt, pwm_max, g = hit[1]
    x, y, z, vx, vy, vz, r0, p0, y0 = s
    rs = min(max(roll_sp, -mt), mt)
    ps = min(max(pitch_sp, -mt), mt)
    dr = min(max((rs - r0) * alpha, -dmax), dmax)
    dp = min(max((ps - p0) * alpha, -dmax), dmax)
    r1 = r0 + dr
    p1 = p0 + dp
    yaw1 = y0 + yawrate_sp * dt
    yaw1 = (yaw1 + math.pi) % _TWO_PI - math.pi
    sr, sp_, sy = math.sin(r1), math.sin(p1), math.sin(yaw1)
    cr, cp, cy = math.cos(r1), math.cos(p1), math.cos(yaw1)
    pwm = min(max(thrust, 0.0), pwm_max)
    acc = (ka * pwm + kb) * pwm + kc if pwm > 0.0 else 0.0
    bx = cy * sp_ * cr + sy * sr
    by = sy * sp_ * cr - cy * sr
    bz = cp * cr
    vx1 = vx + (acc * bx - kdxy * vx) * dt
    vy1 = vy + (acc * by - kdxy * vy) * dt
    vz1 = vz + (acc * bz - kdz * vz - g) * dt
    x1 = x + vx1 * dt
    y1 = y + vy1 * dt
    z1 = z + vz1 * dt
    if z1 <= 0.0:
        z1 = 0.0
        if z <= 0.0 or (vz1 >= -FLOOR_IMPACT_SPEED_M_S and bz >= _COS_IMPACT_TILT):
            x1, y1 = x, y
            vx1 = vy1 = vz1 = r1 = p1 = 0.0
    return [x1, y1, z1, vx1, vy1, vz1, r1, p1, yaw1]


def _f(v) -> float:
    if type(v) is float:
        return v
    if isinstance(v, np.ndarray):
        return float(v.reshape(-1)[0])
    return float(v)


def tilt_rad(state) -> np.ndarray:
    """Angle (rad) between the body z axis and the world z axis, [N]."""
    return np.arccos(np.clip(np.cos(state[:, ROLL]) * np.cos(state[:, PITCH]), -1.0, 1.0))


def world_to_body_xy(vx, vy, yaw):
    """Rotate world-frame horizontal vectors into the yaw-aligned body frame: (vx_body, vy_body)."""
    c, s = np.cos(yaw), np.sin(yaw)
    return c * vx + s * vy, -s * vx + c * vy
