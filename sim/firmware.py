"""The flight side of the simulated Crazyflie firmware: commander, supervisor, control, physics, sensors.

This module knows nothing of bytes: the CRTP services (`services.py`) decode packets into the
`apply_*` calls below and read the outputs back for the log. Time advances only through
`advance()`, in 2 ms ticks (physics at 500 Hz); as in the firmware's stabilizer loop, every
10 ms (100 Hz) the estimate is updated, the high-level commander may offer a setpoint, the
commander hands over the setpoint of the highest priority, the supervisor (25 Hz, `supervisor.py`)
may override it, an out-of-tree controller stage (`OnboardController`, where one is flashed) may
adjust the radio's attitude setpoint, and the position controller turns it into an attitude and
a thrust. The multizone ToF produces a new row at 15 Hz.

Conventions follow the firmware (shared/reference/crazyflie.md, `commander.py` for the decoders):
- the wire pitch of RPYT, zdistance and manual setpoints is the firmware's legacy pitch
  (positive = nose up); cflib negates pitch for RPYT only, so `send_setpoint(r, p)` and
  `send_zdistance_setpoint(r, -p)` ask for the same attitude;
- the RPYT yaw rate is negated (positive = clockwise); the current generic setpoints carry the
  firmware's yaw rate (positive = counter-clockwise);
- RPYT thrust is locked from boot until an RPYT setpoint with thrust 0 arrives; thrust < 1000
  counts as 0 and thrust is clamped to 60000;
- no setpoint for 500 ms while flying: the supervisor levels out (roll = pitch = yaw rate = 0,
  height or thrust kept); for 2000 ms: motors stop and it locks until reboot (`reset()`).
  `notify_setpoint_stop` hands over to the high-level commander, whose idle planner keeps the
  motors off with fresh setpoints, so a landed script does not lock the drone;
- a collision knocks the drone down (`crash.py`): it falls and lies on its back; the supervisor
  sees it tumble and goes to Crashed. A drop with the motors off (a landing's final stop) is
  not a collision.
"""
from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field, replace

import numpy as np

from crazy_safegil.course import frames, geometry
from crazy_safegil.course.scene import Scene
from crazy_safegil.sim import control, crash, dynamics, highlevel, onboard, sensors, supervisor
from crazy_safegil.sim.commander import (
    ABS,
    DISABLE,
    NULL,
    PRIORITY_CRTP,
    PRIORITY_HIGHLEVEL,
    VELOCITY,
    Commander,
    RpytDecoder,
    Setpoint,
    app_setpoint,
    decode_generic,
    quat_compress,
)
from crazy_safegil.sim.onboard import AppInputs, OnboardApp

TICK_S = 0.002
TICKS_PER_CONTROL = 5            # position loop at 100 Hz
TICKS_PER_SUPERVISOR = 20        # supervisor at 25 Hz
CONTROL_DT_S = TICK_S * TICKS_PER_CONTROL

DEG = frames.DEG
YAW_KP = 6.0                          # pid_attitude.yaw_kp: yaw rate (1/s) per yaw error
YAW_RATE_MAX_RAD_S = 400.0 * DEG      # what the yaw rate loop reaches
POS_KP = 2.0                          # posCtlPid.xKp / yKp: (m/s) per m
POS_VEL_MAX_M_S = 1.0 * 1.1           # posCtlPid.xVelMax times the firmware's 10 % overhead
ESTIMATOR_KALMAN, CONTROLLER_PID, CONTROLLER_OOT = 2, 1, 6
ESTIMATOR_COUNT, CONTROLLER_COUNT = 4, 6     # CONTROLLER_OOT, the 7th, exists only with a controller stage
CONTROLLER_FRESH_MS = 100             # a controller stage acts on radio setpoints younger than this
FLOW_MIN_HEIGHT_M = 0.08              # below this the PMW3901 sees the floor out of focus


class OnboardController:
    """An out-of-tree controller stage, as crazyflie-firmware's CONFIG_CONTROLLER_OOT (the controller
    the stabilizer loop calls, in front of the PID controller): at 100 Hz, while the radio's absolute
    roll/pitch setpoint rules (commander priority CRTP, younger than CONTROLLER_FRESH_MS, no app
    flying, not overridden by the supervisor) and stabilizer.controller selects it,
    `adjust(inputs, roll_deg, wire_pitch_deg)` sees that setpoint (the firmware's sense: wire pitch
    nose up positive) and returns the attitude to fly; a non-finite answer flies the radio's setpoint.
    `idle()` is called on the steps it does not rule. `log_vars()`, `params()`: its own log variables
    and parameters (sim.services LogVar, ParamVar), which sim/logvars.py and sim/params.py add to the
    drone's tables."""

    def adjust(self, inputs: AppInputs, roll_deg: float, wire_pitch_deg: float):  # pragma: no cover - interface
        raise NotImplementedError

    def idle(self) -> None:  # pragma: no cover - interface
        raise NotImplementedError

    def log_vars(self) -> list:  # pragma: no cover - interface
        return []

    def params(self) -> list:  # pragma: no cover - interface
        return []


@dataclass
class FirmwareConfig:
    params: dynamics.DroneParams = field(default_factory=dynamics.DroneParams)
    gains: control.HeightHoldGains = field(default_factory=control.HeightHoldGains)
    hover_gains: control.HoverVelocityGains = field(default_factory=control.HoverVelocityGains)
    noise: sensors.SensorNoise = field(default_factory=sensors.SensorNoise)
    # After a crash, put the drone back at the start this long later (s); None = stay crashed.
    auto_reset_s: float | None = None
    # Firmware in the loop (fwloop.make_factory): called with the Firmware at each reboot, returns the
    # fwloop.FirmwareLoop whose Kalman core, PID controller and rigid body replace the Python models.
    loop_factory: Callable | None = None
    # The decks on the drone (deck.bc* names); without bcFlow2 the firmware's Flow-deck log variables
    # (range.zrange, motion.*) stay at 0, as crazyflie-firmware's with the deck absent.
    decks: tuple[str, ...] = ("bcFlow2",)
    # The battery's open-circuit voltage at power-on (V, 3.0 .. 4.2); None: full (4.2 V).
    battery_v: float | None = None

    @property
    def flow_deck(self) -> bool:
        return "bcFlow2" in self.decks


class Firmware:
    """One Crazyflie: state and the firmware's reaction to setpoints, stepped in 2 ms ticks."""

    def __init__(self, scene: Scene, seed: int = 0, config: FirmwareConfig | None = None):
        self.scene = scene
        self.seed = seed
        self.config = config or FirmwareConfig()
        self.noise_scale = 1.0
        self.app: OnboardApp | None = None
        self.controller: OnboardController | None = None
        self.console: list[str] = []          # text for the console port, drained by the drone
        self.reset(seed)

    # ------------------------------------------------------------------ lifecycle
    def reset(self, seed: int | None = None, keep_time: bool = False) -> None:
        """Reboot: drone on the floor at the scene's start, commander, supervisor and planner as at power-on.

        keep_time keeps the tick counter, so a connected client sees monotonic log timestamps.
        A reboot without a new seed is the next boot of the same drone: it stands somewhere else in
        the start box (a pilot sets it down by hand, never twice on the same spot) with fresh sensor
        noise, the boot-th draw of the seed, so a session of episodes is reproducible and each
        episode starts apart.
        """
        tick = getattr(self, "tick", 0) if keep_time else 0
        if seed is not None:
            self.seed, self.boot = seed, 0
        else:
            self.boot += 1
        rng = np.random.default_rng(self.seed if self.boot == 0 else (self.seed, self.boot))
        self._rng = rng
        lo, hi = np.asarray(self.scene.start_lo_m), np.asarray(self.scene.start_hi_m)
        xy = lo + (hi - lo) * rng.random(2)
        # The true state as a list of 9 floats (dynamics.X .. YAW): the one-drone paths of
        # dynamics, collision, sensors and control step on floats; `state` is its array view.
        self.state_values = [float(xy[0]), float(xy[1])] + [0.0] * (dynamics.STATE_DIM - 2)
        self._state_arr = None
        self.tick = tick
        self.commander = Commander()
        self.rpyt = RpytDecoder()
        self.hl = highlevel.HighLevelCommander()
        self.supervisor = supervisor.Supervisor()
        self._boot_supervisor()
        self.estimator_type, self.controller_type = ESTIMATOR_KALMAN, self._default_controller()
        self.crashed = False          # knocked down by a collision (crash.py)
        self.crash_code = 0
        self._crash_tick: int | None = None
        self._z_integ = 0.0
        self._xy_integ = [0.0, 0.0]
        self._att_sp = (0.0, 0.0, 0.0)  # roll, pitch, yaw rate actually commanded (rad, rad/s)
        self._thrust_f = 0.0            # PWM commanded to the motors
        self._modes = NULL.modes()
        self._rate_att = [0.0, 0.0]     # attitude setpoint integrated in rate (acro) modes
        self.ctrl_sp = NULL
        self.ctrl_log = dict.fromkeys(("cmd", "roll", "pitch", "yaw", "roll_rate", "pitch_rate", "yaw_rate",
                                       "targetVX", "targetVY", "targetVZ", "targetX", "targetY", "targetZ",
                                       "bodyVX", "bodyVY", "bodyX", "bodyY"), 0.0)
        self._estimator = sensors.FlowDeckEstimator(1, self._scaled_noise(), rng)
        self.fil = self.config.loop_factory(self) if self.config.loop_factory is not None else None
        if self.fil is not None:
            self._estimator = self.fil.estimator
        self.estimate_values = self._estimator.estimate_one(self.state_values, 0.0)
        self._estimate_arr = None
        self._reset_est_tick = self.tick
        self._prev_state = list(self.state_values)
        self.imu = {"ax": 0.0, "ay": 0.0, "az": 1.0, "gx": 0.0, "gy": 0.0, "gz": 0.0}
        self.acc_world_g = (0.0, 0.0, 0.0)
        self._battery = sensors.Battery(1, self.config.params, soc0=sensors.Battery.soc_at(self.config.battery_v))
        self.vbat_v = self._battery.vbat_one(0.0)
        self._tof_due = sensors.Schedule(frames.TOF_PERIOD_S, self.t_s)
        self.tof_mm = [round(frames.TOF_MAX_M * 1000)] * frames.TOF_ZONES
        self.zrange_mm = 0
        if self._tof_due(self.t_s):
            self._read_slow_sensors()

    def _boot_supervisor(self) -> None:
        # The drone boots long before a client connects: pre-flight checks, auto-arming, ready.
        for _ in range(8):
            self.supervisor.update(self.time_ms, thrust_over_idle=False, acc_g=(0.0, 0.0, 1.0), setpoint_age_ms=0)

    def _scaled_noise(self) -> sensors.SensorNoise:
        base = self.config.noise
        if self.noise_scale == 1.0:
            return base
        return replace(base, **{f: getattr(base, f) * self.noise_scale for f in base.__dataclass_fields__})

    def set_noise_scale(self, scale: float) -> None:
        self.noise_scale = max(0.0, float(scale))
        self._estimator.noise = self._scaled_noise()

    def reset_estimator(self) -> None:
        """kalman.resetEstimation: the flow deck's position drift restarts from zero."""
        self._estimator.reset()
        self._reset_est_tick = self.tick

    def select_estimator(self, kind: int) -> None:
        """stabilizer.estimator: 0 picks the default (the Kalman filter, which the Flow deck asks for);
        unknown types are ignored. Every estimator is simulated by the same Flow-deck model."""
        if 0 <= kind < ESTIMATOR_COUNT:
            self.estimator_type = kind or ESTIMATOR_KALMAN

    def select_controller(self, kind: int) -> None:
        """stabilizer.controller: 0 picks the default (PID; the out-of-tree one where a controller stage
        is flashed); unknown types are ignored. Every controller is simulated by the PID controller's
        model; another than CONTROLLER_OOT bypasses the controller stage."""
        if 0 <= kind < CONTROLLER_COUNT + (self.controller is not None):
            self.controller_type = kind or self._default_controller()

    def _default_controller(self) -> int:
        return CONTROLLER_PID if self.controller is None else CONTROLLER_OOT

    @property
    def t_s(self) -> float:
        return self.tick * TICK_S

    @property
    def time_ms(self) -> int:
        return self.tick * 2

    # ------------------------------------------------------------------ setpoints (from CRTP)
    def _accept(self, sp: Setpoint) -> None:
        """commanderSetSetpoint at CRTP priority; it stops the high-level planner."""
        self.commander.set(sp, PRIORITY_CRTP, self.time_ms)
        self.hl.stop()

    def apply_rpyt(self, roll_deg: float, wire_pitch_deg: float, wire_yawrate_deg_s: float, thrust: int) -> None:
        sp = self.rpyt.decode(roll_deg, wire_pitch_deg, wire_yawrate_deg_s, thrust)
        if self.rpyt.reset_pid:
            self._z_integ = 0.0
            self._xy_integ = [0.0, 0.0]
        self._accept(sp)

    def apply_generic(self, kind: int, payload: bytes) -> str | None:
        """A generic setpoint (port 7 channel 0); returns the reason when the packet is bad."""
        sp = decode_generic(kind, payload)
        if isinstance(sp, str):
            return sp
        self._accept(sp)
        return None

    def apply_stop(self) -> None:
        """Stop setpoint: motors off now; a later setpoint flies again."""
        self._accept(NULL)

    def notify_setpoint_stop(self, remain_valid_ms: int = 0) -> None:
        """Hand over to the high-level commander (the firmware ignores remain_valid_ms now)."""
        e = self.estimate_values
        self.hl.tell_state(e[0:3], e[3:6], e[dynamics.YAW])
        self.commander.relax()

    def emergency_stop(self) -> None:
        self.supervisor.request_emergency_stop()

    def put_upright(self) -> None:
        """sim.putUpright: a hand turns a knocked-down drone over onto its legs where it lies."""
        if self.crashed:
            self.crashed = False
            s = self.state_values
            s[dynamics.VX:dynamics.PITCH + 1] = [0.0] * 5
            s[dynamics.Z] = 0.0
            self._state_arr = None

    def dump_supervisor(self) -> None:
        s = self.supervisor
        self.console.append(f"SUP: State: {supervisor.State(s.state).name}, conditions 0x{s.conditions:x}\n")

    # ------------------------------------------------------------------ the loop
    def advance(self, seconds: float) -> None:
        """Run the firmware for `seconds` of simulated time (rounded to 2 ms ticks)."""
        for _ in range(max(0, int(round(seconds / TICK_S)))):
            self._tick()

    def _tick(self) -> None:
        if self.crashed and self.config.auto_reset_s is not None and self._crash_tick is not None \
                and (self.tick - self._crash_tick) * TICK_S >= self.config.auto_reset_s:
            self.reset(keep_time=True)
        if self.tick % TICKS_PER_CONTROL == 0:
            self._control_step()
        roll, pitch, yawrate = self._att_sp
        p = self.config.params
        if not self.crashed:
            if self.fil is None:
                self.state_values = s = dynamics.step_one(self.state_values, roll, pitch, yawrate, self._thrust_f,
                                                          p, TICK_S)
            else:
                self.state_values = s = self.fil.physics(self.state_values, TICK_S)
            code = geometry.collision_one(s, self.scene, p.radius_m)
            # A floor contact is a collision only under power: a drop with the motors off lands.
            if code and not (code == geometry.FLOOR and self._thrust_f == 0.0):
                self._knock_down(code)
        else:
            s = self.state_values
            thrust_acc = float(p.thrust_n(self._thrust_f)) / p.mass_kg if self._thrust_f > 0 else 0.0
            s[dynamics.Z], s[dynamics.VZ] = crash.fall(s[dynamics.Z], s[dynamics.VZ], thrust_acc,
                                                       p.gravity_m_s2, TICK_S)
        self._state_arr = None
        self.tick += 1
        if self._tof_due(self.tick * TICK_S):
            self._read_slow_sensors()

    def _knock_down(self, code: int) -> None:
        s = self.state_values
        s[dynamics.X], s[dynamics.Y] = crash.push_out(s[dynamics.X], s[dynamics.Y], self.scene,
                                                      self.config.params.radius_m)
        s[dynamics.VX] = s[dynamics.VY] = 0.0
        s[dynamics.VZ] = min(s[dynamics.VZ], 0.0)
        s[dynamics.ROLL], s[dynamics.PITCH] = math.pi, 0.0
        self.crashed = True
        self.crash_code = code
        self._crash_tick = self.tick

    def _control_step(self) -> None:
        """One pass of the firmware's stabilizer loop at 100 Hz (see the module docstring)."""
        now = self.time_ms
        self.estimate_values = e = self._estimator.estimate_one(self.state_values, CONTROL_DT_S)
        self._estimate_arr = None
        self._update_imu()
        sup = self.supervisor
        can_fly = sup.can_fly
        self.hl.block(not can_fly)
        if can_fly:
            goal = self.hl.get_setpoint(self.t_s, e[0:3], e[3:6], e[dynamics.YAW])
            if goal is not None:
                self.commander.set(NULL if goal == "null" else _hl_setpoint(goal), PRIORITY_HIGHLEVEL, now)
        sp = self.commander.setpoint
        age_ms = self.commander.age_ms(now)
        if self.app is not None and can_fly:
            app_sp = self._run_app(sp)
            if app_sp is not sp:
                sp, age_ms = app_sp, 0
        if not can_fly:
            sp = NULL
        if self.tick % TICKS_PER_SUPERVISOR == 0:
            before = sup.state
            imu = self.imu
            sup.update(now, thrust_over_idle=self._thrust_f > 0.0, acc_g=(imu["ax"], imu["ay"], imu["az"]),
                       setpoint_age_ms=age_ms, hl_state_bits=self.hl.status_bits(self.t_s))
            if sup.state != before:
                self._on_supervisor_transition(sup.state)
        if sup.level_out:
            sp = replace(sp, mode_x=DISABLE, mode_y=DISABLE, mode_roll=ABS, mode_pitch=ABS, mode_yaw=VELOCITY,
                         roll=0.0, pitch=0.0, yaw_rate=0.0)
        elif not sup.motors_allowed:
            sp = NULL
        self.ctrl_sp = sp
        if self.controller is not None:
            radio = sp is self.commander.setpoint and self.commander.priority == PRIORITY_CRTP \
                and age_ms <= CONTROLLER_FRESH_MS and self.controller_type == CONTROLLER_OOT
            sp = self._run_controller(sp, radio)
        self._position_loop(sp)
        if not sup.motors_allowed:
            self._thrust_f = 0.0
        self._battery.step_one(self._thrust_f, CONTROL_DT_S)

    def _on_supervisor_transition(self, state) -> None:
        msg = {supervisor.State.LOCKED: "Locked, reboot required",
               supervisor.State.CRASHED: "Crashed, recovery required",
               supervisor.State.EXCEPT_FREE_FALL: "free falling!"}.get(state)
        if msg:
            self.console.append(f"SUP: {msg}\n")

    def _position_loop(self, sp: Setpoint) -> None:
        """The 100 Hz position controller (position_controller_pid.c, modelled in control.py) on the
        estimate: x/y by position, velocity or attitude, z by height, vertical speed or thrust."""
        dt = CONTROL_DT_S
        if self.fil is not None:
            self._att_sp, self._thrust_f = self.fil.command(sp)
            return
        e = self.estimate_values
        log = self.ctrl_log
        modes = sp.modes()
        if modes != self._modes:
            # controllerPidReinitialize: a new kind of setpoint starts the loops afresh.
            self._modes = modes
            self._z_integ = 0.0
            self._xy_integ = [0.0, 0.0]
            self._rate_att = [e[dynamics.ROLL], e[dynamics.PITCH]]
        yaw = e[dynamics.YAW]
        if sp.mode_yaw == VELOCITY:
            yawrate = sp.yaw_rate
        elif sp.mode_yaw == ABS or sp.mode_quat == ABS:
            err = (sp.yaw - yaw + math.pi) % (2.0 * math.pi) - math.pi
            yawrate = min(max(YAW_KP * err, -YAW_RATE_MAX_RAD_S), YAW_RATE_MAX_RAD_S)
        else:
            yawrate = 0.0
        roll, pitch = self._attitude_setpoint(sp, dt)
        if sp.mode_x != DISABLE and sp.mode_y != DISABLE:
            c, s = math.cos(yaw), math.sin(yaw)
            if sp.mode_x == ABS or sp.mode_y == ABS:
                bx = c * e[dynamics.X] + s * e[dynamics.Y]
                by = -s * e[dynamics.X] + c * e[dynamics.Y]
                tx, ty = c * sp.x + s * sp.y, -s * sp.x + c * sp.y
                log["targetX"], log["targetY"], log["bodyX"], log["bodyY"] = tx, ty, bx, by
            if sp.velocity_body:
                vsx, vsy = sp.vx, sp.vy
            else:
                vsx, vsy = c * sp.vx + s * sp.vy, -s * sp.vx + c * sp.vy
            if sp.mode_x == ABS:
                vsx = min(max(POS_KP * (tx - bx), -POS_VEL_MAX_M_S), POS_VEL_MAX_M_S)
            if sp.mode_y == ABS:
                vsy = min(max(POS_KP * (ty - by), -POS_VEL_MAX_M_S), POS_VEL_MAX_M_S)
            vx_w, vy_w = e[dynamics.VX], e[dynamics.VY]
            vbx, vby = c * vx_w + s * vy_w, -s * vx_w + c * vy_w
            roll, pitch, ix, iy = control.hover_velocity_one(vbx, vby, vsx, vsy, self._xy_integ[0],
                                                             self._xy_integ[1], self.config.hover_gains, dt)
            self._xy_integ = [ix, iy]
            log["targetVX"], log["targetVY"], log["bodyVX"], log["bodyVY"] = vsx, vsy, vbx, vby
        if sp.mode_z == ABS:
            thrust, self._z_integ = control.height_hold_one(e[dynamics.Z], e[dynamics.VZ], sp.z, self._z_integ,
                                                            self.config.gains, dt)
            log["targetZ"] = sp.z
        elif sp.mode_z == VELOCITY:
            thrust, self._z_integ = control.vz_hold_one(e[dynamics.VZ], sp.vz, self._z_integ, self.config.gains, dt)
            log["targetVZ"] = sp.vz
        else:
            thrust = float(sp.thrust)
            self._z_integ = 0.0
        if thrust == 0.0:
            self._z_integ = 0.0
            self._xy_integ = [0.0, 0.0]
            roll = pitch = yawrate = 0.0
        self._att_sp = (roll, pitch, yawrate)
        self._thrust_f = thrust
        log["roll"], log["pitch"], log["yaw_rate"] = self._att_sp
        log["yaw"] = sp.yaw if sp.mode_yaw == ABS else yaw
        log["roll_rate"] = YAW_KP * (roll - e[dynamics.ROLL])
        log["pitch_rate"] = YAW_KP * (pitch - e[dynamics.PITCH])

    def _attitude_setpoint(self, sp: Setpoint, dt: float) -> tuple[float, float]:
        """Roll and pitch asked for directly: absolute angles, or in rate (acro) mode the angle the
        rate integrates to (the attitude model tracks angles), limited to the tilt limit."""
        lim = self.config.params.max_tilt_rad
        ra = self._rate_att
        if sp.mode_roll == VELOCITY:
            ra[0] = min(max(ra[0] + sp.roll_rate * dt, -lim), lim)
            roll = ra[0]
        else:
            roll = sp.roll
        if sp.mode_pitch == VELOCITY:
            ra[1] = min(max(ra[1] + sp.pitch_rate * dt, -lim), lim)
            pitch = ra[1]
        else:
            pitch = sp.pitch
        return roll, pitch

    def _update_imu(self) -> None:
        """Accelerometer (g, body frame, specific force) and gyro (deg/s, body frame) from the
        motion over the last control period."""
        s0, s1 = self._prev_state, self.state_values
        g = self.config.params.gravity_m_s2
        ax = (s1[dynamics.VX] - s0[dynamics.VX]) / CONTROL_DT_S
        ay = (s1[dynamics.VY] - s0[dynamics.VY]) / CONTROL_DT_S
        az = (s1[dynamics.VZ] - s0[dynamics.VZ]) / CONTROL_DT_S
        if self.crashed and s1[dynamics.Z] <= 0.0 and s0[dynamics.Z] <= 0.0:
            ax = ay = az = 0.0
        self.acc_world_g = (ax / g, ay / g, az / g)
        fx, fy, fz = ax / g, ay / g, az / g + 1.0
        r, p, y = s1[dynamics.ROLL], s1[dynamics.PITCH], s1[dynamics.YAW]
        cr, sr, cp, sp_, cy, sy = math.cos(r), math.sin(r), math.cos(p), math.sin(p), math.cos(y), math.sin(y)
        # body = R^T world, R = Rz(yaw) Ry(pitch) Rx(roll)
        bx = cy * cp * fx + sy * cp * fy - sp_ * fz
        by = (cy * sp_ * sr - sy * cr) * fx + (sy * sp_ * sr + cy * cr) * fy + cp * sr * fz
        bz = (cy * sp_ * cr + sy * sr) * fx + (sy * sp_ * cr - cy * sr) * fy + cp * cr * fz
        dyaw = (s1[dynamics.YAW] - s0[dynamics.YAW] + math.pi) % (2.0 * math.pi) - math.pi
        k = 1.0 / (CONTROL_DT_S * DEG)
        self.imu = {"ax": bx, "ay": by, "az": bz, "gx": (s1[dynamics.ROLL] - s0[dynamics.ROLL]) * k,
                    "gy": (s1[dynamics.PITCH] - s0[dynamics.PITCH]) * k, "gz": dyaw * k}
        self._prev_state = list(s1)

    def _read_slow_sensors(self) -> None:
        """A new ToF row, height reading and battery voltage (when the 15 Hz schedule says so)."""
        noise = self._scaled_noise()
        self.tof_mm = sensors.tof_row_one(self.state_values, self.scene, noise, self._rng)
        self.zrange_mm = sensors.zrange_one(self.state_values, noise, self._rng) if self.config.flow_deck else 0
        self.vbat_v = self._battery.vbat_one(self._thrust_f)

    # ------------------------------------------------------------------ onboard apps
    def set_app(self, app: OnboardApp | None) -> None:
        """Run `app` on board at 100 Hz, as an out-of-tree firmware app would (None removes it)."""
        self.app = app

    def _run_app(self, crtp_sp: Setpoint) -> Setpoint:
        """The app sees what an app on the drone sees (the log conventions) and may take over.

        Like `commanderSetSetpoint` with a priority above CRTP: while the app returns a
        setpoint it wins; when it returns None, the radio's setpoint (and its watchdog) rule.
        """
        sp = onboard.run_app(self.app, self.t_s, self.estimate, np.array([self.tof_mm], dtype=np.uint16),
                             self.scene.flight_height_m)
        if sp is None:
            return crtp_sp
        return app_setpoint(float(sp.z_m[0]), float(sp.roll_rad[0]), float(sp.pitch_rad[0]))

    def set_controller(self, controller: OnboardController | None) -> None:
        """Run `controller` as the out-of-tree controller stage (None removes it); the default
        controller becomes the out-of-tree one (or PID again)."""
        self.controller = controller
        self.controller_type = self._default_controller()

    def _run_controller(self, sp: Setpoint, radio: bool) -> Setpoint:
        """controllerOutOfTree in front of the PID controller: the stage adjusts the radio's absolute
        roll/pitch setpoint (`radio`: it rules, see OnboardController) and stands aside otherwise."""
        if not (radio and sp.mode_roll == ABS and sp.mode_pitch == ABS):
            self.controller.idle()
            return sp
        inputs = AppInputs(self.t_s, frames.log_state(self.estimate), np.array([self.tof_mm], dtype=np.uint16))
        roll, wire_pitch = self.controller.adjust(inputs, sp.roll / DEG, frames.wire_pitch(sp.pitch) / DEG)
        if not (math.isfinite(roll) and math.isfinite(wire_pitch)):
            return sp
        roll_rad, pitch_rad = frames.attitude_rad_from_wire(roll, wire_pitch)
        return replace(sp, roll=roll_rad, pitch=pitch_rad)

    # ------------------------------------------------------------------ outputs
    @property
    def state(self) -> np.ndarray:
        """The true state [1, 9] (dynamics.X .. YAW), to read: a new array after each tick."""
        if self._state_arr is None:
            self._state_arr = np.array([self.state_values])
        return self._state_arr

    @property
    def estimate(self) -> np.ndarray:
        """The Flow-deck state estimate [1, 9], to read."""
        if self._estimate_arr is None:
            self._estimate_arr = np.array([self.estimate_values])
        return self._estimate_arr

    @property
    def is_flying(self) -> bool:
        return self._thrust_f > 0.0 and not self.crashed

    @property
    def thrust_pwm(self) -> float:
        return self._thrust_f

    @property
    def supervisor_locked(self) -> bool:
        return self.supervisor.is_locked

    @property
    def commanded_attitude_rad(self) -> tuple[float, float, float]:
        return self._att_sp

    def clearance_m(self) -> float:
        return float(geometry.clearance_m(self.state[:, :2], self.scene, self.config.params.radius_m)[0])

    def in_goal(self) -> bool:
        return bool(geometry.in_goal(self.state[:, :2], self.scene)[0])

    def quaternion(self) -> tuple[float, float, float, float]:
        """The estimated attitude as a unit quaternion (x, y, z, w), ZYX Euler order."""
        e = self.estimate_values
        hr, hp, hy = e[dynamics.ROLL] / 2.0, e[dynamics.PITCH] / 2.0, e[dynamics.YAW] / 2.0
        cr, sr, cp, sp, cy, sy = math.cos(hr), math.sin(hr), math.cos(hp), math.sin(hp), math.cos(hy), math.sin(hy)
        return (sr * cp * cy - cr * sp * sy, cr * sp * cy + sr * cp * sy,
                cr * cp * sy - sr * sp * cy, cr * cp * cy + sr * sp * sy)

    def quaternion_compressed(self) -> int:
        return quat_compress(self.quaternion())

    def body_velocity(self) -> tuple[float, float, float]:
        e = self.estimate_values
        c, s = math.cos(e[dynamics.YAW]), math.sin(e[dynamics.YAW])
        return (c * e[dynamics.VX] + s * e[dynamics.VY], -s * e[dynamics.VX] + c * e[dynamics.VY], e[dynamics.VZ])

    def flow_squal(self) -> int:
        """motion.squal of the PMW3901: low on the floor or on its back, good in flight; 0 without the deck."""
        if not self.config.flow_deck:
            return 0
        if self.crashed or self.state_values[dynamics.Z] < FLOW_MIN_HEIGHT_M:
            return 20
        return 90

    def kalman_variance(self, kind: str) -> float:
        """Diagonal of the Kalman covariance: the firmware's initial values after a reset, then the
        measured quantities converge (time constant 0.3 s); x/y position has no measurement."""
        t = (self.tick - self._reset_est_tick) * TICK_S
        decay = math.exp(-t / 0.3)
        if kind == "pos_xy":
            return 100.0 ** 2
        initial, steady = {"pos_z": (1.0, 1e-4), "vel": (1e-4, 1e-6), "att": (1e-4, 1e-6)}[kind]
        return steady + (initial - steady) * decay


def _hl_setpoint(ev: highlevel.Eval) -> Setpoint:
    """The high-level planner's output as a setpoint: position, velocity, acceleration and yaw."""
    (x, y, z), (vx, vy, vz), (ax, ay, az) = ev.pos, ev.vel, ev.acc
    return Setpoint(mode_x=ABS, mode_y=ABS, mode_z=ABS, mode_yaw=ABS, x=x, y=y, z=z, vx=vx, vy=vy, vz=vz,
                    ax=ax, ay=ay, az=az, yaw=ev.yaw, roll_rate=ev.omega[0], pitch_rate=ev.omega[1],
                    yaw_rate=ev.omega[2])
