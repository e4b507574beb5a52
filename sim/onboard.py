"""The onboard-app loop of the simulated firmware: what an out-of-tree app reads at 100 Hz, and how its
answer becomes the attitude setpoint. One implementation, for one drone (`Firmware`, behind sim://
and UDP) and for N (`BatchSim`, the batched evaluation in crazy_safegil.export.evaluate).

An app reads the state estimate in the firmware's log convention (`stateEstimate`: deg, pitch nose
up positive; course/frames.py) and the latest ToF row (`tofrow`, mm, a new row at 15 Hz held in
between), and answers None (leave control to the radio) or an attitude with height hold in the
firmware's own sense (roll, wire pitch nose up positive, z), as `commanderSetSetpoint` with a
priority above CRTP would receive it. A non-finite answer flies level hover at the scene's flight
height: the simulator fails safe where an app does not.
"""
from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from crazy_safegil.course import frames


class AppInputs(NamedTuple):
    """What an onboard app reads at one 100 Hz step, for N drones (N = 1 on a `Firmware`)."""
    t_s: float
    state: np.ndarray     # [N, 9] stateEstimate x, y, z (m), vx, vy, vz (m/s), roll, pitch (+ nose up), yaw (deg)
    tof_mm: np.ndarray    # [N, 8] tofrow d0..d7 (mm)


class AppCommand(NamedTuple):
    """An app's answer; each field a float or an [N] array. valid False where the app fell back on
    its own (it then commands level hover itself); counted by the batched evaluation."""
    roll_deg: float | np.ndarray
    wire_pitch_deg: float | np.ndarray
    z_m: float | np.ndarray
    valid: bool | np.ndarray = True


class OnboardApp:
    """An onboard app: `step(inputs)` at 100 Hz returns None or an AppCommand (or a plain
    (roll_deg, wire_pitch_deg, z_m) tuple)."""

    def step(self, inputs: AppInputs) -> AppCommand | tuple | None:  # pragma: no cover - interface
        raise NotImplementedError

    def params(self) -> list:
        """The app's own parameters (sim.services ParamVar), which sim/params.py adds to the drone's
        table when the app is installed as flashed (`SimulatedCrazyflie.install_app`); none by default."""
        return []


class Setpoints(NamedTuple):
    """The attitude setpoints of N drones in the simulator's internal sense (course/frames.py)."""
    roll_rad: np.ndarray
    pitch_rad: np.ndarray
    z_m: np.ndarray
    fallback: np.ndarray   # the app fell back, or answered something non-finite (then: level hover)


def run_app(app: OnboardApp, t_s: float, estimate: np.ndarray, tof_mm: np.ndarray, hover_z_m: float
            ) -> Setpoints | None:
    """One step of the onboard-app loop for N drones: estimate [N, 9] (internal sense) and the held
    ToF row [N, 8] in, the app's setpoints out (None: the app leaves control to the radio)."""
    out = app.step(AppInputs(t_s, frames.log_state(estimate), tof_mm))
    if out is None:
        return None
    roll, wire_pitch, z, valid = out if isinstance(out, AppCommand) else AppCommand(*out)
    n = estimate.shape[0]
    roll_rad, pitch_rad = frames.attitude_rad_from_wire(_per_drone(roll, n), _per_drone(wire_pitch, n))
    z = _per_drone(z, n)
    total = roll_rad + pitch_rad + z
    if math.isfinite(total.sum()):             # the usual case, checked with one reduction
        return Setpoints(roll_rad, pitch_rad, z, np.logical_not(valid) | np.zeros(n, bool))
    ok = np.isfinite(total)                     # NaN or inf anywhere: not finite
    roll_rad, pitch_rad, z = np.where(ok, roll_rad, 0.0), np.where(ok, pitch_rad, 0.0), np.where(ok, z, hover_z_m)
    return Setpoints(roll_rad, pitch_rad, z, ~(ok & valid))


def _per_drone(v, n: int) -> np.ndarray:
    v = np.asarray(v, dtype=np.float64)
    return v if v.shape == (n,) else np.full(n, v)
