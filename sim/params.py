"""The parameter table of the simulated Crazyflie 2.1 + Flow deck v2: names, types and defaults of
crazyflie-firmware, each bound to the part of the simulation it drives, or stored where the
simulation has no such part ("answered but inert": readable, writable, persistent where the
firmware's is, but without effect; docs/simulator.md lists which are which).

Deck presence parameters of the decks that are not attached (FirmwareConfig.decks) read 0, as on a
drone without them.
Read-only parameters have no default value (the firmware answers ENOENT).
"""
from __future__ import annotations

from typing import TYPE_CHECKING

from crazy_safegil.sim.commander import FlightMode
from crazy_safegil.sim.crtp import FLOAT, INT8, UINT8, UINT16, UINT32
from crazy_safegil.sim.highlevel import HighLevelCommander
from crazy_safegil.sim.services import ParamVar
from crazy_safegil.sim.supervisor import SupervisorParams

if TYPE_CHECKING:
    from crazy_safegil.sim.drone import SimulatedCrazyflie

DECKS = ("bcAI", "bcActiveMarker", "bcBuzzer", "bcCPPM", "bcColorLedBot", "bcColorLedTop", "bcDWM1000",
         "bcFlow", "bcFlow2", "bcGTGPS", "bcLedRing", "bcLighthouse4", "bcLoco", "bcMultiranger", "bcOA",
         "bcUSD", "bcZRanger", "bcZRanger2")

# Inert parameters: (group, name, type, default, persistent). Values as in the firmware's sources
# (platform_defaults_cf2.h for the controller gains).
_INERT = [
    ("cpu", "flash", UINT16, 1024, None), ("cpu", "id0", UINT32, 0x0053494D, None),
    ("cpu", "id1", UINT32, 0x43465332, None), ("cpu", "id2", UINT32, 0x00000001, None),
    ("firmware", "revision0", UINT32, 0, None), ("firmware", "revision1", UINT16, 0, None),
    ("firmware", "modified", UINT8, 1, None),
    ("system", "selftestPassed", INT8, 1, None),
    ("system", "taskDump", UINT8, 0, False), ("system", "assertInfo", UINT8, 0, False),
    ("system", "testLogParam", UINT8, 0, False), ("system", "doAssert", UINT8, 0, False),
    ("system", "storageStats", UINT8, 0, False), ("system", "storageReformat", UINT8, 0, False),
    ("imu_sensors", "BMP3XX", UINT8, 1, None), ("imu_sensors", "imuPhi", FLOAT, 0.0, True),
    ("imu_sensors", "imuTheta", FLOAT, 0.0, True), ("imu_sensors", "imuPsi", FLOAT, 0.0, True),
    ("commander", "enHighLevel", UINT8, 0, False),
    ("kalman", "robustTdoa", UINT8, 0, False), ("kalman", "robustTwr", UINT8, 0, False),
    ("kalman", "pNAcc_xy", FLOAT, 0.5, True), ("kalman", "pNAcc_z", FLOAT, 1.0, True),
    ("kalman", "pNVel", FLOAT, 0.0, True), ("kalman", "pNPos", FLOAT, 0.0, True),
    ("kalman", "pNAtt", FLOAT, 0.0, True), ("kalman", "mNBaro", FLOAT, 2.0, True),
    ("kalman", "mNGyro_rollpitch", FLOAT, 0.1, True), ("kalman", "mNGyro_yaw", FLOAT, 0.1, True),
    ("kalman", "initialX", FLOAT, 0.0, False), ("kalman", "initialY", FLOAT, 0.0, False),
    ("kalman", "initialZ", FLOAT, 0.0, False), ("kalman", "initialYaw", FLOAT, 0.0, False),
    ("kalman", "maxPos", FLOAT, 100.0, False), ("kalman", "maxVel", FLOAT, 10.0, False),
    ("motion", "disable", UINT8, 0, False), ("motion", "adaptive", UINT8, 1, False),
    ("motion", "flowStdFixed", FLOAT, 2.0, True),
    ("pm", "lowVoltage", FLOAT, 3.2, True), ("pm", "criticalLowVoltage", FLOAT, 3.0, True),
    ("powerDist", "idleThrust", UINT32, 0, True),
    ("motorPowerSet", "enable", UINT8, 0, False), ("motorPowerSet", "m1", UINT16, 0, False),
    ("motorPowerSet", "m2", UINT16, 0, False), ("motorPowerSet", "m3", UINT16, 0, False),
    ("motorPowerSet", "m4", UINT16, 0, False),
    ("health", "startPropTest", UINT8, 0, False), ("health", "startBatTest", UINT8, 0, False),
    ("health", "propTestThreshold", FLOAT, 1.0, True), ("health", "propTestThresholdL", FLOAT, 1.0, True),
    ("health", "propTestPWMRatio", UINT16, 0, True), ("health", "batTestPWMRatio", UINT16, 40000, True),
    ("memTst", "resetW", UINT8, 0, False),
]
for _axis, (_kp, _ki, _kd) in {"roll": (6.0, 3.0, 0.0), "pitch": (6.0, 3.0, 0.0), "yaw": (6.0, 1.0, 0.35)}.items():
    _INERT += [("pid_attitude", f"{_axis}_kp", FLOAT, _kp, True), ("pid_attitude", f"{_axis}_ki", FLOAT, _ki, True),
               ("pid_attitude", f"{_axis}_kd", FLOAT, _kd, True), ("pid_attitude", f"{_axis}_kff", FLOAT, 0.0, True)]
_INERT += [("pid_attitude", "yawMaxDelta", FLOAT, 0.0, True), ("pid_attitude", "attFiltEn", INT8, 0, True),
           ("pid_attitude", "attFiltCut", FLOAT, 15.0, True)]
for _axis, (_kp, _ki, _kd) in {"roll": (250.0, 500.0, 2.5), "pitch": (250.0, 500.0, 2.5),
                               "yaw": (120.0, 16.7, 0.0)}.items():
    _INERT += [("pid_rate", f"{_axis}_kp", FLOAT, _kp, True), ("pid_rate", f"{_axis}_ki", FLOAT, _ki, True),
               ("pid_rate", f"{_axis}_kd", FLOAT, _kd, True), ("pid_rate", f"{_axis}_kff", FLOAT, 0.0, True)]
_INERT += [("pid_rate", "rateFiltEn", INT8, 0, True), ("pid_rate", "omxFiltCut", FLOAT, 160.0, True),
           ("pid_rate", "omyFiltCut", FLOAT, 160.0, True), ("pid_rate", "omzFiltCut", FLOAT, 160.0, True)]
for _v, (_kp, _ki) in {"vx": (25.0, 1.0), "vy": (25.0, 1.0), "vz": (25.0, 15.0)}.items():
    _INERT += [("velCtlPid", f"{_v}Kp", FLOAT, _kp, True), ("velCtlPid", f"{_v}Ki", FLOAT, _ki, True),
               ("velCtlPid", f"{_v}Kd", FLOAT, 0.0, True), ("velCtlPid", f"{_v}KFF", FLOAT, 0.0, True)]
for _p, (_kp, _ki) in {"x": (2.0, 0.0), "y": (2.0, 0.0), "z": (2.0, 0.5)}.items():
    _INERT += [("posCtlPid", f"{_p}Kp", FLOAT, _kp, True), ("posCtlPid", f"{_p}Ki", FLOAT, _ki, True),
               ("posCtlPid", f"{_p}Kd", FLOAT, 0.0, True), ("posCtlPid", f"{_p}Kff", FLOAT, 0.0, True)]
_INERT += [("posCtlPid", "thrustBase", UINT16, 36000, True), ("posCtlPid", "thrustMin", UINT16, 20000, True),
           ("posCtlPid", "rLimit", FLOAT, 20.0, True), ("posCtlPid", "pLimit", FLOAT, 20.0, True),
           ("posCtlPid", "xVelMax", FLOAT, 1.0, True), ("posCtlPid", "yVelMax", FLOAT, 1.0, True),
           ("posCtlPid", "zVelMax", FLOAT, 1.0, True)]
for _n in ("rateRoll", "ratePitch"):
    _INERT.append(("cppm", _n, FLOAT, 720.0, True))
_INERT += [("cppm", "angPitch", FLOAT, 50.0, True), ("cppm", "angRoll", FLOAT, 50.0, True),
           ("cppm", "rateYaw", FLOAT, 400.0, True)]

# Live parameters bound to attributes of firmware objects: group -> (object path, {name: (attr, type)}).
_FLIGHTMODE = {"althold": ("althold", UINT8), "poshold": ("poshold", UINT8), "posSet": ("pos_set", UINT8),
               "yawMode": ("yaw_mode", UINT8), "stabModeRoll": ("stab_mode_roll", UINT8),
               "stabModePitch": ("stab_mode_pitch", UINT8), "stabModeYaw": ("stab_mode_yaw", UINT8)}
_SUPERVISOR = {"prefltTimeout": ("preflight_timeout_ms", UINT16), "landedTimeout": ("landed_timeout_ms", UINT16),
               "tmblChckEn": ("tumble_check", UINT8), "spinupTimeout": ("spinup_timeout_ms", UINT16),
               "crashDetectGs": ("crash_detect_gs", FLOAT)}
_HL = {"vtoff": ("vtoff_m_s", FLOAT), "vland": ("vland_m_s", FLOAT), "groupmask": ("group_mask", UINT8)}


class ParamStore:
    """Values of the inert parameters; `reboot()` restores the firmware's defaults."""

    def __init__(self):
        self.values = {f"{g}.{n}": d for g, n, _, d, _ in _INERT}

    def reboot(self) -> None:
        self.values.update({f"{g}.{n}": d for g, n, _, d, _ in _INERT})


def build(drone: "SimulatedCrazyflie", store: ParamStore) -> list[ParamVar]:
    fw = drone.fw
    const = lambda c: (lambda: c)  # noqa: E731
    out = [ParamVar("deck", d, UINT8, const(int(d in fw.config.decks))) for d in DECKS]

    def stored(group, name, vtype, default, persistent):
        key = f"{group}.{name}"
        write = None if persistent is None else (lambda v, key=key: store.values.__setitem__(key, v))
        return ParamVar(group, name, vtype, lambda key=key: store.values[key], write,
                        default=None if persistent is None else default, persistent=bool(persistent))

    out += [stored(*row) for row in _INERT]

    def live(group, table, owner, persistent, defaults):
        for name, (attr, vtype) in table.items():
            out.append(ParamVar(group, name, vtype, lambda attr=attr: getattr(owner(), attr),
                                lambda v, attr=attr, vtype=vtype: setattr(owner(), attr, _cast(v, vtype)),
                                default=getattr(defaults, attr), persistent=persistent))

    live("flightmode", _FLIGHTMODE, lambda: fw.rpyt.flightmode, False, FlightMode())
    live("supervisor", _SUPERVISOR, lambda: fw.supervisor.params, True, SupervisorParams())
    live("hlCommander", _HL, lambda: fw.hl, False, HighLevelCommander())

    def set_stop(v):
        fw.supervisor.param_emergency_stop = int(v)

    def reset_estimation(v):
        if v:
            fw.reset_estimator()

    def set_reset(v):
        if v:
            drone.reset()

    def set_auto_reset(v):
        fw.config.auto_reset_s = None if v <= 0 else float(v)

    def set_drop(v):
        if v > 0:
            drone.drop_link(v / 1000.0)

    def set_upright(v):
        if v:
            fw.put_upright()

    out += [
        ParamVar("stabilizer", "estimator", UINT8, lambda: fw.estimator_type,
                 lambda v: fw.select_estimator(int(v)), default=0),
        ParamVar("stabilizer", "controller", UINT8, lambda: fw.controller_type,
                 lambda v: fw.select_controller(int(v)), default=0),
        ParamVar("stabilizer", "stop", UINT8, lambda: fw.supervisor.param_emergency_stop, set_stop, default=0),
        ParamVar("supervisor", "infdmp", UINT8, const(0), lambda v: fw.dump_supervisor() if v else None, default=0),
        ParamVar("kalman", "resetEstimation", UINT8, const(0), reset_estimation, default=0),
        # The simulator's own group; a real drone has none of these.
        ParamVar("sim", "noiseScale", FLOAT, lambda: fw.noise_scale, fw.set_noise_scale, default=1.0),
        ParamVar("sim", "reset", UINT8, const(0), set_reset, default=0),
        ParamVar("sim", "autoResetS", FLOAT, lambda: fw.config.auto_reset_s or 0.0, set_auto_reset, default=0.0),
        ParamVar("sim", "dropLinkMs", UINT16, const(0), set_drop, default=0),
        ParamVar("sim", "putUpright", UINT8, const(0), set_upright, default=0),
        ParamVar("sim", "lockstep", UINT8, lambda: int(drone.lockstep)),
        ParamVar("sim", "seed", UINT32, lambda: fw.seed),
    ]
    if fw.controller is not None:           # a flashed out-of-tree controller stage's own group
        out += fw.controller.params()
    if fw.app is not None and hasattr(fw.app, "params"):     # a flashed app's own group
        out += fw.app.params()
    return out


def _cast(v, vtype):
    return float(v) if vtype is FLOAT else int(v)
