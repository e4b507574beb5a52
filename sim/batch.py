"""The batched simulator for evaluation: N drones in one scene, stepped in 10 ms control periods.

One ``step`` = one 100 Hz control period: the firmware's height hold (control.height_hold on the
flow-deck estimate), then ``physics_dt_s`` physics substeps (dynamics.step, 5 at 2 ms) with a
collision check (course.geometry.collisions) after each. A drone that collides freezes (its state is
held, ``crashed`` True, ``crash_code`` kept) until ``reset``. ``reached_goal`` latches when a
drone that has not crashed is in the goal box after any substep.
"""

from __future__ import annotations

import os
import weakref

import numpy as np

from crazy_safegil.course.frames import TOF_PERIOD_S
from crazy_safegil.course.geometry import clearance_m, collisions, in_goal
from crazy_safegil.course.scene import Scene

from . import dynamics
from .commander import app_setpoint
from .control import HeightHoldGains, height_hold
from .dynamics import VZ, DroneParams, Z
from .errors import SimError
from .fwloop import (
    FIRMWARE_ENV,
    STEP_S,
    FirmwareController,
    FirmwareEstimator,
    RigidBody,
    checkout_or_env,
    stabilizer_ms,
)
from .sensors import FlowDeckEstimator, Schedule, SensorNoise, tof_row_mm, zrange_mm

CONTROL_DT_S = 0.01


def per_drone(n: int, *values) -> list[np.ndarray]:
    """Each setpoint (an array [n] or a scalar) as a float64 array of the n drones."""
    return [np.broadcast_to(np.asarray(v, dtype=np.float64), (n,)) for v in values]


class RepeatedNoise:
    """The sensor noise of `copies` copies of one batch: each draw is made for the first n / copies
    drones and repeated, so drone i of every copy sees the noise drone i sees in a batch of its own.
    (A Generator stand-in for the draws the sensors make: standard_normal of a shape [n, ...].)"""

    def __init__(self, rng: np.random.Generator, copies: int):
        self.rng, self.copies = rng, int(copies)

    def standard_normal(self, shape) -> np.ndarray:
        shape = (shape,) if isinstance(shape, int) else tuple(shape)
        one = self.rng.standard_normal((shape[0] // self.copies, *shape[1:]))
        return np.tile(one, (self.copies,) + (1,) * (len(shape) - 1))


class BatchSim:
    """N simulated Crazyflies flying zdistance-style setpoints (roll, pitch, yaw rate, height).

    copies = P > 1: the N drones are P copies of a batch of N / P, drone i of each copy with the
    sensor noise of drone i of a BatchSim(n=N / P, seed) of its own, so P policies fly the same
    trials in one batch (the drones do not interact; a step costs far less than P steps)."""

    def __init__(self, scene: Scene, n: int, params: DroneParams = DroneParams(),
                 gains: HeightHoldGains = HeightHoldGains(), noise: SensorNoise = SensorNoise.none(),
                 seed: int = 0, physics_dt_s: float = 0.002, copies: int = 1):
        if int(n) < 1:
            raise SimError(f"BatchSim needs n >= 1 drones, got {n}")
        if os.environ.get(FIRMWARE_ENV) and not isinstance(self, FirmwareBatchSim):
            # Fail loudly rather than evaluate the Python models while firmware in the loop is asked for.
            raise SimError(f"{FIRMWARE_ENV} asks for firmware in the loop, but this BatchSim flies the Python "
                           "models; make it with sim.batch.open_batch (or FirmwareBatchSim), or unset the variable")
        if int(copies) < 1 or int(n) % int(copies):
            raise SimError(f"BatchSim: copies {copies} must be >= 1 and divide n = {n}")
        sub = CONTROL_DT_S / physics_dt_s
        if physics_dt_s <= 0 or abs(sub - round(sub)) > 1e-9:
            raise SimError(f"physics_dt_s {physics_dt_s} must divide the 0.01 s control period (e.g. 0.002 or 0.001)")
        self.scene = scene
        self.n = int(n)
        self.params = params
        self.gains = gains
        self.noise = noise
        self.seed = seed
        self.physics_dt_s = float(physics_dt_s)
        self.substeps = int(round(sub))
        self.copies = int(copies)
        est_ss, tof_ss = np.random.SeedSequence(seed).spawn(2)
        est_rng, self._tof_rng = np.random.default_rng(est_ss), np.random.default_rng(tof_ss)
        if self.copies > 1:
            est_rng, self._tof_rng = RepeatedNoise(est_rng, self.copies), RepeatedNoise(self._tof_rng, self.copies)
        self.estimator = FlowDeckEstimator(self.n, noise, est_rng)
        self._setup()
        c = scene.start_center_m
        self.reset(np.tile(np.array(c, dtype=np.float64), (self.n, 1)))

    def _setup(self) -> None:
        """What the flight code needs beyond the shared state (the Python loops: nothing more)."""

    @property
    def loops(self) -> str:
        """Which flight code flies: "python" (the embedded models), or "firmware <checkout key>"."""
        return "python"

    def retire(self, mask) -> None:
        """Drones whose flights are over (mask [N]): a simulator may stop stepping them and hold their
        state (FirmwareBatchSim does; here they fly on, as cheap as not)."""

    def reset(self, xy0, z0_m=None, yaw0_rad=0.0, airborne: bool = False) -> None:
        """Put all drones at rest at xy0 [N, 2] (or one (x, y) for all), height z0_m (default: the
        floor, or the scene's flight height with airborne=True, hovering), heading yaw0_rad."""
        xy = np.asarray(xy0, dtype=np.float64)
        if xy.shape == (2,):
            xy = np.tile(xy, (self.n, 1))
        if xy.shape != (self.n, 2):
            raise SimError(f"reset: xy0 must be [{self.n}, 2] (or one (x, y)), got shape {xy.shape}")
        if z0_m is None:
            z0_m = self.scene.flight_height_m if airborne else 0.0
        self.state = dynamics.initial_state(xy, z0_m, yaw0_rad)
        self.integ = np.zeros(self.n)
        self.thrust_pwm = np.zeros(self.n)
        self.crashed = np.zeros(self.n, dtype=bool)
        self.crash_code = np.zeros(self.n, dtype=np.int8)
        self.crash_t_s = np.full(self.n, np.nan)
        self.reached_goal = in_goal(self.state[:, 0:2], self.scene)
        self.steps = 0
        self.t_s = 0.0
        self.estimator.reset()
        self._est = self.estimator.estimate(self.state, 0.0)
        self._tof_due = Schedule(TOF_PERIOD_S, self.t_s)
        self._tof_held = None

    def step(self, roll_sp_rad, pitch_sp_rad, z_target_m, yawrate_sp_rad_s=0.0) -> None:
        """Advance one 10 ms control period under the setpoints (arrays [N] or scalars)."""
        n = self.n
        roll, pitch, yawrate, zt = per_drone(n, roll_sp_rad, pitch_sp_rad, yawrate_sp_rad_s, z_target_m)
        est = self._est
        frozen = self.crashed.copy()
        any_frozen = bool(frozen.any())
        thrust, integ = height_hold(est[:, Z], est[:, VZ], zt, self.integ, self.gains, CONTROL_DT_S)
        if any_frozen:
            integ = np.where(frozen, self.integ, integ)
            thrust = np.where(frozen, self.thrust_pwm, thrust)
        self.integ = integ
        self.thrust_pwm = thrust
        s = self.state
        dt = self.physics_dt_s
        p = self.params
        crashed = self.crashed
        for k in range(self.substeps):
            new = dynamics.step(s, roll, pitch, yawrate, thrust, p, dt)
            if any_frozen:
                new[crashed] = s[crashed]
            s = new
            code = collisions(s, self.scene, p.radius_m)
            newly = (code > 0) & ~crashed
            if newly.any():
                self.crash_code[newly] = code[newly]
                self.crash_t_s[newly] = (self.steps * self.substeps + k + 1) * dt
                crashed = crashed | newly
                any_frozen = True
            self.reached_goal |= in_goal(s[:, 0:2], self.scene) & ~crashed
        self.state = s
        self.crashed = crashed
        self.steps += 1
        self.t_s = self.steps * CONTROL_DT_S
        self._est = self.estimator.estimate(s, CONTROL_DT_S)

    def estimate(self) -> np.ndarray:
        """The flow-deck state estimate [N, 9] of the current state (the one the height hold uses
        next; exact when noise is SensorNoise.none()). Does not draw random numbers."""
        return self._est.copy()

    def tof_row_mm(self) -> np.ndarray:
        """The 8-zone forward ToF row (mm), uint16 [N, 8] (noise from its own seeded stream)."""
        return tof_row_mm(self.state, self.scene, self.noise, self._tof_rng)

    def held_tof_row_mm(self) -> np.ndarray:
        """The ToF row an onboard app reads now, uint16 [N, 8]: a new row (tof_row_mm) every
        TOF_PERIOD_S from the reset on (15 Hz), held in between, as on Firmware."""
        if self._tof_due(self.t_s):
            self._tof_held = self.tof_row_mm()
        return self._tof_held

    def zrange_mm(self) -> np.ndarray:
        """The down-facing range (mm), uint16 [N]."""
        return zrange_mm(self.state, self.noise, self._tof_rng)

    def clearance_m(self) -> np.ndarray:
        """Drone surface to nearest cylinder surface (m), [N] (inf in an empty scene)."""
        return clearance_m(self.state[:, 0:2], self.scene, self.params.radius_m)


# The firmware's copies loaded in this process and not flying in a FirmwareBatchSim now: a batch takes
# what it needs (each drone its own, as controller_pid.c keeps C statics) and gives them back when it
# is collected, so a process loads each copy once (~36 ms, 2.8 MB) however many batches it flies.
_free_copies: dict[str, list] = {}


SETTLE_MS = 4000                 # FirmwareBatchSim: hover before an airborne start's clock starts (ms)


def _give_back(key: str, copies: list) -> None:
    _free_copies.setdefault(key, []).extend(copies)


class FirmwareBatchSim(BatchSim):
    """BatchSim with crazyflie-firmware in the loop: each drone its own copy of the firmware's
    bindings (fwbindings.load) running sim/fwloop.py's FirmwareController (controllerPid, power
    distribution) and FirmwareEstimator (the Kalman core, flow and ToF) on a RigidBody, through the
    one 1 ms stabilizer step (fwloop.stabilizer_ms), as `safegil sim --firmware` flies one drone.

    A step's setpoint is the one an on-board app's answer becomes on `Firmware` (_run_app: z, roll and
    pitch absolute, yaw by rate) and replaces the Python height hold and attitude lag; the estimate
    the apps read is the Kalman's. Collisions, goal, ToF row, clearance and noise streams of the ToF
    row are BatchSim's; the physics is checked every 2 ms as there. Each drone's firmware noise
    (IMU, flow, range) draws from (seed, drone mod N / copies), so the copies see the same noise.
    A drone whose flight is over (`retire`) or that crashed is no longer stepped. About 0.04 ms of
    Python per drone and millisecond: a 20 s flight costs ~1 s (the Python loops: ~0.01 s)."""

    def __init__(self, scene: Scene, n: int, checkout, params: DroneParams = DroneParams(),
                 gains: HeightHoldGains = HeightHoldGains(), noise: SensorNoise = SensorNoise.none(),
                 seed: int = 0, physics_dt_s: float = 0.002, copies: int = 1):
        from . import fwbindings

        if abs(physics_dt_s - 0.002) > 1e-12:
            raise SimError(f"FirmwareBatchSim steps the firmware at 1 kHz and checks collisions every 2 ms; "
                           f"physics_dt_s must be 0.002, got {physics_dt_s}")
        self.checkout = fwbindings.check_checkout(checkout)
        self._key = fwbindings.checkout_key(self.checkout)
        fwbindings.build(self.checkout)         # a bad checkout is one line before anything flies
        super().__init__(scene, n, params, gains, noise, seed, physics_dt_s, copies)

    @property
    def loops(self) -> str:
        return f"firmware {self._key}"

    def _setup(self) -> None:
        from . import fwbindings

        free = _free_copies.setdefault(self._key, [])
        while len(free) < self.n:
            free.append(fwbindings.load(self.checkout))
        self._cf = [free.pop() for _ in range(self.n)]
        weakref.finalize(self, _give_back, self._key, self._cf)
        base = self.n // self.copies
        self._rngs = [np.random.default_rng((int(self.seed), i % base)) for i in range(self.n)]
        self._retired = np.zeros(self.n, dtype=bool)

    def reset(self, xy0, z0_m=None, yaw0_rad=0.0, airborne: bool = False) -> None:
        super().reset(xy0, z0_m, yaw0_rad, airborne)
        hover_n = self.params.mass_kg * self.params.gravity_m_s2 / 4.0 if airborne else 0.0
        self.drones = []
        for i, (cf, rng) in enumerate(zip(self._cf, self._rngs)):
            body = RigidBody(self.params)
            body.sync([float(v) for v in self.state[i]])
            body.f = [hover_n] * 4              # hovering: the motors already carry the drone
            est = FirmwareEstimator(cf, self.noise, rng, body)
            self.drones.append((body, FirmwareController(cf), est, rng))
        self._flying = np.full(self.n, bool(airborne))
        self._retired[:] = False
        self._now_ms = 0
        if airborne:
            self._settle()
        self._est = self._estimate_all()

    def _settle(self) -> None:
        """Hover level for SETTLE_MS before the clock starts, as a drone that took off does before a
        trial: the firmware's thrustBase (36000 PWM) is the bare 27 g drone's, and until its vz
        integrator has taken up the 32.5 g drone's difference an airborne start sags ~6 cm for ~3 s.
        The setpoint's modes are the trial's (a change of modes resets controller_pid.c's PIDs), so
        the drone drifts as level hover does (~1-2 cm); the trial starts where it is."""
        for i, (body, ctl, est, rng) in enumerate(self.drones):
            ctl.set_setpoint(app_setpoint(float(self.state[i, 2])))
            for ms in range(SETTLE_MS):
                stabilizer_ms(body, ctl, est, rng, ms, True)
            self.state[i] = body.s9
        self._now_ms = SETTLE_MS
        self.reached_goal = in_goal(self.state[:, 0:2], self.scene)

    def _estimate_all(self) -> np.ndarray:
        return np.array([est.estimate_one(None, 0.0) for _, _, est, _ in self.drones], dtype=np.float64)

    def retire(self, mask) -> None:
        self._retired |= np.asarray(mask, dtype=bool)

    def step(self, roll_sp_rad, pitch_sp_rad, z_target_m, yawrate_sp_rad_s=0.0) -> None:
        n = self.n
        roll, pitch, yawrate, zt = per_drone(n, roll_sp_rad, pitch_sp_rad, yawrate_sp_rad_s, z_target_m)
        crashed = self.crashed.copy()
        live = [int(i) for i in np.nonzero(~crashed & ~self._retired)[0]]
        for i in live:
            self.drones[i][1].set_setpoint(app_setpoint(float(zt[i]), float(roll[i]), float(pitch[i]),
                                                        float(yawrate[i])))
        ms_per_sub = int(round(self.physics_dt_s / STEP_S))
        s = self.state
        for k in range(self.substeps):
            for i in live:
                body, ctl, est, rng = self.drones[i]
                for j in range(ms_per_sub):
                    pwm = stabilizer_ms(body, ctl, est, rng, self._now_ms + j, bool(self._flying[i]))
                self._flying[i] = max(pwm) > 0.0
                self.thrust_pwm[i] = sum(pwm) / 4.0
                s[i] = body.s9
            self._now_ms += ms_per_sub
            code = collisions(s, self.scene, self.params.radius_m)
            newly = (code > 0) & ~crashed
            if newly.any():
                self.crash_code[newly] = code[newly]
                self.crash_t_s[newly] = (self.steps * self.substeps + k + 1) * self.physics_dt_s
                crashed = crashed | newly
                live = [i for i in live if not newly[i]]
            self.reached_goal |= in_goal(s[:, 0:2], self.scene) & ~crashed
        self.crashed = crashed
        self.steps += 1
        self.t_s = self.steps * CONTROL_DT_S
        self._est = self._estimate_all()


def open_batch(scene: Scene, n: int, firmware=None, **kw) -> BatchSim:
    """The batched simulator: with a crazyflie-firmware checkout (`firmware`, else $CRAZY_SAFEGIL_FIRMWARE)
    the firmware's loops (FirmwareBatchSim), else the embedded Python models (BatchSim)."""
    checkout = checkout_or_env(firmware)
    return FirmwareBatchSim(scene, n, checkout, **kw) if checkout else BatchSim(scene, n, **kw)
