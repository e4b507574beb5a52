"""The simulator's Python flight code measured against crazyflie-firmware's own (issue 34, item 2).

Offline, on recorded streams:

a) flights of the simulator (`sim.firmware.Firmware`, Python path): the scripted pilot over w22
   (zdistance setpoints) and an upstream-example-like program (MotionCommander-style hover
   setpoints: take off, forward, left, turn, back, land; then an autonomous-sequence-style run
   of position setpoints). Each 10 ms control step records the setpoint the controller got,
   the state estimate and the gyro, and what the Python controller answered;
b) the same streams replayed through the Python controller (a fresh Firmware's position loop,
   control.py) and through cffirmware's controllerPid (1 kHz ticks: position 100 Hz, attitude
   and rate 500 Hz) + powerDistribution: attitude commands (roll, pitch, yaw rate), thrust, motors;
c) the roll/pitch step response (10 deg): the Python path as the simulator flies it
   (dynamics.step, 2 ms) and the firmware's attitude + rate PID, 1 kHz, closed around a rigid
   body with the simulator's thrust map and first-order motors (inertia of Bitcraze's own
   crazyflie-simulation model); delay and time constant by the two-point (28 %, 63 %) method;
d) a 30 s hover: the Python estimator (truth + drift + noise) and the firmware's Kalman core
   (kalmanCore predict at 100 Hz, IMU at 1 kHz, mm_flow at 100 Hz, mm_tof at 40 Hz, as
   estimator_kalman.c) fed the simulated flow counts (sensors.flow_counts_one), down range
   (sensors.zrange_one) and IMU of the same flight: x, y, vx, vy, z errors and x/y drift.

Prints a table, writes one PNG per part and figures.json into the output folder
(default build/bench/firmware_vs_python/, ignored by git). The controller-replay stream and the
Python path's figures are what tests/test_sim_vs_firmware_figures.py checks.

Usage: .venv/bin/python benchmarks/firmware_vs_python.py [--firmware CHECKOUT] [--bindings DIR]
       [--out DIR] [--seeds N] [--write-stream PATH]
CHECKOUT defaults to $CRAZY_SAFEGIL_FIRMWARE_CHECKOUT and is built through sim/fwbindings.py's
cache; --bindings DIR instead imports a built `cffirmware` from DIR (e.g. the checkout's build/
after `make bindings_python`).
"""
from __future__ import annotations

import argparse
import ctypes
import importlib
import json
import math
import os
import shutil
import struct
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from crazy_safegil.course.scene import load_scene
from crazy_safegil.errors import UserError
from crazy_safegil.sim import commander, control, dynamics, fwloop, sensors
from crazy_safegil.sim.firmware import Firmware, FirmwareConfig

DEG = math.pi / 180.0
GRAVITY = 9.81
# Rigid body for the firmware's closed loop. Inertia: Bitcraze's crazyflie-simulation
# (crazyflie.sdf, the model CrazySim flies); arm 46 mm to each motor, X configuration; torque
# per newton of thrust 0.005964552 m (Foerster 2015). Motors: first-order, TAU_MOTOR_S (Gazebo's
# multicopter motor model uses 0.0125 s up, 0.025 s down); the figures are given for 0.01-0.04 s.
INERTIA_KG_M2 = (1.6572e-5, 1.6656e-5, 2.9262e-5)
ARM_M = 0.046 / math.sqrt(2.0)
YAW_TORQUE_M = 0.005964552
TAU_MOTOR_S = 0.02
STEP_DEG = 10.0


# ----------------------------------------------------------------------------------- bindings
def load_firmware(checkout: str | None, bindings: str | None):
    """(cffirmware module, the .so whose symbol table it has): sim/fwbindings.py's cached build of
    CHECKOUT where that module exists, else a built DIR (CHECKOUT/build by default)."""
    if checkout and not bindings:
        try:
            from crazy_safegil.sim import fwbindings
        except ImportError:
            fwbindings = None
        if fwbindings is not None:
            from crazy_safegil.sim.errors import SimError
            try:
                so = next(fwbindings.build(checkout).glob("_cffirmware*.so"))
                return fwbindings.load(checkout), so
            except SimError as exc:
                raise UserError(str(exc)) from None
        bindings = str(Path(checkout) / "build")
    if not bindings:
        raise UserError("no firmware: give --firmware CHECKOUT (or set CRAZY_SAFEGIL_FIRMWARE_CHECKOUT) "
                        "or --bindings DIR with a built cffirmware")
    d = Path(bindings)
    so = next(d.glob("_cffirmware*.so"), None)
    if so is None:
        raise UserError(f"{d}: no built cffirmware (_cffirmware*.so); run `make bindings_python` in the checkout")
    sys.path.insert(0, str(d))
    return importlib.import_module("cffirmware"), so


class FirmwareStatics:
    """controller_pid.c's attitudeDesired and rateDesired (file statics, not wrapped by SWIG), read
    through the library's symbol table: the attitude the position loop asked for and the rates the
    attitude loop asked for, without a second copy of the controller. `so`: a file with the loaded
    library's contents (fwbindings loads a temporary copy, gone once imported); the load address
    is that of the loaded file in /proc/self/maps."""

    def __init__(self, cf, so: Path):
        if shutil.which("nm") is None:
            raise UserError("nm (binutils) is needed to read the controller's attitude setpoint")
        syms = {}
        for line in subprocess.run(["nm", str(so)], capture_output=True, text=True, check=True).stdout.splitlines():
            p = line.split()
            if len(p) == 3:
                syms.setdefault(p[2], int(p[0], 16))
        base = _load_address(cf._cffirmware.__file__)
        self._att = base + syms["attitudeDesired"] + 4      # attitude_t: uint32 timestamp, then floats
        self._rate = base + syms["rateDesired"] + 4

    def attitude_desired(self):
        return tuple(ctypes.c_float.from_address(self._att + 4 * i).value for i in range(3))

    def rate_desired(self):
        return tuple(ctypes.c_float.from_address(self._rate + 4 * i).value for i in range(3))


def _load_address(path: str) -> int:
    real = os.path.realpath(path)
    with open("/proc/self/maps") as f:
        for line in f:
            p = line.split(maxsplit=5)
            if len(p) == 6 and int(p[2], 16) == 0 and p[5].strip().removesuffix(" (deleted)") in (path, real):
                return int(p[0].split("-")[0], 16)
    raise UserError(f"cannot find {path} in this process's memory map (Linux /proc needed)")


# ----------------------------------------------------------------------------------- a) record
def _record(fw: Firmware, rec: list) -> None:
    inner = fw._position_loop

    def loop(sp):
        e = list(fw.estimate_values)
        inner(sp)
        rec.append({"t": fw.t_s, "sp": _sp_dict(sp), "est": e, "gyro": [fw.imu["gx"], fw.imu["gy"], fw.imu["gz"]],
                    "py": [fw._att_sp[0], fw._att_sp[1], fw._att_sp[2], fw._thrust_f]})
    fw._position_loop = loop


def _sp_dict(sp: commander.Setpoint) -> dict:
    return {k: (float(v) if not isinstance(v, bool) else v) for k, v in sp.__dict__.items()}


def _generic(fw: Firmware, kind: int, *vals) -> None:
    fw.apply_generic(kind, struct.pack(commander.GENERIC_FORMATS[kind], *vals))


def fly_scripted(seed: int = 1, max_s: float = 14.0) -> list:
    from crazy_safegil.teleop.scripted import ScriptedPilot
    scene = load_scene("w22")
    fw = Firmware(scene, seed=seed)
    rec: list = []
    _record(fw, rec)
    pilot = ScriptedPilot(scene, seed=seed)
    z = scene.flight_height_m
    for k in range(round(max_s / 0.01)):
        e = fw.estimate_values
        roll, pitch = (0.0, 0.0) if k < 100 else pilot.command(e[0], e[1], e[3], e[4])
        _generic(fw, commander.ZDISTANCE, roll, -pitch, 0.0, z)      # wire pitch = -user pitch
        fw.advance(0.01)
        if fw.in_goal() or fw.crashed:
            break
    return rec


def fly_upstream(seed: int = 2) -> list:
    """What cflib's MotionCommander sends (hover setpoints, its own z ramp at 10 ms), then
    autonomous_sequence-style position setpoints at 10 Hz."""
    fw = Firmware(load_scene("empty"), seed=seed)
    rec: list = []
    _record(fw, rec)
    z = 0.0

    def hover(vx, vy, yawrate_deg, vz, seconds):
        nonlocal z
        for _ in range(round(seconds / 0.01)):
            z = max(0.0, z + vz * 0.01)
            _generic(fw, commander.HOVER, vx, vy, yawrate_deg, z)
            fw.advance(0.01)

    hover(0, 0, 0, 0.2, 1.5)            # take_off(0.3 m, 0.2 m/s)
    hover(0, 0, 0, 0, 1.0)
    hover(0.2, 0, 0, 0, 2.5)            # forward(0.5)
    hover(0, 0.2, 0, 0, 2.5)            # left(0.5)
    hover(0, 0, 90, 0, 1.0)             # turn_left(90)
    hover(-0.2, 0, 0, 0, 2.5)           # back(0.5), body frame
    hover(0, 0, 0, -0.2, 1.5)           # land()
    x0, y0 = fw.estimate_values[0], fw.estimate_values[1]
    for wx, wy, wz in ((0, 0, 0.4), (0, 0, 0.6), (0.5, -0.5, 0.6), (0.5, 0.5, 0.6), (-0.5, 0.5, 0.6),
                       (-0.5, -0.5, 0.6), (0, 0, 0.6), (0, 0, 0.3)):
        for _ in range(20):
            _generic(fw, commander.POSITION, x0 + wx, y0 + wy, wz, 0.0)
            fw.advance(0.1)
    return rec


# ----------------------------------------------------------------------------------- b) replay
def replay_python(rec: list, thrust_base: float | None = None) -> np.ndarray:
    """[n, 8]: roll, pitch (deg, internal: + pitch = nose down), yaw rate (deg/s), thrust, m1..m4."""
    cfg = FirmwareConfig() if thrust_base is None else \
        FirmwareConfig(gains=control.HeightHoldGains(thrust_base=thrust_base))
    fw = Firmware(load_scene("empty"), seed=0, config=cfg)
    out = np.empty((len(rec), 8))
    for i, r in enumerate(rec):
        fw.estimate_values = list(r["est"])
        fw._position_loop(commander.Setpoint(**r["sp"]))
        roll, pitch, yr = fw._att_sp
        out[i, :4] = roll / DEG, pitch / DEG, yr / DEG, fw._thrust_f
        out[i, 4:] = fw._thrust_f            # one thrust for the four motors: the model has no mixing
    return out


def _fw_setpoint(cf, sp: dict):
    s = cf.setpoint_t()
    m = s.mode
    m.x, m.y, m.z = int(sp["mode_x"]), int(sp["mode_y"]), int(sp["mode_z"])
    m.roll, m.pitch, m.yaw, m.quat = int(sp["mode_roll"]), int(sp["mode_pitch"]), int(sp["mode_yaw"]), \
        int(sp["mode_quat"])
    s.position.x, s.position.y, s.position.z = sp["x"], sp["y"], sp["z"]
    s.velocity.x, s.velocity.y, s.velocity.z = sp["vx"], sp["vy"], sp["vz"]
    s.velocity_body = bool(sp["velocity_body"])
    s.attitude.roll, s.attitude.pitch, s.attitude.yaw = sp["roll"] / DEG, -sp["pitch"] / DEG, sp["yaw"] / DEG
    s.attitudeRate.roll, s.attitudeRate.pitch = sp["roll_rate"] / DEG, -sp["pitch_rate"] / DEG
    s.attitudeRate.yaw = sp["yaw_rate"] / DEG
    s.thrust = sp["thrust"]
    return s


def _fw_state(cf, e: list, st=None):
    st = st or cf.state_t()
    st.position.x, st.position.y, st.position.z = e[0], e[1], e[2]
    st.velocity.x, st.velocity.y, st.velocity.z = e[3], e[4], e[5]
    # state_t's pitch is the legacy one (nose up +): the simulator's internal pitch negated.
    st.attitude.roll, st.attitude.pitch, st.attitude.yaw = e[6] / DEG, -e[7] / DEG, e[8] / DEG
    return st


def replay_firmware(cf, statics: FirmwareStatics, rec: list) -> np.ndarray:
    """The same columns from controllerPid + powerDistribution (the attitude the position loop
    asked for, internal pitch sense; the yaw rate the attitude loop asked for)."""
    cf.controllerPidInit()
    cf.powerDistributionInit()
    ctl, sen = cf.control_t(), cf.sensorData_t()
    unc, pwm = cf.motors_thrust_uncapped_t(), cf.motors_thrust_pwm_t()
    out = np.empty((len(rec), 8))
    tick = 0
    for i, r in enumerate(rec):
        sp, st = _fw_setpoint(cf, r["sp"]), _fw_state(cf, r["est"])
        sen.gyro.x, sen.gyro.y, sen.gyro.z = r["gyro"]
        for _ in range(10):                 # 1 kHz stabilizer ticks over the 10 ms the record covers
            cf.controllerPid(ctl, sp, sen, st, tick)
            tick += 1
        cf.powerDistribution(ctl, unc)
        cf.powerDistributionCap(unc, pwm)
        roll, pitch, _ = statics.attitude_desired()
        yr = statics.rate_desired()[2]
        if ctl.thrust == 0:
            roll = pitch = yr = 0.0
        out[i, :4] = roll, -pitch, yr, ctl.thrust
        out[i, 4:] = pwm.motors.m1, pwm.motors.m2, pwm.motors.m3, pwm.motors.m4
    return out


COLS = ("roll_deg", "pitch_deg", "yawrate_deg_s", "thrust_pwm", "m1", "m2", "m3", "m4")


def after_reinit(rec: list, seconds: float = 1.0) -> np.ndarray:
    """Records within `seconds` of a change of the kind of setpoint: both controllers start their
    loops afresh there (controllerPidReinitialize; firmware.py does the same), so their
    integrators agree; later, an open-loop replay lets each integrate the other's residuals."""
    keys = ("mode_x", "mode_y", "mode_z", "mode_roll", "mode_pitch", "mode_yaw", "mode_quat", "velocity_body")
    mask, last, since = np.zeros(len(rec), bool), None, 1e9
    for i, r in enumerate(rec):
        m = tuple(r["sp"][k] for k in keys)
        since = 0.0 if m != last else since + 0.01
        last = m
        mask[i] = since < seconds
    return mask


def compare(a: np.ndarray, b: np.ndarray, only: np.ndarray | None = None) -> dict:
    fly = (a[:, 3] > 0) | (b[:, 3] > 0)
    if only is not None:
        fly &= only
    d = (a - b)[fly]
    return {c: {"rms": float(np.sqrt(np.mean(d[:, i] ** 2))), "max": float(np.max(np.abs(d[:, i])))}
            for i, c in enumerate(COLS)} | {"samples": int(fly.sum())}


# ----------------------------------------------------------------------------------- c) steps
def two_point(t: np.ndarray, y: np.ndarray, final: float) -> dict:
    """Delay and time constant of a first-order-plus-dead-time fit through the 28.3 % and 63.2 %
    points (Smith's method) of a step response y(t) from 0 to `final`, t from the step."""
    f = y / final
    t28 = float(t[np.argmax(f >= 0.283)])
    t63 = float(t[np.argmax(f >= 0.632)])
    tau = 1.5 * (t63 - t28)
    return {"delay_s": t63 - tau, "tau_s": tau, "t63_s": t63, "overshoot": float(f.max() - 1.0)}


def python_step(axis: int = dynamics.ROLL, step_deg: float = STEP_DEG, params: dynamics.DroneParams | None = None,
                seconds: float = 1.0):
    """The Python path: the attitude setpoint held by the 100 Hz loop, dynamics.step at 2 ms."""
    p = params or dynamics.DroneParams()
    s = [0.0, 0.0, 0.5, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
    t, y = [0.0], [0.0]
    sp = step_deg * DEG
    for k in range(round(seconds / 0.002)):
        s = dynamics.step_one(s, sp if axis == dynamics.ROLL else 0.0, sp if axis == dynamics.PITCH else 0.0,
                              0.0, p.hover_pwm(), p, 0.002)
        t.append((k + 1) * 0.002)
        y.append(s[axis] / DEG)
    return np.array(t), np.array(y)


def firmware_step(cf, axis: int = dynamics.ROLL, step_deg: float = STEP_DEG, tau_motor_s: float = TAU_MOTOR_S,
                  seconds: float = 1.0, params: dynamics.DroneParams | None = None):
    """controllerPid's attitude and rate loops (1 kHz ticks) and powerDistribution closed around a
    rigid body (Euler rates from body rates, small-angle kinematics, 4 substeps per ms) whose four
    motors follow their PWM through the simulator's thrust map with a first-order lag."""
    p = params or dynamics.DroneParams()
    cf.controllerPidInit()
    cf.powerDistributionInit()
    sp, st, sen, ctl = cf.setpoint_t(), cf.state_t(), cf.sensorData_t(), cf.control_t()
    unc, pwm = cf.motors_thrust_uncapped_t(), cf.motors_thrust_pwm_t()
    sp.mode.x = sp.mode.y = sp.mode.z = cf.modeDisable
    sp.mode.roll = sp.mode.pitch = cf.modeAbs
    sp.mode.yaw = cf.modeVelocity
    sp.thrust = p.hover_pwm()

    def thrust_n(pwm_):
        return (p.thrust_a * pwm_ + p.thrust_b) * pwm_ + p.thrust_c if pwm_ > 0 else 0.0

    ang, w = [0.0, 0.0, 0.0], [0.0, 0.0, 0.0]
    f = [thrust_n(sp.thrust)] * 4
    sub = 4
    dt = 0.001 / sub
    a_m = 1.0 - math.exp(-dt / tau_motor_s)
    ixx, iyy, izz = INERTIA_KG_M2
    t, y = [0.0], [0.0]
    pre = 200                           # 0.2 s level before the step: the loops settle at hover
    for k in range(pre + round(seconds / 0.001)):
        tgt = step_deg if k >= pre else 0.0
        sp.attitude.roll = tgt if axis == dynamics.ROLL else 0.0
        sp.attitude.pitch = -tgt if axis == dynamics.PITCH else 0.0      # legacy pitch: nose up +
        st.attitude.roll, st.attitude.pitch, st.attitude.yaw = ang[0] / DEG, -ang[1] / DEG, ang[2] / DEG
        sen.gyro.x, sen.gyro.y, sen.gyro.z = w[0] / DEG, w[1] / DEG, w[2] / DEG
        cf.controllerPid(ctl, sp, sen, st, k)
        cf.powerDistribution(ctl, unc)
        cf.powerDistributionCap(unc, pwm)
        ft = [thrust_n(v) for v in (pwm.motors.m1, pwm.motors.m2, pwm.motors.m3, pwm.motors.m4)]
        for _ in range(sub):
            f = [fi + (ti - fi) * a_m for fi, ti in zip(f, ft)]
            # m1 front right, m2 back right, m3 back left, m4 front left (powerDistributionLegacy)
            tx = ARM_M * (f[2] + f[3] - f[0] - f[1])
            ty = ARM_M * (f[1] + f[2] - f[0] - f[3])
            tz = YAW_TORQUE_M * (f[1] + f[3] - f[0] - f[2])
            w = [w[0] + tx / ixx * dt, w[1] + ty / iyy * dt, w[2] + tz / izz * dt]
            ang = [ang[0] + w[0] * dt, ang[1] + w[1] * dt, ang[2] + w[2] * dt]
        if k >= pre:
            t.append((k - pre + 1) * 0.001)
            y.append(ang[axis - dynamics.ROLL] / DEG)
    return np.array(t), np.array(y)


# ----------------------------------------------------------------------------------- d) estimators
FLOW_NOISE_COUNTS = 1.0       # PMW3901 count noise (assumption; the Kalman assumes 2, flowStdFixed)
GYRO_NOISE_DEG_S = 0.2        # BMI088: 0.014 deg/s/sqrt(Hz) over ~230 Hz
ACC_NOISE_G = 0.0025          # BMI088: 160 ug/sqrt(Hz) over ~230 Hz


def hover_truth(seed: int, seconds: float = 30.0, settle_s: float = 3.0):
    """A hover flight of the Python path (hover setpoints at 0.5 m): the true state at every 2 ms
    tick and the Python estimate at every 10 ms, from take-off; the window starts after settle_s."""
    fw = Firmware(load_scene("empty"), seed=seed)
    truth, est = [list(fw.state_values)], []
    for k in range(round((settle_s + seconds) / 0.01)):
        _generic(fw, commander.HOVER, 0.0, 0.0, 0.0, 0.5)
        for _ in range(5):
            fw.advance(0.002)
            truth.append(list(fw.state_values))
        est.append(list(fw.estimate_values))
    return np.array(truth), np.array(est), fw


def _body(v, ang):
    r, p, y = ang
    cr, sr, cp, sp_, cy, sy = math.cos(r), math.sin(r), math.cos(p), math.sin(p), math.cos(y), math.sin(y)
    fx, fy, fz = v
    return (cy * cp * fx + sy * cp * fy - sp_ * fz,
            (cy * sp_ * sr - sy * cr) * fx + (sy * sp_ * sr + cy * cr) * fy + cp * sr * fz,
            (cy * sp_ * cr + sy * sr) * fx + (sy * sp_ * cr - cy * sr) * fy + cp * cr * fz)


def kalman_on(cf, truth: np.ndarray, seed: int) -> np.ndarray:
    """estimator_kalman.c's loop at 1 kHz on measurements of `truth` (2 ms ticks): IMU every ms
    (held across the 2 ms tick, noise each ms), predict at 100 Hz, flow at 100 Hz, ToF at 40 Hz.
    Returns the externalized x, y, z, vx, vy, vz, roll, pitch (internal sense) at every 10 ms."""
    rng = np.random.default_rng((seed, 34))
    core, par = cf.kalmanCoreData_t(), cf.kalmanCoreParams_t()
    cf.kalmanCoreDefaultParams(par)
    par.initialX, par.initialY, par.initialZ = float(truth[0, 0]), float(truth[0, 1]), float(truth[0, 2])
    cf.kalmanCoreInit(core, par, 0)
    acc_s, gyro_s = cf.Axis3fSubSampler_t(), cf.Axis3fSubSampler_t()
    cf.axis3fSubSamplerInit(acc_s, GRAVITY)
    cf.axis3fSubSamplerInit(gyro_s, DEG)
    st, acc_latest, gyro_latest = cf.state_t(), cf.Axis3f(), cf.Axis3f()
    flow, tof = cf.flowMeasurement_t(), cf.tofMeasurement_t()
    noise = sensors.SensorNoise()
    out = []
    next_pred = 10
    n_ms = (len(truth) - 1) * 2
    for ms in range(1, n_ms + 1):
        i = (ms + 1) // 2                    # the 2 ms tick whose interval contains this ms
        s0, s1 = truth[i - 1], truth[i]
        dv = (s1[3:6] - s0[3:6]) / 0.002
        if s1[2] <= 0.0 and s0[2] <= 0.0:
            dv = np.zeros(3)
        ang = s1[6:9]
        fb = _body((dv[0] / GRAVITY, dv[1] / GRAVITY, dv[2] / GRAVITY + 1.0), ang)
        rates = (s1[6:9] - s0[6:9]) / 0.002
        rates[2] = ((s1[8] - s0[8] + math.pi) % (2 * math.pi) - math.pi) / 0.002
        wa, wg = rng.standard_normal(3), rng.standard_normal(3)
        a = cf.Axis3f()
        a.x, a.y, a.z = (fb[j] + ACC_NOISE_G * wa[j] for j in range(3))
        g = cf.Axis3f()
        g.x, g.y, g.z = (rates[j] / DEG + GYRO_NOISE_DEG_S * wg[j] for j in range(3))
        gyro_latest.x, gyro_latest.y, gyro_latest.z = g.x, g.y, g.z
        flying = bool(s1[2] > 0.02)
        if ms >= next_pred:
            cf.axis3fSubSamplerFinalize(acc_s)
            cf.axis3fSubSamplerFinalize(gyro_s)
            cf.kalmanCorePredict(core, par, acc_s.subSample, gyro_s.subSample, ms, flying)
            next_pred = ms + 10
        cf.kalmanCoreAddProcessNoise(core, par, ms)
        cf.axis3fSubSamplerAccumulate(gyro_s, g)
        cf.axis3fSubSamplerAccumulate(acc_s, a)
        if ms % 10 == 0 and s1[2] >= 0.08:   # flowdeck task every 10 ms; the PMW3901 sees the floor
            vb = _body(s1[3:6], ang)
            nx, ny = sensors.flow_counts_one(vb[0], vb[1], s1[2], math.cos(ang[0]) * math.cos(ang[1]),
                                             rates[0], rates[1], 0.01, FLOW_NOISE_COUNTS, rng)
            flow.dpixelx, flow.dpixely, flow.dt = float(nx), float(ny), 0.01
            flow.stdDevX = flow.stdDevY = fwloop.FLOW_STD_COUNTS
            cf.kalmanCoreUpdateWithFlow(core, flow, gyro_latest)
        if ms % 25 == 0:                    # zranger2 task every 25 ms
            mm = sensors.zrange_one(s1.tolist(), noise, rng)
            if mm < sensors.ZRANGE_MAX_MM:
                d = mm * 0.001
                tof.distance, tof.timestamp = d, ms
                tof.stdDev = fwloop.zrange_std_m(d)
                cf.kalmanCoreUpdateWithTof(core, tof)
        cf.kalmanCoreFinalize(core)
        if ms % 10 == 0:
            cf.kalmanCoreExternalizeState(core, st, acc_latest)
            out.append([st.position.x, st.position.y, st.position.z, st.velocity.x, st.velocity.y,
                        st.velocity.z, st.attitude.roll * DEG, -st.attitude.pitch * DEG])
    return np.array(out)


def estimator_errors(truth: np.ndarray, est: np.ndarray, settle_s: float = 3.0) -> dict:
    """Over the hover window: RMS errors of x, y, vx, vy, z and the x/y drift (the error's change
    from the window's start to its end, m)."""
    tr = truth[5::5][:len(est)]            # truth at the 10 ms control steps
    k0 = round(settle_s / 0.01)
    cols = {"x": (0, 0), "y": (1, 1), "z": (2, 2), "vx": (3, 3), "vy": (4, 4)}
    e = {n: est[k0:, j] - tr[k0:, i] for n, (i, j) in cols.items()}
    res = {f"rms_{n}": float(np.sqrt(np.mean(v ** 2))) for n, v in e.items()}
    dx, dy = e["x"][-1] - e["x"][0], e["y"][-1] - e["y"][0]
    res["drift_xy_m"] = float(math.hypot(dx, dy))
    return res


# ----------------------------------------------------------------------------------- main
def python_figures() -> dict:
    """The Python path's own figures (no firmware needed): what the always-run tests check."""
    out = {}
    for name, axis in (("roll", dynamics.ROLL), ("pitch", dynamics.PITCH)):
        t, y = python_step(axis)
        out[f"step_{name}"] = two_point(t, y, STEP_DEG)
    return out


def python_hover_drift(seeds: int) -> list:
    return [estimator_errors(*hover_truth(s)[:2]) for s in range(seeds)]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--firmware", default=os.environ.get("CRAZY_SAFEGIL_FIRMWARE_CHECKOUT"))
    ap.add_argument("--bindings")
    ap.add_argument("--out", default="build/bench/firmware_vs_python")
    ap.add_argument("--seeds", type=int, default=4)
    ap.add_argument("--write-test-data", metavar="DIR",
                    help=f"write {STREAM_FILE} (the scripted flight's first {STREAM_RECORDS / 100:g} s with the "
                         f"firmware's answers) and {FIGURES_FILE} (the reference figures) into DIR (tests/data)")
    a = ap.parse_args(argv)
    t_start = time.perf_counter()
    try:
        cf, so = load_firmware(a.firmware, a.bindings)
        statics = FirmwareStatics(cf, so)
    except UserError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    fig: dict = {"firmware_checkout": a.firmware, "tau_motor_s": TAU_MOTOR_S, "step_deg": STEP_DEG}

    # a) + b)
    streams = {"scripted_w22": fly_scripted(), "upstream_motioncommander": fly_upstream()}
    replays = {}
    fig["controller"] = {}
    for name, rec in streams.items():
        fwo = replay_firmware(cf, statics, rec)
        pyo = replay_python(rec)
        py36 = replay_python(rec, thrust_base=36000.0)
        replays[name] = (rec, pyo, py36, fwo)
        fresh = after_reinit(rec)
        fig["controller"][name] = {"python": compare(pyo, fwo), "python_thrust_base_36000": compare(py36, fwo),
                                   "base_36000_1s_after_reinit": compare(py36, fwo, fresh)}

    # c)
    fig["step"] = {}
    steps_plot = None
    for name, axis in (("roll", dynamics.ROLL), ("pitch", dynamics.PITCH)):
        tp, yp = python_step(axis)
        fig["step"][f"python_{name}"] = two_point(tp, yp, STEP_DEG)
        for tm in (0.01, TAU_MOTOR_S, 0.04):
            tf, yf = firmware_step(cf, axis, tau_motor_s=tm)
            fig["step"][f"firmware_{name}_tau_motor_{tm:g}"] = two_point(tf, yf, STEP_DEG)
            if tm == TAU_MOTOR_S:
                if axis == dynamics.ROLL:
                    steps_plot = (tp, yp, tf, yf)
                # the first-order time constant (no delay) closest to the firmware's response, 0-0.5 s
                taus = np.arange(0.05, 0.25, 0.005)
                m = tf <= 0.5
                sse = [np.sum((yf[m] - STEP_DEG * (1 - np.exp(-tf[m] / tau))) ** 2) for tau in taus]
                fig["step"][f"firmware_{name}_best_first_order_tau_s"] = float(taus[int(np.argmin(sse))])

    # d)
    fig["hover"] = {"python": [], "kalman": []}
    hover_plot = None
    for seed in range(a.seeds):
        truth, est, _ = hover_truth(seed)
        kal = kalman_on(cf, truth, seed)
        fig["hover"]["python"].append(estimator_errors(truth, est))
        fig["hover"]["kalman"].append(estimator_errors(truth, kal))
        if seed == 0:
            hover_plot = (truth, est, kal)
    for k in ("python", "kalman"):
        runs = fig["hover"][k]
        fig["hover"][f"{k}_median"] = {m: float(np.median([r[m] for r in runs])) for m in runs[0]}
    fig["python_path"] = python_figures()
    fig["wall_s"] = time.perf_counter() - t_start
    json.dump(fig, open(out / "figures.json", "w"), indent=1)
    if a.write_test_data:
        write_test_data(Path(a.write_test_data), cf, statics, streams["scripted_w22"], fig)
    _print_table(fig)
    _plots(out, replays, steps_plot, hover_plot)
    print(f"wrote {out}/figures.json and 4 PNGs in {fig['wall_s']:.0f} s")
    return 0


STREAM_FILE = "firmware_stream_w22.json"
FIGURES_FILE = "sim_vs_firmware_figures.json"
STREAM_RECORDS = 250
SP_FIELDS = tuple(commander.Setpoint.__dataclass_fields__)
SOURCE = "benchmarks/firmware_vs_python.py --firmware CHECKOUT --write-test-data tests/data"


def _r(v: float) -> float:
    return float(f"{v:.7g}")


def stream_to_json(rec: list) -> dict:
    return {"fields": ["t", *SP_FIELDS, "est[9]", "gyro[3]"],
            "records": [[_r(r["t"])] + [_r(float(r["sp"][f])) for f in SP_FIELDS] + [_r(v) for v in r["est"]]
                        + [_r(v) for v in r["gyro"]] for r in rec]}


def stream_from_json(d: dict) -> list:
    n = len(SP_FIELDS)
    out = []
    for row in d["records"]:
        sp = dict(zip(SP_FIELDS, row[1:1 + n]))
        sp["velocity_body"] = bool(sp["velocity_body"])
        out.append({"t": row[0], "sp": sp, "est": row[1 + n:10 + n], "gyro": row[10 + n:13 + n]})
    return out


def write_test_data(d: Path, cf, statics, rec: list, fig: dict) -> None:
    """The committed stream (rounded, then replayed from the rounded values so that the stored
    firmware answers are exactly those to the stored stream) and the reference figures."""
    doc = stream_to_json(rec[:STREAM_RECORDS])
    small = stream_from_json(doc)
    fwo = replay_firmware(cf, statics, small)
    doc = {"source": SOURCE, "firmware_commit": _commit(fig.get("firmware_checkout")), **doc,
           "firmware_out_fields": list(COLS), "firmware_out": [[_r(v) for v in row] for row in fwo]}
    d.mkdir(parents=True, exist_ok=True)
    (d / STREAM_FILE).write_text(json.dumps(doc, separators=(",", ":")) + "\n")
    py36 = replay_python(small, thrust_base=36000.0)
    ref = {"source": SOURCE, "firmware_commit": doc["firmware_commit"],
           "step": fig["step"], "python_path": fig["python_path"],
           "hover_median": {"python": fig["hover"]["python_median"], "kalman": fig["hover"]["kalman_median"]},
           "hover_seeds": len(fig["hover"]["python"]),
           "stream_python_base_36000_vs_firmware": compare(py36, fwo, after_reinit(small)),
           "controller": fig["controller"]}
    (d / FIGURES_FILE).write_text(json.dumps(ref, indent=1) + "\n")


def _commit(checkout: str | None) -> str | None:
    if not checkout:
        return None
    r = subprocess.run(["git", "-C", checkout, "rev-parse", "HEAD"], capture_output=True, text=True)
    return r.stdout.strip() or None


def _print_table(fig: dict) -> None:
    print("b) controller replay: Python - firmware, RMS / max over flying samples")
    print(f"{'stream':<26}{'variant':<28}" + "".join(f"{c:>16}" for c in COLS[:5]))
    for name, v in fig["controller"].items():
        for var, c in v.items():
            print(f"{name:<26}{var.replace('python_thrust_base_', 'base '):<28}"
                  + "".join(f"{c[k]['rms']:>8.2f}/{c[k]['max']:<7.1f}" for k in COLS[:5]))
    print("c) step response, 10 deg: delay / time constant / t63 / overshoot")
    for name, s in fig["step"].items():
        if isinstance(s, dict):
            print(f"  {name:<36} {s['delay_s'] * 1e3:6.1f} ms {s['tau_s'] * 1e3:6.1f} ms {s['t63_s'] * 1e3:6.1f} ms "
                  f"{s['overshoot'] * 100:5.1f} %")
        else:
            print(f"  {name:<36} {s * 1e3:6.1f} ms")
    print("d) 30 s hover, medians over seeds: RMS error x, y, z (m), vx, vy (m/s); x/y drift (m)")
    for k in ("python", "kalman"):
        m = fig["hover"][f"{k}_median"]
        print(f"  {k:<8} x {m['rms_x']:.4f} y {m['rms_y']:.4f} z {m['rms_z']:.4f} vx {m['rms_vx']:.4f} "
              f"vy {m['rms_vy']:.4f} drift {m['drift_xy_m']:.4f}")


def _plots(out: Path, replays: dict, steps, hover) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    rec, pyo, _, fwo = replays["scripted_w22"]
    t = np.array([r["t"] for r in rec])
    fig, ax = plt.subplots(4, 1, figsize=(7, 7), sharex=True)
    for i, (lab, j) in enumerate((("roll (deg)", 0), ("pitch (deg)", 1), ("thrust (PWM)", 3), ("m1 (PWM)", 4))):
        ax[i].plot(t, pyo[:, j], lw=0.8, label="Python")
        ax[i].plot(t, fwo[:, j], lw=0.8, label="firmware", alpha=0.8)
        ax[i].set_ylabel(lab)
    ax[0].legend(loc="upper right")
    ax[-1].set_xlabel("t (s): scripted pilot, w22")
    fig.tight_layout()
    fig.savefig(out / "controller_replay.png", dpi=80)
    plt.close(fig)
    tp, yp, tf, yf = steps
    fig, ax = plt.subplots(figsize=(6, 3.2))
    ax.plot(tp, yp, label="Python path (dynamics.py)")
    ax.plot(tf, yf, label=f"firmware PID + rigid body, motors {TAU_MOTOR_S:g} s")
    ax.axhline(STEP_DEG, color="k", lw=0.5)
    ax.set_xlabel("t after the step (s)")
    ax.set_ylabel("roll (deg)")
    ax.legend()
    fig.tight_layout()
    fig.savefig(out / "attitude_step.png", dpi=80)
    plt.close(fig)
    truth, est, kal = hover
    tr = truth[5::5][:len(est)]
    th = np.arange(len(est)) * 0.01

    def errors_plot(name, rows, height_in, lw, kalman_label, xlabel):
        fig, ax = plt.subplots(len(rows), 1, figsize=(7, height_in), sharex=True)
        for i, (lab, j) in enumerate(rows):
            ax[i].plot(th, est[:, j] - tr[:, j], lw=lw, label="Python estimator")
            ax[i].plot(th, kal[:len(tr), j] - tr[:, j], lw=lw, label=kalman_label)
            ax[i].set_ylabel(lab)
        ax[0].legend()
        ax[-1].set_xlabel(xlabel)
        fig.tight_layout()
        fig.savefig(out / name, dpi=80)
        plt.close(fig)

    errors_plot("hover_estimate.png", (("x error (m)", 0), ("y error (m)", 1), ("z error (m)", 2)), 6, 0.8,
                "firmware Kalman (flow + ToF)", "t (s): hover at 0.5 m, seed 0")
    errors_plot("hover_velocity.png", (("vx error (m/s)", 3), ("vy error (m/s)", 4)), 4.5, 0.6,
                "firmware Kalman", "t (s)")


if __name__ == "__main__":
    sys.exit(main())
