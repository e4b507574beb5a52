"""The log table of the simulated Crazyflie 2.1 + Flow deck v2 (names, types and units of
crazyflie-firmware), each variable read from the simulated firmware when a log block is due.

Conventions are the firmware's: stateEstimate, stabilizer and ctrltarget pitch in its legacy
sense (positive = nose up), angles in degrees, rates in deg/s, accelerometer in g (body frame),
gyro in deg/s (body frame), thrust and motors in PWM units (0..65535). `kalman.var*` follow a
covariance model of the Flow-deck Kalman filter (large after `kalman.resetEstimation`, converging
within about two seconds), so `cflib.utils.reset_estimator` sees the estimate settle.
Values the simulation does not model read as the firmware reads them without that part
(range.front..up 0 without a Multi-ranger; controller.cmd_* 0: no rate loop is simulated).
"""
from __future__ import annotations

from typing import TYPE_CHECKING

from crazy_safegil.course import frames
from crazy_safegil.course.frames import PITCH, ROLL, TOF_LOG_VARS, VX, VY, VZ, YAW, X, Y, Z
from crazy_safegil.sim.crtp import FLOAT, INT8, INT16, INT32, UINT8, UINT16, UINT32
from crazy_safegil.sim.services import LogVar

if TYPE_CHECKING:
    from crazy_safegil.sim.drone import SimulatedCrazyflie

RAD = frames.RAD
# Internal (user-sense) pitch in rad -> the log's legacy pitch in deg (nose up +); and for rates.
WIRE_PITCH_DEG = frames.wire_pitch(RAD)
WIRE_PITCH_MRAD_PER_DEG = frames.wire_pitch(1000.0 / RAD)
_BATTERY_CURVE_V = (3.00, 3.78, 3.83, 3.87, 3.89, 3.92, 3.96, 4.00, 4.04, 4.10)


def battery_level_percent(vbat_v: float) -> int:
    """pm.batteryLevel: the firmware's LiPo charge curve, in steps of 10 %."""
    if vbat_v < _BATTERY_CURVE_V[0]:
        return 0
    if vbat_v > _BATTERY_CURVE_V[-1]:
        return 90
    charge = 0
    while vbat_v > _BATTERY_CURVE_V[charge]:
        charge += 1
    return 10 * charge


def build(drone: "SimulatedCrazyflie") -> list[LogVar]:
    fw = drone.fw
    def est(i, scale=1.0):
        return lambda: fw.estimate_values[i] * scale

    def true(i):
        return lambda: fw.state_values[i]

    def att(k, scale):
        return lambda: fw.imu[k] * scale

    def sp(attr, scale=1.0):
        return lambda: getattr(fw.ctrl_sp, attr) * scale

    def ctl(key, scale=1.0):
        return lambda: fw.ctrl_log[key] * scale

    def mm(i, scale=1000.0):
        return lambda: fw.estimate_values[i] * scale

    v = [LogVar("stateEstimate", n, FLOAT, f) for n, f in (
        ("x", est(X)), ("y", est(Y)), ("z", est(Z)), ("vx", est(VX)), ("vy", est(VY)), ("vz", est(VZ)),
        ("ax", lambda: fw.acc_world_g[0]), ("ay", lambda: fw.acc_world_g[1]), ("az", lambda: fw.acc_world_g[2]),
        ("roll", est(ROLL, RAD)), ("pitch", est(PITCH, WIRE_PITCH_DEG)), ("yaw", est(YAW, RAD)),
        ("qx", lambda: fw.quaternion()[0]), ("qy", lambda: fw.quaternion()[1]),
        ("qz", lambda: fw.quaternion()[2]), ("qw", lambda: fw.quaternion()[3]))]
    v += [LogVar("stateEstimateZ", n, INT16, f) for n, f in (
        ("x", mm(X)), ("y", mm(Y)), ("z", mm(Z)), ("vx", mm(VX)), ("vy", mm(VY)), ("vz", mm(VZ)),
        ("ax", lambda: fw.acc_world_g[0] * 9810.0), ("ay", lambda: fw.acc_world_g[1] * 9810.0),
        ("az", lambda: (fw.acc_world_g[2] + 1.0) * 9810.0),
        ("rateRoll", att("gx", 1000.0 / RAD)), ("ratePitch", att("gy", WIRE_PITCH_MRAD_PER_DEG)),
        ("rateYaw", att("gz", 1000.0 / RAD)))]
    v.append(LogVar("stateEstimateZ", "quat", UINT32, fw.quaternion_compressed))
    v += [
        LogVar("stabilizer", "roll", FLOAT, est(ROLL, RAD)),
        LogVar("stabilizer", "pitch", FLOAT, est(PITCH, WIRE_PITCH_DEG)),
        LogVar("stabilizer", "yaw", FLOAT, est(YAW, RAD)),
        LogVar("stabilizer", "thrust", FLOAT, lambda: fw.thrust_pwm),
    ]
    v += [LogVar("ctrltarget", n, FLOAT, f) for n, f in (
        ("x", sp("x")), ("y", sp("y")), ("z", sp("z")), ("vx", sp("vx")), ("vy", sp("vy")), ("vz", sp("vz")),
        ("ax", sp("ax")), ("ay", sp("ay")), ("az", sp("az")), ("roll", sp("roll", RAD)),
        ("pitch", sp("pitch", WIRE_PITCH_DEG)), ("yaw", sp("yaw_rate", RAD)), ("thrust", sp("thrust")))]
    v += [LogVar("ctrltarget", f"mode_{n}", UINT8, sp(f"mode_{n}"))
          for n in ("x", "y", "z", "roll", "pitch", "yaw", "quat")]
    v += [LogVar("controller", n, FLOAT, f) for n, f in (
        ("cmd_thrust", lambda: fw.thrust_pwm), ("cmd_roll", ctl("cmd")), ("cmd_pitch", ctl("cmd")),
        ("cmd_yaw", ctl("cmd")), ("r_roll", att("gx", 1.0 / RAD)), ("r_pitch", att("gy", frames.wire_pitch(1.0 / RAD))),
        ("r_yaw", att("gz", 1.0 / RAD)), ("accelz", att("az", 1.0)), ("actuatorThrust", lambda: fw.thrust_pwm),
        ("roll", ctl("roll", RAD)), ("pitch", ctl("pitch", WIRE_PITCH_DEG)), ("yaw", ctl("yaw", RAD)),
        ("rollRate", ctl("roll_rate", RAD)), ("pitchRate", ctl("pitch_rate", WIRE_PITCH_DEG)),
        ("yawRate", ctl("yaw_rate", RAD)))]
    v.append(LogVar("controller", "ctr_yaw", INT16, ctl("cmd")))
    v += [LogVar("posCtl", n, FLOAT, ctl(n)) for n in (
        "targetVX", "targetVY", "targetVZ", "targetX", "targetY", "targetZ", "bodyVX", "bodyVY", "bodyX", "bodyY")]
    v += [LogVar("acc", n, FLOAT, att(f"a{n}", 1.0)) for n in "xyz"]
    v += [LogVar("gyro", n, FLOAT, att(f"g{n}", 1.0)) for n in "xyz"]
    v += [LogVar("motor", f"m{i}", UINT16, lambda: fw.thrust_pwm) for i in range(1, 5)]
    v += [LogVar("motor", f"m{i}req", INT32, lambda: fw.thrust_pwm) for i in range(1, 5)]
    v += [
        LogVar("pm", "vbat", FLOAT, lambda: fw.vbat_v),
        LogVar("pm", "vbatMV", UINT16, lambda: fw.vbat_v * 1000.0),
        LogVar("pm", "state", INT8, lambda: 0 if fw.vbat_v > 3.1 else 3),
        LogVar("pm", "batteryLevel", UINT8, lambda: battery_level_percent(fw.vbat_v)),
        LogVar("pm", "chargeCurrent", FLOAT, lambda: 0.0),
    ]
    v += [
        LogVar("range", "zrange", UINT16, lambda: fw.zrange_mm),
        *(LogVar("range", n, UINT16, lambda: 0) for n in ("front", "back", "up", "left", "right")),
        LogVar("motion", "motion", UINT8, lambda: int(fw.config.flow_deck)),
        LogVar("motion", "deltaX", INT16, lambda: 0),
        LogVar("motion", "deltaY", INT16, lambda: 0),
        LogVar("motion", "squal", UINT8, fw.flow_squal),
        LogVar("motion", "std", FLOAT, lambda: 2.0),
    ]
    v += [LogVar("kalman", n, FLOAT, f) for n, f in (
        ("stateX", est(X)), ("stateY", est(Y)), ("stateZ", est(Z)),
        ("statePX", lambda: fw.body_velocity()[0]), ("statePY", lambda: fw.body_velocity()[1]),
        ("statePZ", lambda: fw.body_velocity()[2]),
        ("stateD0", lambda: 0.0), ("stateD1", lambda: 0.0), ("stateD2", lambda: 0.0),
        ("varX", lambda: fw.kalman_variance("pos_xy")), ("varY", lambda: fw.kalman_variance("pos_xy")),
        ("varZ", lambda: fw.kalman_variance("pos_z")), ("varPX", lambda: fw.kalman_variance("vel")),
        ("varPY", lambda: fw.kalman_variance("vel")), ("varPZ", lambda: fw.kalman_variance("vel")),
        ("varD0", lambda: fw.kalman_variance("att")), ("varD1", lambda: fw.kalman_variance("att")),
        ("varD2", lambda: fw.kalman_variance("att")),
        ("q0", lambda: fw.quaternion()[3]), ("q1", lambda: fw.quaternion()[0]),
        ("q2", lambda: fw.quaternion()[1]), ("q3", lambda: fw.quaternion()[2]))]
    v += [
        LogVar("supervisor", "info", UINT16, lambda: fw.supervisor.info),
        LogVar("supervisor", "accNorm", FLOAT, lambda: fw.supervisor.acc_norm_g),
        LogVar("sys", "canfly", UINT8, lambda: int(fw.supervisor.can_fly)),
        LogVar("sys", "isFlying", UINT8, lambda: int(fw.supervisor.is_flying)),
        LogVar("sys", "isTumbled", UINT8, lambda: int(fw.supervisor.is_tumbled)),
    ]
    v += [LogVar(*name.split("."), UINT16, (lambda i=i: int(fw.tof_mm[i]))) for i, name in enumerate(TOF_LOG_VARS)]
    # Privileged truth for scripted pilots and tests; a real drone has no such group.
    v += [
        LogVar("sim", "x", FLOAT, true(X)),
        LogVar("sim", "y", FLOAT, true(Y)),
        LogVar("sim", "z", FLOAT, true(Z)),
        LogVar("sim", "vx", FLOAT, true(VX)),
        LogVar("sim", "vy", FLOAT, true(VY)),
        LogVar("sim", "crashed", UINT8, lambda: fw.crash_code if fw.crashed else 0),
        LogVar("sim", "clearance", FLOAT, fw.clearance_m),
        LogVar("sim", "inGoal", UINT8, lambda: int(fw.in_goal())),
    ]
    if fw.controller is not None:           # a flashed out-of-tree controller stage's own group
        v += fw.controller.log_vars()
    assert len({(x.group, x.name) for x in v}) == len(v)
    return v
