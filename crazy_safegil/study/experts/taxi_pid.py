"""PID steering expert for taxiing (section V-B: "a PID controller designed to keep the
aircraft on the runway and steer towards the centerline"), acting on the true state.

omega = clip(-(kp px + kd dpx/dt + ki int px dt), +-omega_max) (rad), with dpx/dt =
v sin(theta) (m/s, from the state, so no numerical differentiation). With theta' ~
(v/h) omega and px' ~ v theta the closed loop is

    px''' + c kd px'' + c kp px' + c ki px ~ 0,    c = v^2 / h (m/s^2 per rad).

The gains place its poles: a pair at natural frequency `wn` (rad/s) with damping `zeta`
and a real pole at -`integral_pole` (rad/s), i.e.
(s^2 + 2 zeta wn s + wn^2)(s + a) = s^3 + c kd s^2 + c kp s + c ki. The defaults (0.4
rad/s, 0.8, 0.2 rad/s) keep the dominant response of the PD law this expert used to be
and add a slow integral.

Why the integral: SAFE-GIL's disturbance pushes toward the nearest edge with |d| =
dbar ~ U(0, dmax) for a whole episode. A PD law balances it at |px| = dbar / kp (7.8 m
for the mean dbar 0.25 rad with the old kp 0.032 rad/m) and holds there: a guided
demonstration drifted to one edge and stayed, showing no recovery, and a policy fitted
to two such episodes on the same side steered to the other edge from every start. The
integral rejects the push, so the expert returns to the centre line, crosses it and is
pushed toward the other edge: the recoveries from both edges that the paper's guided
demonstrations show. The integral is clipped so that its term alone never exceeds the
steering limit (anti-windup) and is reset per episode. The label is the expert's action
at the recorded step, which depends on the episode so far through the integral, as the
paper's PID's does.
"""
from __future__ import annotations

import numpy as np


def placed_gains(v: float, h: float, wn: float, zeta: float, integral_pole: float) -> tuple[float, float, float]:
    """(kp rad/m, kd rad s/m, ki rad/(m s)) that put the closed loop's poles at
    -zeta wn +- i wn sqrt(1 - zeta^2) and -integral_pole (wn, integral_pole in rad/s)."""
    c = v * v / h
    a = integral_pole
    return (wn * wn + 2 * zeta * wn * a) / c, (2 * zeta * wn + a) / c, wn * wn * a / c


class TaxiPID:
    def __init__(self, v: float = 5.0, h: float = 5.0, omega_max: float = 1.0, kp: float | None = None,
                 kd: float | None = None, ki: float | None = None, dt: float = 0.2, i_limit: float | None = None,
                 wn: float = 0.4, zeta: float = 0.8, integral_pole: float = 0.2):
        """Gains left None come from `placed_gains(v, h, wn, zeta, integral_pole)`;
        i_limit (m s) None: omega_max / ki."""
        placed = placed_gains(v, h, wn, zeta, integral_pole)
        self.kp, self.kd, self.ki = (placed[i] if g is None else float(g) for i, g in enumerate((kp, kd, ki)))
        self.v, self.h, self.omega_max, self.dt = v, h, omega_max, dt
        self.i_limit = (omega_max / self.ki if self.ki > 0 else 0.0) if i_limit is None else float(i_limit)
        self._i = None

    def config(self) -> dict:
        return {"expert": "pid", "kp": self.kp, "kd": self.kd, "ki": self.ki, "dt": self.dt, "i_limit": self.i_limit}

    def reset(self, batch: int) -> None:
        self._i = np.zeros(batch)

    def act(self, x: np.ndarray) -> np.ndarray:
        x = np.asarray(x, np.float64)
        if self._i is None or self._i.shape[0] != x.shape[0]:
            self.reset(x.shape[0])
        px, th = x[:, 0], x[:, 2]
        dpx = self.v * np.sin(th)
        if self.ki:
            self._i = np.clip(self._i + px * self.dt, -self.i_limit, self.i_limit)
        u = -(self.kp * px + self.kd * dpx + self.ki * self._i)
        return np.clip(u, -self.omega_max, self.omega_max)[:, None]
