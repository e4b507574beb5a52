"""The least-restrictive safety filter: the one implementation, for the studies' test-time filter,
the teleop app's last-resort filter and the demo's BC + filter baseline.

`LeastRestrictiveFilter` keeps the given action while V(x; level) >= eps and otherwise switches to
the safe control argmax_u <grad V, f> of the value model (`optimal_control(x, level)`, in the
model's control units). eps (value units: m for distance-like failure functions) should exceed
the value change over one step, so the switch happens before the BRT boundary is crossed. A NaN
value (no value model output) never engages it.

`AttitudeLagFilter` is the same filter for a drone whose roll and pitch lag their setpoint. The
guidance value function V(x, y, vx, vy) assumes the commanded lean acts at once; on the drone the
attitude loop tracks it like a first-order lag (tau ~ 0.125 s), so switching when V(x) < eps is too
late: the drone keeps its old lean while the new one builds up (the paper, Sec. V-C: "delays
between the desired and realized control during deployment result in failures"). This filter
decides on a model that has the lag (planar double integrator + first-order roll/pitch, 6 states):
it holds the candidate command for one control period, then the backup (V's safe control) for
`horizon_s`, about four attitude time constants, and keeps the candidate only when the clearance
stays >= eps along that rollout and V at its end is >= eps too, i.e. when the backup can still take
over after this step. It is the backup-set form of a predictive safety filter (Gurriet et al. 2020;
Wabersich and Zeilinger 2021) with V's safe set as the terminal set.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable

import numpy as np

from crazy_safegil.collect.safegil import to_numpy
from crazy_safegil.course import frames


class LeastRestrictiveFilter:
    """takeover=False only reports where the filter engages and leaves the action to the caller
    (the teleop app then drops the disturbance and lets the pilot fly)."""

    def __init__(self, model, level: float, eps: float, takeover: bool = True):
        self.model, self.level, self.eps, self.takeover = model, float(level), float(eps), bool(takeover)

    def engages(self, value: np.ndarray) -> np.ndarray:
        """Where a value V (m) is too close to failure: V < eps, bool [B] (NaN: False)."""
        return np.asarray(value) < self.eps

    def engages_one(self, value: float) -> bool:
        """engages() of one float V (m), without numpy (the teleop loop asks every step)."""
        return float(value) < self.eps

    def __call__(self, x: np.ndarray, u: np.ndarray, value: np.ndarray | None = None
                 ) -> tuple[np.ndarray, np.ndarray]:
        """(filtered actions [B, m], engaged [B]) for states x [B, n] and actions u [B, m].
        value: V [B] already known for these states (default: V(x; level) from the model)."""
        xf = x.astype(np.float32)
        if value is None:
            value = to_numpy(self.model.value(xf, np.full(x.shape[0], self.level, np.float32)))
        engage = self.engages(value)
        if not self.takeover or not engage.any():
            return u, engage
        safe = to_numpy(self.model.optimal_control(xf[engage], self.level)).reshape(int(engage.sum()), -1)
        out = u.copy()
        out[engage] = safe
        return out, engage


@dataclass(frozen=True)
class AttitudeLag:
    """Roll and pitch follow their setpoint as a first-order lag (the firmware's cascaded attitude
    PID; the simulator's step response reaches 63 % after about tau_s). 0.125 s: the first-order
    lag closest to crazyflie-firmware's attitude + rate PID around the rigid body (15 ms delay,
    0.12 s time constant; benchmarks/firmware_vs_python.py, docs/simulator.md "Measured against
    the firmware"), as the simulator's DroneParams.tau_att_s; it was 0.08 s, which the filter
    then assumed the lean to build up 1.6 times faster than it does."""
    tau_s: float = 0.125
    g_m_s2: float = 9.81

    def step(self, s: np.ndarray, u_deg: np.ndarray, dt_s: float) -> np.ndarray:
        """s [N, 6] = (x, y, vx, vy in m, m/s; roll, pitch in deg, user sense) after dt_s under the
        setpoint u_deg [N, 2]."""
        out = s.copy()
        out[:, 4:6] += (u_deg - s[:, 4:6]) * (1.0 - math.exp(-dt_s / self.tau_s))
        ax, ay = frames.planar_acceleration(out[:, 4], out[:, 5], self.g_m_s2)
        out[:, 2] += ax * dt_s
        out[:, 3] += ay * dt_s
        out[:, 0:2] += out[:, 2:4] * dt_s
        return out


Clearance = Callable[[np.ndarray], np.ndarray]     # xy [N, 2] (m) -> l [N] (m)


class AttitudeLagFilter:
    """`filter(state6, command_deg) -> (command_deg, engaged)` for batches of drones: state6 [N, 6]
    (x, y, vx, vy, roll, pitch: m, m/s, deg user sense), commands [N, 2] (roll, pitch) deg.
    model: the value model (value(x4, level), optimal_control(x4, level) leaning at the backup's
    angle); clearance: l(x, y) of the course in m. A non-finite state or command flies level."""

    def __init__(self, model, clearance: Clearance, eps: float, level: float = 0.0, horizon_s: float = 0.5,
                 dt_s: float = 0.02, period_s: float = 0.01, lag: AttitudeLag = AttitudeLag()):
        self.model, self.clearance, self.eps, self.level = model, clearance, float(eps), float(level)
        self.horizon_s, self.dt_s, self.period_s, self.lag = horizon_s, dt_s, period_s, lag

    def _backup(self, s: np.ndarray) -> np.ndarray:
        x4 = s[:, :4].astype(np.float32)
        return to_numpy(self.model.optimal_control(x4, np.full(len(s), self.level, np.float32))).astype(np.float64)

    def margin(self, s: np.ndarray, u_deg: np.ndarray) -> np.ndarray:
        """The lowest of: clearance while holding u_deg one period and then the backup for horizon_s,
        and V at the end of it (m, [N])."""
        x = self.lag.step(s, u_deg, self.period_s)
        worst = self.clearance(x[:, :2])
        for _ in range(max(1, int(round(self.horizon_s / self.dt_s)))):
            x = self.lag.step(x, self._backup(x), self.dt_s)
            worst = np.minimum(worst, self.clearance(x[:, :2]))
        v_end = to_numpy(self.model.value(x[:, :4].astype(np.float32), np.full(len(x), self.level, np.float32)))
        return np.minimum(worst, v_end)

    def __call__(self, state6, command_deg) -> tuple[np.ndarray, np.ndarray]:
        s = np.asarray(state6, dtype=np.float64).reshape(-1, 6)
        u = np.asarray(command_deg, dtype=np.float64).reshape(-1, 2)
        ok = np.isfinite(s).all(1) & np.isfinite(u).all(1)
        s0, u0 = np.where(ok[:, None], s, 0.0), np.where(ok[:, None], u, 0.0)
        engaged = ~ok | (self.margin(s0, u0) < self.eps)
        out = u.copy()
        if engaged.any():
            out[engaged] = self._backup(s0[engaged])
        out[~ok] = 0.0
        return out, engaged
