"""The firmware's commander: setpoints, their decoders and their priorities.

After crazyflie-firmware `commander.c`, `crtp_commander_rpyt.c` and `crtp_commander_generic.c`.
A `Setpoint` is the firmware's `setpoint_t` in this simulator's internal conventions (SI units,
radians; roll positive accelerates -y, pitch positive = nose down accelerates +x, yaw positive
counter-clockwise; course/frames.py). Decoding converts the wire's conventions:

- the wire pitch of every attitude packet is the firmware's legacy pitch (positive = nose up),
  so internal pitch = frames.user_pitch(wire pitch) (cflib negates pitch for RPYT and manual setpoints only);
- the RPYT yaw rate is negated ("legacy rate input is inverted"), as are the legacy generic
  types 1, 2, 5 (cflib negated them too); the current generic types carry the firmware's own
  yaw rate (positive counter-clockwise), so `MotionCommander.turn_left` turns left.

Priorities: the high-level commander (1) yields to CRTP setpoints (2); a CRTP setpoint stops the
high-level planner; `notify_setpoint_stop` lowers the priority to 1 so that the high-level
commander takes over (its idle planner then sends the null setpoint: motors off).
"""
from __future__ import annotations

import math
import struct
from dataclasses import dataclass, field

from crazy_safegil.course import frames

DISABLE, ABS, VELOCITY = 0, 1, 2          # the firmware's stab_mode_t

PRIORITY_DISABLE, PRIORITY_LOWEST, PRIORITY_HIGHLEVEL, PRIORITY_CRTP = 0, 1, 1, 2

THRUST_MIN_PWM = 1000
THRUST_MAX_PWM = 60000
DEG = frames.DEG


@dataclass
class Setpoint:
    """The firmware's setpoint_t, internal conventions (m, m/s, m/s^2, rad, rad/s, PWM)."""
    mode_x: int = DISABLE
    mode_y: int = DISABLE
    mode_z: int = DISABLE
    mode_roll: int = DISABLE
    mode_pitch: int = DISABLE
    mode_yaw: int = DISABLE
    mode_quat: int = DISABLE
    x: float = 0.0
    y: float = 0.0
    z: float = 0.0
    vx: float = 0.0
    vy: float = 0.0
    vz: float = 0.0
    ax: float = 0.0
    ay: float = 0.0
    az: float = 0.0
    roll: float = 0.0
    pitch: float = 0.0
    yaw: float = 0.0
    roll_rate: float = 0.0
    pitch_rate: float = 0.0
    yaw_rate: float = 0.0
    thrust: float = 0.0
    velocity_body: bool = False

    def modes(self) -> tuple:
        return (self.mode_x, self.mode_y, self.mode_z, self.mode_roll, self.mode_pitch, self.mode_yaw,
                self.mode_quat, self.velocity_body)


NULL = Setpoint()


def app_setpoint(z_m: float, roll_rad: float = 0.0, pitch_rad: float = 0.0, yaw_rate_rad_s: float = 0.0) -> Setpoint:
    """What an on-board app's answer becomes (firmware.Firmware._run_app, the batched firmware drones of
    batch.py): height, roll and pitch absolute, yaw by rate."""
    return Setpoint(mode_z=ABS, z=z_m, mode_roll=ABS, mode_pitch=ABS, mode_yaw=VELOCITY, roll=roll_rad,
                    pitch=pitch_rad, yaw_rate=yaw_rate_rad_s)


# ---------------------------------------------------------------------------- RPYT (port 3)
@dataclass
class FlightMode:
    """The `flightmode` parameter group of the RPYT decoder (assisted modes of the PC client)."""
    althold: int = 0          # thrust stick -> vertical velocity (m/s) around mid-stick
    poshold: int = 0          # roll/pitch sticks -> velocity (30 deg = 1 m/s), hold when centred
    pos_set: int = 0          # roll/pitch/thrust -> absolute position
    yaw_mode: int = 2         # 0 carefree (unsupported), 1 plus, 2 x-mode
    stab_mode_roll: int = 1   # 0 rate, 1 angle
    stab_mode_pitch: int = 1
    stab_mode_yaw: int = 0


@dataclass
class RpytDecoder:
    flightmode: FlightMode = field(default_factory=FlightMode)
    thrust_locked: bool = True
    reset_pid: bool = False          # set by decode() on the first altitude-hold packet
    _alt_hold_was_on: bool = False

    def decode(self, roll_deg: float, wire_pitch_deg: float, wire_yaw: float, thrust: int) -> Setpoint:
        fm = self.flightmode
        if thrust == 0:
            self.thrust_locked = False
        sp = Setpoint()
        raw = int(thrust)
        sp.thrust = 0.0 if (self.thrust_locked or raw < THRUST_MIN_PWM) else float(min(raw, THRUST_MAX_PWM))
        if fm.althold:
            # The firmware resets the position PIDs on the first assisted packet; `reset_pid`
            # tells the controller to do the same.
            sp.thrust = 0.0
            sp.mode_z = VELOCITY
            sp.vz = (raw - 32767.0) / 32767.0
        self.reset_pid = bool(fm.althold) and not self._alt_hold_was_on
        self._alt_hold_was_on = bool(fm.althold)
        if fm.poshold:
            # The firmware's own mapping, world frame: velocity = wire angle / 30 (m/s per deg).
            sp.mode_x = sp.mode_y = VELOCITY
            sp.vx, sp.vy = wire_pitch_deg / 30.0, roll_deg / 30.0
        elif fm.pos_set and thrust != 0:
            sp.mode_x = sp.mode_y = sp.mode_z = ABS
            sp.x, sp.y, sp.z = frames.user_pitch(wire_pitch_deg), roll_deg, raw / 1000.0
            sp.mode_yaw = ABS
            sp.yaw = wire_yaw * DEG
            sp.thrust = 0.0
        else:
            if fm.stab_mode_roll == 0:
                sp.mode_roll, sp.roll_rate = VELOCITY, roll_deg * DEG
            else:
                sp.mode_roll, sp.roll = ABS, roll_deg * DEG
            if fm.stab_mode_pitch == 0:
                sp.mode_pitch, sp.pitch_rate = VELOCITY, frames.user_pitch(wire_pitch_deg) * DEG
            else:
                sp.mode_pitch, sp.pitch = ABS, frames.user_pitch(wire_pitch_deg) * DEG
        if not fm.pos_set:
            if fm.stab_mode_yaw == 0:
                sp.mode_yaw, sp.yaw_rate = VELOCITY, -wire_yaw * DEG    # legacy rate input is inverted
                if fm.yaw_mode == 1:
                    _rotate_plus_mode(sp)
            else:
                sp.mode_yaw, sp.yaw = ABS, wire_yaw * DEG
        return sp


def _rotate_plus_mode(sp: Setpoint) -> None:
    c, s = math.cos(math.pi / 4), math.sin(math.pi / 4)
    # The firmware rotates its own (legacy-pitch) attitude; in internal pitch the sign flips.
    r, p = sp.roll, frames.wire_pitch(sp.pitch)
    sp.roll, sp.pitch = r * c - p * s, frames.user_pitch(p * c + r * s)


# ---------------------------------------------------------------------------- generic (port 7)
STOP, VELOCITY_WORLD_LEGACY, ZDISTANCE_LEGACY, CPPM_EMU, ALT_HOLD, HOVER_LEGACY, FULL_STATE, POSITION, \
    VELOCITY_WORLD, ZDISTANCE, HOVER, MANUAL = range(12)

# Payload layout (after the type byte) of each generic setpoint type, as struct formats.
GENERIC_FORMATS = {
    STOP: "<", VELOCITY_WORLD_LEGACY: "<ffff", ZDISTANCE_LEGACY: "<ffff", ALT_HOLD: "<ffff",
    HOVER_LEGACY: "<ffff", FULL_STATE: "<hhhhhhhhhIhhh", POSITION: "<ffff", VELOCITY_WORLD: "<ffff",
    ZDISTANCE: "<ffff", HOVER: "<ffff", MANUAL: "<fffHB",
}
GENERIC_NAMES = {
    STOP: "stop", VELOCITY_WORLD_LEGACY: "velocity world (legacy)", ZDISTANCE_LEGACY: "zdistance (legacy)",
    CPPM_EMU: "CPPM emulation", ALT_HOLD: "altitude hold", HOVER_LEGACY: "hover (legacy)",
    FULL_STATE: "full state", POSITION: "position", VELOCITY_WORLD: "velocity world", ZDISTANCE: "zdistance",
    HOVER: "hover", MANUAL: "manual",
}
CPPM_MAX_AUX = 10
CPPM_ANGLE_DEG = 50.0
CPPM_RATE_DEG_S = 720.0
CPPM_YAW_RATE_DEG_S = 400.0


def decode_generic(kind: int, payload: bytes) -> Setpoint | str:
    """A generic setpoint packet (type byte already split off) -> Setpoint, or the reason it is bad.

    The firmware ASSERTs on a wrong size (a reboot); here it is a counted bad packet.
    """
    if kind == CPPM_EMU:
        return _decode_cppm(payload)
    fmt = GENERIC_FORMATS.get(kind)
    if fmt is None:
        return f"unsupported generic setpoint type {kind}"
    if len(payload) != struct.calcsize(fmt):
        return f"malformed {GENERIC_NAMES[kind]} setpoint"
    v = struct.unpack(fmt, payload)
    if not all(map(math.isfinite, v)):
        return "non-finite setpoint"
    sp = Setpoint()
    if kind == STOP:
        return sp
    if kind in (VELOCITY_WORLD, VELOCITY_WORLD_LEGACY):
        vx, vy, vz, yr = v
        sp.mode_x = sp.mode_y = sp.mode_z = VELOCITY
        sp.vx, sp.vy, sp.vz = vx, vy, vz
        sp.mode_yaw, sp.yaw_rate = VELOCITY, (yr if kind == VELOCITY_WORLD else -yr) * DEG
    elif kind in (ZDISTANCE, ZDISTANCE_LEGACY, ALT_HOLD):
        roll, pitch, yr, zv = v
        if kind == ALT_HOLD:
            sp.mode_z, sp.vz = VELOCITY, zv
        else:
            sp.mode_z, sp.z = ABS, zv
        sp.mode_yaw, sp.yaw_rate = VELOCITY, (-yr if kind == ZDISTANCE_LEGACY else yr) * DEG
        sp.mode_roll = sp.mode_pitch = ABS
        sp.roll, sp.pitch = frames.attitude_rad_from_wire(roll, pitch)
    elif kind in (HOVER, HOVER_LEGACY):
        vx, vy, yr, zd = v
        sp.mode_z, sp.z = ABS, zd
        sp.mode_yaw, sp.yaw_rate = VELOCITY, (yr if kind == HOVER else -yr) * DEG
        sp.mode_x = sp.mode_y = VELOCITY
        sp.vx, sp.vy = vx, vy
        sp.velocity_body = True
    elif kind == POSITION:
        x, y, z, yaw = v
        sp.mode_x = sp.mode_y = sp.mode_z = ABS
        sp.x, sp.y, sp.z = x, y, z
        sp.mode_yaw, sp.yaw = ABS, yaw * DEG
    elif kind == FULL_STATE:
        x, y, z, vx, vy, vz, ax, ay, az, quat, rr, pr, yr = v
        sp.mode_x = sp.mode_y = sp.mode_z = ABS
        sp.x, sp.y, sp.z = x / 1000.0, y / 1000.0, z / 1000.0
        sp.vx, sp.vy, sp.vz = vx / 1000.0, vy / 1000.0, vz / 1000.0
        sp.ax, sp.ay, sp.az = ax / 1000.0, ay / 1000.0, az / 1000.0
        sp.roll_rate, sp.pitch_rate, sp.yaw_rate = rr / 1000.0, pr / 1000.0, yr / 1000.0
        qx, qy, qz, qw = quat_decompress(quat)
        sp.mode_quat = ABS
        sp.yaw = math.atan2(2.0 * (qw * qz + qx * qy), 1.0 - 2.0 * (qy * qy + qz * qz))
    elif kind == MANUAL:
        roll, pitch, yr, thrust, rate = v
        if rate:
            sp.mode_roll = sp.mode_pitch = VELOCITY
            sp.roll_rate, sp.pitch_rate = frames.attitude_rad_from_wire(roll, pitch)   # deg/s -> rad/s
        else:
            sp.mode_roll = sp.mode_pitch = ABS
            sp.roll, sp.pitch = frames.attitude_rad_from_wire(roll, pitch)
        sp.mode_yaw, sp.yaw_rate = VELOCITY, yr * DEG
        sp.thrust = float(thrust)
    return sp


def _decode_cppm(payload: bytes) -> Setpoint | str:
    if len(payload) < 9:
        return "malformed CPPM emulation setpoint"
    n_aux = payload[0] & 0x0F
    if n_aux > CPPM_MAX_AUX or len(payload) != 9 + 2 * n_aux:
        return "malformed CPPM emulation setpoint"
    ch = struct.unpack_from(f"<{4 + n_aux}H", payload, 1)
    roll, pitch, yaw = ((c - 1500.0) / 500.0 for c in ch[:3])
    self_level = not (n_aux >= 1 and ch[4] < 1500)
    sp = Setpoint(mode_yaw=VELOCITY)
    if self_level:
        sp.mode_roll = sp.mode_pitch = ABS
        sp.roll = -roll * CPPM_ANGLE_DEG * DEG
        sp.pitch = pitch * CPPM_ANGLE_DEG * DEG      # firmware pitch -(x) is nose up: internal +x
    else:
        sp.mode_roll = sp.mode_pitch = VELOCITY
        sp.roll_rate = -roll * CPPM_RATE_DEG_S * DEG
        sp.pitch_rate = pitch * CPPM_RATE_DEG_S * DEG
    sp.yaw_rate = -yaw * CPPM_YAW_RATE_DEG_S * DEG
    sp.thrust = max(0.0, (ch[3] - 1000.0) / 1000.0 * 65535.0)      # 1000..2000 us -> 0..65535
    return sp


def quat_decompress(comp: int) -> tuple[float, float, float, float]:
    """The firmware's `quatdecompress`: 3 smallest components in 9 bits each + index of the largest."""
    sqrt1_2 = 0.70710678118654752
    q = [0.0] * 4
    i_largest = comp >> 30
    sum_squares = 0.0
    for i in range(3, -1, -1):
        if i != i_largest:
            mag = comp & ((1 << 9) - 1)
            negbit = (comp >> 9) & 0x1
            comp >>= 10
            q[i] = sqrt1_2 * mag / ((1 << 9) - 1)
            if negbit:
                q[i] = -q[i]
            sum_squares += q[i] * q[i]
    q[i_largest] = math.sqrt(max(0.0, 1.0 - sum_squares))
    return q[0], q[1], q[2], q[3]


def quat_compress(q) -> int:
    """The firmware's `quatcompress` of a unit quaternion (x, y, z, w)."""
    i_largest = max(range(4), key=lambda i: abs(q[i]))
    negate = q[i_largest] < 0
    comp = i_largest
    for i in range(4):
        if i != i_largest:
            negbit = int((q[i] < 0) ^ negate)
            mag = int(((1 << 9) - 1) * (abs(q[i]) / 0.70710678118654752) + 0.5)
            comp = (comp << 10) | (negbit << 9) | min(mag, (1 << 9) - 1)
    return comp


# ---------------------------------------------------------------------------- priorities
class Commander:
    """The setpoint queue of `commander.c`: the latest setpoint, its priority and timestamp."""

    def __init__(self):
        self.setpoint = NULL
        self.priority = PRIORITY_DISABLE
        self.timestamp_ms = 0

    def set(self, sp: Setpoint, priority: int, now_ms: int) -> bool:
        """commanderSetSetpoint: accepted when its priority is at least the active one."""
        if priority < self.priority:
            return False
        self.setpoint = sp
        self.priority = priority
        self.timestamp_ms = now_ms
        return True

    def relax(self) -> None:
        """commanderRelaxPriority (notify-setpoint-stop): any source may take over."""
        self.priority = PRIORITY_LOWEST

    def age_ms(self, now_ms: int) -> int:
        return now_ms - self.timestamp_ms
