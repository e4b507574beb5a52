"""Firmware in the loop: crazyflie-firmware's own PID controller, power distribution and Kalman core
(through its Python bindings, `fwbindings.py`) in the simulated drone's stabilizer loop.

The embedded default (`firmware.Firmware` alone) models the firmware in Python: the position loops of
control.py at 100 Hz, the attitude loops as the first-order lag of dynamics.py, and the Flow deck's
estimate as truth + drift + noise (sensors.FlowDeckEstimator). With a `FirmwareLoop` installed
(`FirmwareConfig.loop_factory`, `make_factory(checkout)`), the same `Firmware` keeps its commander,
supervisor, planner, on-board app and controller stage and its 100 Hz setpoint (what the firmware's
commander hands the controller), but behind the same two seams:

- the estimator (`FirmwareEstimator`, the interface of FlowDeckEstimator: `estimate_one`, `reset`,
  `noise`): the firmware's Kalman core, run as src/modules/src/estimator/estimator_kalman.c's task does,
  one iteration per 1 ms stabilizer step: predict at 100 Hz on the sub-sampled accelerometer and gyro,
  process noise every iteration, the queued measurements (gyro and accelerometer at 1 kHz, the Flow
  deck's pixel counts at 100 Hz, the VL53L1x range at 40 Hz, as flowdeck_v1v2.c and zranger2.c push
  them, with their standard deviations), finalize, externalize. The sensors read a rigid body;
- the controller and physics (`FirmwareController` and `RigidBody`): the firmware's stabilizer loop at
  1 kHz (stabilizerStep counts milliseconds): controllerPid, whose RATE_DO_EXECUTE gates give the
  attitude and rate loops 500 Hz and the position loop 100 Hz, on the Kalman's externalized state and
  the low-pass filtered gyro (sensors_bmi088: 2-pole 80 Hz gyro, 30 Hz accelerometer), then
  powerDistribution and powerDistributionCap (battery compensation left out: the motors' thrust fit
  has no voltage), then 1 ms of rigid-body motion from the four motor commands.

Units at the boundary (shared/reference/crazyflie.md): firmware setpoints and state in deg and deg/s
with the legacy pitch (positive = nose up, the negative of the simulator's internal pitch), metres,
m/s; gyro deg/s and accelerometer g in the body frame (x forward, y left, z up, right-handed);
thrust and motor commands in the firmware's 0..65535 PWM units, the unit dynamics.DroneParams's thrust
fit takes per motor.

The rigid body (CF2 X layout, motors M1 front right, M2 back right, M3 back left, M4 front left; M1
and M3 turn counter-clockwise seen from above; power_distribution_quadrotor.c's legacy mixing):
arm 46 mm (32.5 mm along each axis), inertia and thrust-to-torque ratio of J. Foerster, "System
Identification of the Crazyflie 2.0 Nano Quadrocopter", ETH Zurich 2015 (Ixx 1.395e-5, Iyy 1.436e-5,
Izz 2.173e-5 kg m^2, yaw torque 0.005964552 N m per N); mass, thrust fit and drag of DroneParams.
"""
from __future__ import annotations

import math
import os
import weakref
from dataclasses import dataclass

import numpy as np

from crazy_safegil.course import frames

from . import dynamics, sensors
from .commander import Setpoint

DEG, RAD = frames.DEG, frames.RAD
STEP_S = 0.001                       # the firmware's stabilizer loop: 1 kHz
PREDICT_MS = 10                      # estimator_kalman.c: PREDICT_RATE 100 Hz
FLOW_MS = 10                         # flowdeck_v1v2.c: vTaskDelay(10)
ZRANGE_MS = 25                       # zranger2.c: 25 ms timing budget
FLOW_STD_COUNTS = 2.0                # flowdeck_v1v2.c flowStdFixed
FLOW_OUTLIER_LIMIT = 100             # flowdeck_v1v2.c OULIER_LIMIT (counts)
ZR_EXP_POINT_A, ZR_EXP_STD_A, ZR_EXP_POINT_B, ZR_EXP_STD_B = 2.5, 0.0025, 4.0, 0.2   # zranger2.c
ZR_EXP_COEFF = math.log(ZR_EXP_STD_B / ZR_EXP_STD_A) / (ZR_EXP_POINT_B - ZR_EXP_POINT_A)
ZR_OUTLIER_MM = 5000                 # zranger2.c RANGE_OUTLIER_LIMIT
GYRO_LPF_HZ, ACC_LPF_HZ = 80.0, 30.0  # sensors_bmi088_bmp3xx.c
GYRO_NOISE_DEG_S, ACC_NOISE_G = 0.05, 0.002   # BMI088 noise densities x sqrt(1 kHz / 2), rounded


def zrange_std_m(d_m: float) -> float:
    """zranger2.c's standard deviation of a VL53L1x range d_m (m): 2.5 mm at 2.5 m, growing
    exponentially to 0.2 m at 4 m."""
    return ZR_EXP_STD_A * (1.0 + math.exp(ZR_EXP_COEFF * (d_m - ZR_EXP_POINT_A)))


@dataclass(frozen=True)
class RigidBodyParams:
    """Rotational constants of the rigid body (Foerster 2015, see the module docstring)."""
    arm_axis_m: float = 0.046 / math.sqrt(2.0)
    ixx: float = 1.395e-5
    iyy: float = 1.436e-5
    izz: float = 2.173e-5
    yaw_torque_per_n: float = 0.005964552
    # First-order motor (thrust) response, the RotorS motor model's figures that CrazySim's Crazyflie
    # uses (timeConstantUp 0.0125 s, timeConstantDown 0.025 s). Without it the firmware's rate loop
    # (kd 2.5 at 500 Hz) sees torque answer within one step and rings at ~60 Hz.
    motor_tau_up_s: float = 0.0125
    motor_tau_down_s: float = 0.025


def _rot_zyx(roll: float, pitch: float, yaw: float) -> list[float]:
    cr, sr, cp, sp = math.cos(roll), math.sin(roll), math.cos(pitch), math.sin(pitch)
    cy, sy = math.cos(yaw), math.sin(yaw)
    return [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr,
            sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr,
            -sp, cp * sr, cp * cr]


class RigidBody:
    """Six degrees of freedom from four motor commands, 1 ms semi-implicit Euler steps; the attitude a
    rotation matrix (row major, body to world), the body rates in rad/s. The floor as dynamics.step_one
    has it: a drone that lands (slow, nearly level) or rests stops and is levelled."""

    def __init__(self, params: dynamics.DroneParams, rb: RigidBodyParams = RigidBodyParams()):
        self.p, self.rb = params, rb
        self.s9: list[float] = [0.0] * dynamics.STATE_DIM
        self.R = _rot_zyx(0.0, 0.0, 0.0)
        self.w = [0.0, 0.0, 0.0]
        self.acc_body_g = (0.0, 0.0, 1.0)
        self.f = [0.0, 0.0, 0.0, 0.0]           # per-motor thrust (N) after the motor's lag

    def sync(self, s9: list) -> None:
        """Take the simulator's 9-state where it changed it (a reboot, a crash, a hand turning it over)."""
        if s9 != self.s9:
            self.s9 = list(s9)
            self.R = _rot_zyx(s9[dynamics.ROLL], s9[dynamics.PITCH], s9[dynamics.YAW])
            self.w = [0.0, 0.0, 0.0]

    def step(self, pwm: tuple[float, float, float, float], dt: float) -> None:
        p, rb = self.p, self.rb
        up, down = 1.0 - math.exp(-dt / rb.motor_tau_up_s), 1.0 - math.exp(-dt / rb.motor_tau_down_s)
        f = self.f
        for i, m in enumerate(pwm):
            target = (p.thrust_a * m + p.thrust_b) * m + p.thrust_c if m > 0.0 else 0.0
            f[i] += (target - f[i]) * (up if target > f[i] else down)
        f1, f2, f3, f4 = f
        d = rb.arm_axis_m
        tx = d * (-f1 - f2 + f3 + f4)
        ty = d * (-f1 + f2 + f3 - f4)
        tz = rb.yaw_torque_per_n * (-f1 + f2 - f3 + f4)
        wx, wy, wz = self.w
        # Euler's equations: I w' = tau - w x (I w)
        wx += (tx - (rb.izz - rb.iyy) * wy * wz) / rb.ixx * dt
        wy += (ty - (rb.ixx - rb.izz) * wz * wx) / rb.iyy * dt
        wz += (tz - (rb.iyy - rb.ixx) * wx * wy) / rb.izz * dt
        R = self.R
        ang = math.sqrt(wx * wx + wy * wy + wz * wz) * dt
        if ang > 0.0:          # R <- R exp([w]x dt) (Rodrigues), exact for the step's constant rate
            kx, ky, kz = wx * dt / ang, wy * dt / ang, wz * dt / ang
            s, c = math.sin(ang), 1.0 - math.cos(ang)
            e = [1 - c * (ky * ky + kz * kz), -s * kz + c * kx * ky, s * ky + c * kx * kz,
                 s * kz + c * kx * ky, 1 - c * (kx * kx + kz * kz), -s * kx + c * ky * kz,
                 -s * ky + c * kx * kz, s * kx + c * ky * kz, 1 - c * (kx * kx + ky * ky)]
            R = [sum(R[3 * i + k] * e[3 * k + j] for k in range(3)) for i in range(3) for j in range(3)]
        x, y, z, vx, vy, vz = self.s9[:6]
        a = sum(f) / p.mass_kg
        kxy, kz_ = p.drag_xy_n_per_m_s / p.mass_kg, p.drag_z_n_per_m_s / p.mass_kg
        ax, ay, az = a * R[2] - kxy * vx, a * R[5] - kxy * vy, a * R[8] - kz_ * vz - p.gravity_m_s2
        vx1, vy1, vz1 = vx + ax * dt, vy + ay * dt, vz + az * dt
        x1, y1, z1 = x + vx1 * dt, y + vy1 * dt, z + vz1 * dt
        if z1 <= 0.0:
            z1 = 0.0
            if z <= 0.0 or (vz1 >= -dynamics.FLOOR_IMPACT_SPEED_M_S and R[8] >= dynamics._COS_IMPACT_TILT):
                x1, y1, vx1, vy1, vz1 = x, y, 0.0, 0.0, 0.0
                ax = ay = az = 0.0
                yaw = math.atan2(R[3], R[0])
                R = _rot_zyx(0.0, 0.0, yaw)
                wx = wy = wz = 0.0
        self.R, self.w = R, [wx, wy, wz]
        # accelerometer: specific force (acceleration + g) in the body frame, in g
        g = p.gravity_m_s2
        fx, fy, fz = ax / g, ay / g, az / g + 1.0
        self.acc_body_g = (R[0] * fx + R[3] * fy + R[6] * fz, R[1] * fx + R[4] * fy + R[7] * fz,
                           R[2] * fx + R[5] * fy + R[8] * fz)
        roll = math.atan2(R[7], R[8])
        pitch = math.asin(min(max(-R[6], -1.0), 1.0))
        yaw = math.atan2(R[3], R[0])
        self.s9 = [x1, y1, z1, vx1, vy1, vz1, roll, pitch, yaw]


class FirmwareEstimator:
    """The firmware's Kalman core behind FlowDeckEstimator's interface (see the module docstring)."""

    def __init__(self, cf, noise: sensors.SensorNoise, rng: np.random.Generator, body: RigidBody, now_ms: int = 0):
        self.cf, self.noise, self.rng, self.body = cf, noise, rng, body
        self.core = cf.kalmanCoreData_t()
        self.params = cf.kalmanCoreParams_t()
        cf.kalmanCoreDefaultParams(self.params)
        self.acc_sub, self.gyro_sub = cf.Axis3fSubSampler_t(), cf.Axis3fSubSampler_t()
        self.acc_latest, self.gyro_latest = cf.Axis3f(), cf.Axis3f()
        self.ext = cf.state_t()
        self.flow, self.tof = cf.flowMeasurement_t(), cf.tofMeasurement_t()
        self.flow.dt = FLOW_MS / 1000.0
        self.flow.stdDevX = self.flow.stdDevY = FLOW_STD_COUNTS
        # The core's clock starts now: kalmanCoreInit at 0 on a drone rebooted at t (sim.reset keeps
        # the time) made the first predict and process-noise step t seconds long, and the Kalman diverge.
        self._now_ms = int(now_ms)
        self.reset()

    def reset(self, now_ms: int | None = None) -> None:
        """kalman.resetEstimation (estimatorKalmanInit): the core restarts at the drone's true position
        and yaw (the simulator's estimate origin is the scene's, as the Python path's)."""
        cf, s = self.cf, self.body.s9
        now = self._now_ms if now_ms is None else now_ms
        self.params.initialX, self.params.initialY = s[dynamics.X], s[dynamics.Y]
        self.params.initialZ, self.params.initialYaw = s[dynamics.Z], s[dynamics.YAW]
        cf.axis3fSubSamplerInit(self.acc_sub, 9.81)        # GRAVITY_MAGNITUDE
        cf.axis3fSubSamplerInit(self.gyro_sub, DEG)
        cf.kalmanCoreInit(self.core, self.params, now)
        self._next_predict_ms = now
        cf.kalmanCoreExternalizeState(self.core, self.ext, self.acc_latest)

    def step(self, now_ms: int, gyro_deg_s, acc_g, flying: bool) -> None:
        """One iteration of the Kalman task at 1 kHz, after the stabilizer queued this step's IMU sample."""
        cf, rng, body = self.cf, self.rng, self.body
        self._now_ms = now_ms
        g, a = self.gyro_latest, self.acc_latest
        g.x, g.y, g.z = gyro_deg_s
        a.x, a.y, a.z = acc_g
        cf.axis3fSubSamplerAccumulate(self.gyro_sub, g)
        cf.axis3fSubSamplerAccumulate(self.acc_sub, a)
        if now_ms >= self._next_predict_ms:
            cf.axis3fSubSamplerFinalize(self.acc_sub)
            cf.axis3fSubSamplerFinalize(self.gyro_sub)
            cf.kalmanCorePredict(self.core, self.params, self.acc_sub.subSample, self.gyro_sub.subSample, now_ms,
                                 flying)
            self._next_predict_ms = now_ms + PREDICT_MS
        cf.kalmanCoreAddProcessNoise(self.core, self.params, now_ms)
        if now_ms % FLOW_MS == 0:
            self._flow_update(gyro_deg_s)
        if now_ms % ZRANGE_MS == 0:
            mm = sensors.zrange_one(body.s9, self.noise, rng)
            if mm < ZR_OUTLIER_MM:
                d = mm * 0.001
                self.tof.distance = d
                self.tof.stdDev = zrange_std_m(d)
                cf.kalmanCoreUpdateWithTof(self.core, self.tof)
        cf.kalmanCoreFinalize(self.core)
        cf.kalmanCoreExternalizeState(self.core, self.ext, self.acc_latest)

    def _flow_update(self, gyro_deg_s) -> None:
        """The PMW3901's pixel counts over the last 10 ms from the true motion (mm_flow.c's model read
        backwards), rounded to whole counts as the sensor reports them, plus the velocity noise."""
        s, R, w = self.body.s9, self.body.R, self.body.w
        if R[8] < 0.5:                          # not facing the floor
            return
        # On the floor the PMW3901 is out of focus but reports (about) no motion, and the firmware fuses
        # it (mm_flow.c saturates the height at 0.1 m): without it the Kalman's velocity random-walked
        # on the IMU alone while the drone waited (4 m and 1.5 m/s off after 30 s), and it took off
        # towards where it believed it was.
        z = max(s[dynamics.Z], 0.1)
        vbx = R[0] * s[dynamics.VX] + R[3] * s[dynamics.VY] + R[6] * s[dynamics.VZ]
        vby = R[1] * s[dynamics.VX] + R[4] * s[dynamics.VY] + R[7] * s[dynamics.VZ]
        # the velocity noise as counts: d(counts)/d(v) of the model at this height and tilt
        sig = self.noise.vel_noise_m_s * R[8] / z * self.flow.dt * sensors.FLOW_COUNTS_PER_RAD
        nx, ny = sensors.flow_counts_one(vbx, vby, z, R[8], w[0], w[1], self.flow.dt, noise_counts=sig,
                                         rng=self.rng)
        if abs(nx) < FLOW_OUTLIER_LIMIT and abs(ny) < FLOW_OUTLIER_LIMIT:
            self.flow.dpixelx, self.flow.dpixely = nx, ny
            g = self.cf.Axis3f()
            g.x, g.y, g.z = gyro_deg_s
            self.cf.kalmanCoreUpdateWithFlow(self.core, self.flow, g)

    def estimate_one(self, s: list, dt_s: float) -> list:
        """The latest externalized state in the simulator's convention (rad, internal pitch)."""
        e = self.ext
        return [e.position.x, e.position.y, e.position.z, e.velocity.x, e.velocity.y, e.velocity.z,
                e.attitude.roll * DEG, -e.attitude.pitch * DEG, e.attitude.yaw * DEG]


class Lpf2p:
    """filter.c's 2-pole Butterworth low-pass (lpf2pSetCutoffFreq, lpf2pApply), which the bindings do not
    export; the sensor driver filters each gyro and accelerometer axis with it. Starts at rest on the
    first sample (the firmware's boot calibration has settled it long before a flight)."""

    def __init__(self, sample_hz: float, cutoff_hz: float):
        ohm = math.tan(math.pi / (sample_hz / cutoff_hz))
        c = 1.0 + 2.0 * math.cos(math.pi / 4.0) * ohm + ohm * ohm
        self.b0 = ohm * ohm / c
        self.b1, self.b2 = 2.0 * self.b0, self.b0
        self.a1 = 2.0 * (ohm * ohm - 1.0) / c
        self.a2 = (1.0 - 2.0 * math.cos(math.pi / 4.0) * ohm + ohm * ohm) / c
        self.d1 = self.d2 = None

    def __call__(self, sample: float) -> float:
        if self.d1 is None:
            self.d1 = self.d2 = sample / (1.0 + self.a1 + self.a2)
        d0 = sample - self.d1 * self.a1 - self.d2 * self.a2
        if not math.isfinite(d0):
            d0 = sample
        out = d0 * self.b0 + self.d1 * self.b1 + self.d2 * self.b2
        self.d2, self.d1 = self.d1, d0
        return out


class FirmwareController:
    """controllerPid + powerDistribution + powerDistributionCap on the firmware's structs."""

    def __init__(self, cf):
        self.cf = cf
        cf.controllerPidInit()
        cf.powerDistributionInit()
        self.sp, self.control = cf.setpoint_t(), cf.control_t()
        self.sensors = cf.sensorData_t()
        self.uncapped, self.pwm = cf.motors_thrust_uncapped_t(), cf.motors_thrust_pwm_t()
        self.lpf = [Lpf2p(1000.0, GYRO_LPF_HZ if i < 3 else ACC_LPF_HZ) for i in range(6)]

    def set_setpoint(self, s: Setpoint) -> None:
        """The commander's setpoint (internal units) as the firmware's setpoint_t (deg, legacy pitch)."""
        sp = self.sp
        m = sp.mode
        m.x, m.y, m.z, m.roll, m.pitch = s.mode_x, s.mode_y, s.mode_z, s.mode_roll, s.mode_pitch
        m.yaw, m.quat = s.mode_yaw, s.mode_quat
        sp.position.x, sp.position.y, sp.position.z = s.x, s.y, s.z
        sp.velocity.x, sp.velocity.y, sp.velocity.z = s.vx, s.vy, s.vz
        sp.acceleration.x, sp.acceleration.y, sp.acceleration.z = s.ax, s.ay, s.az
        sp.attitude.roll, sp.attitude.pitch, sp.attitude.yaw = s.roll * RAD, -s.pitch * RAD, s.yaw * RAD
        sp.attitudeRate.roll, sp.attitudeRate.pitch = s.roll_rate * RAD, -s.pitch_rate * RAD
        sp.attitudeRate.yaw = s.yaw_rate * RAD
        q = sp.attitudeQuaternion
        q.x, q.y, q.z, q.w = 0.0, 0.0, math.sin(s.yaw / 2.0), math.cos(s.yaw / 2.0)
        sp.thrust = s.thrust
        sp.velocity_body = bool(s.velocity_body)

    def filter_imu(self, gyro_deg_s, acc_g) -> tuple[tuple, tuple]:
        f = self.lpf
        g = (f[0](gyro_deg_s[0]), f[1](gyro_deg_s[1]), f[2](gyro_deg_s[2]))
        a = (f[3](acc_g[0]), f[4](acc_g[1]), f[5](acc_g[2]))
        return g, a

    def step(self, stabilizer_step: int, state, gyro_deg_s, acc_g) -> tuple[float, float, float, float]:
        cf, sn = self.cf, self.sensors
        sn.gyro.x, sn.gyro.y, sn.gyro.z = gyro_deg_s
        sn.acc.x, sn.acc.y, sn.acc.z = acc_g
        cf.controllerPid(self.control, self.sp, sn, state, stabilizer_step)
        cf.powerDistribution(self.control, self.uncapped)
        cf.powerDistributionCap(self.uncapped, self.pwm)
        m = self.pwm.motors
        return (float(m.m1), float(m.m2), float(m.m3), float(m.m4))


class FirmwareLoop:
    """The firmware's estimator, controller and a rigid body in a `Firmware`'s loop (module docstring)."""

    def __init__(self, cf, fw):
        self.fw = fw
        self.body = RigidBody(fw.config.params)
        self.body.sync(fw.state_values)
        self.estimator = FirmwareEstimator(cf, fw._scaled_noise(), fw._rng, self.body, now_ms=fw.tick * 2)
        self.controller = FirmwareController(cf)
        self.controller.set_setpoint(Setpoint())
        self.pwm = (0.0, 0.0, 0.0, 0.0)
        self._imu_rng = fw._rng

    def command(self, sp: Setpoint) -> tuple[tuple[float, float, float], float]:
        """At 100 Hz, in place of the Python position loop: hold the setpoint for the stabilizer
        steps; returns (the attitude now, the mean motor command) for the logs and the supervisor."""
        self.controller.set_setpoint(sp)
        s = self.body.s9
        return (s[dynamics.ROLL], s[dynamics.PITCH], 0.0), sum(self.pwm) / 4.0

    def physics(self, s9: list, dt_s: float) -> list:
        """dt_s (the simulator's 2 ms tick) of 1 kHz stabilizer steps and 1 ms rigid-body motion."""
        body, fw = self.body, self.fw
        body.sync(s9)
        n = max(1, int(round(dt_s / STEP_S)))
        flying = fw.supervisor.is_flying
        for i in range(n):
            self.pwm = stabilizer_ms(body, self.controller, self.estimator, self._imu_rng, fw.tick * 2 + i, flying)
        return list(body.s9)


def stabilizer_ms(body: RigidBody, ctl: FirmwareController, est: FirmwareEstimator, rng: np.random.Generator,
                  now_ms: int, flying: bool) -> tuple[float, float, float, float]:
    """One 1 ms stabilizer step (the one implementation, for `FirmwareLoop` and the batched evaluator's
    firmware drones, sim/batch.py): the IMU from the rigid body, filtered, the controller on the
    Kalman's last state, the Kalman task, 1 ms of motion; returns the motor commands (PWM)."""
    w = body.w
    gyro = [w[0] * RAD, w[1] * RAD, w[2] * RAD]
    acc = list(body.acc_body_g)
    if est.noise.att_noise_rad > 0.0:
        gyro = [v + GYRO_NOISE_DEG_S * rng.standard_normal() for v in gyro]
        acc = [v + ACC_NOISE_G * rng.standard_normal() for v in acc]
    gyro_f, acc_f = ctl.filter_imu(gyro, acc)
    pwm = ctl.step(now_ms, est.ext, gyro_f, acc_f)
    est.step(now_ms, gyro_f, acc_f, flying)
    body.step(pwm, STEP_S)
    return pwm


def make_factory(checkout: str | os.PathLike):
    """A `FirmwareConfig.loop_factory` for `checkout`: builds (or finds cached) the bindings now, so a
    bad checkout is reported before anything flies; each call of the factory loads a fresh copy."""
    from . import fwbindings

    folder = fwbindings.check_checkout(checkout)
    fwbindings.build(folder)
    modules = weakref.WeakKeyDictionary()      # one loaded copy per drone, reused across its reboots

    def factory(fw):
        cf = modules.get(fw)
        if cf is None:
            cf = modules[fw] = fwbindings.load(folder)
        return FirmwareLoop(cf, fw)

    return factory


FIRMWARE_ENV = "CRAZY_SAFEGIL_FIRMWARE"     # a checkout: firmware in the loop where none is given


def checkout_or_env(checkout: str | os.PathLike | None) -> str | os.PathLike | None:
    """The checkout whose firmware flies: `checkout`, else $CRAZY_SAFEGIL_FIRMWARE, else None (the Python
    models)."""
    return checkout or os.environ.get(FIRMWARE_ENV) or None


def install(fw, checkout: str | os.PathLike | None = None) -> bool:
    """Put the firmware of `checkout` (else of $CRAZY_SAFEGIL_FIRMWARE; neither: leave the Python
    models) into `fw`'s loop and reboot it; True if installed. A bad checkout is a one-line SimError."""
    checkout = checkout_or_env(checkout)
    if checkout is None:
        return False
    fw.config.loop_factory = make_factory(checkout)
    fw.reset(fw.seed)
    return True
