"""The batched simulator for evaluation: N drones in one scene, stepped in 10 ms control periods.

One ``step`` = one 100 Hz control period: the firmware's height hold (control.height_hold on the
flow-deck estimate), then ``physics_dt_s`` physics substeps (dynamics.step, 5 at 2 ms) with a
collision check (course.geometry.collisions) after each. A drone that collides freezes (its state is
held, ``crashed`` True, ``crash_code`` kept) until ``reset``. ``reached_goal`` latches when a
drone that has not crashed is in the goal box after any substep.
"""

from __future__ import annotations

import os

import numpy as np

from crazy_safegil.course.frames import TOF_PERIOD_S
from crazy_safegil.course.geometry import clearance_m, collisions, in_goal
from crazy_safegil.course.scene import Scene

from . import dynamics
from .control import HeightHoldGains, height_hold
from .dynamics import VZ, DroneParams, Z
from .errors import SimError
from .fwloop import FIRMWARE_ENV
from .sensors import FlowDeckEstimator, Schedule, SensorNoise, tof_row_mm, zrange_mm

CONTROL_DT_S = 0.01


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
        if os.environ.get(FIRMWARE_ENV):
            # Fail loudly rather than evaluate the Python models while firmware in the loop is asked for.
            raise SimError(f"the batched evaluator has no firmware in the loop; unset {FIRMWARE_ENV} here, or fly "
                           "the drones one by one over sim:// (firmware=CHECKOUT), see docs/simulator.md")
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
        c = scene.start_center_m
        self.reset(np.tile(np.array(c, dtype=np.float64), (self.n, 1)))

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
        roll = np.broadcast_to(np.asarray(roll_sp_rad, dtype=np.float64), (n,))
        pitch = np.broadcast_to(np.asarray(pitch_sp_rad, dtype=np.float64), (n,))
        yawrate = np.broadcast_to(np.asarray(yawrate_sp_rad_s, dtype=np.float64), (n,))
        zt = np.broadcast_to(np.asarray(z_target_m, dtype=np.float64), (n,))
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
