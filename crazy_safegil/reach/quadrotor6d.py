"""The full Crazyflie guidance model (x, y, z, vx, vy, vz) for the neural solver.

Dynamics (m, m/s, m/s^2, rad):
    x' = vx, y' = vy, z' = vz,
    vx' = g tan(pitch_u + pitch_d),  vy' = -g tan(roll_u + roll_d),   (as the planar model)
    vz' = az_u + az_d,
with |roll_u|, |pitch_u| <= u_max (25 deg, the teleop cap), |roll_d|, |pitch_d| <=
dbar * d_scale (25 deg scale), and the vertical command az_u the thrust command
expressed as an acceleration about hover, |az_u| <= az_max (2 m/s^2 by default, a
conservative share of the Crazyflie's thrust margin; the altitude-hold loop owns
it). The paper injects disturbances into roll and pitch only, so the vertical
disturbance bound dbar * az_d_scale defaults to 0 (az_d_scale = 0).

Hamiltonian (control maximises, disturbance minimises <p, f>): the inputs act on
separate axes and tan is odd and increasing, so the max-min is at the box corners
per axis:
    H = p_x vx + p_y vy + p_z vz + g |p_vx| tan(u_max - dbar d_scale)
        + g |p_vy| tan(u_max - dbar d_scale) + |p_vz| (az_max - dbar az_d_scale),
valid for either sign of the net authority (dbar d_scale > u_max makes it negative).

The failure set of an obstacle course for this model is the guidance problem's
(`crazy_safegil.guidance.problem.failure_6d`): this module is only the dynamics.
"""
from __future__ import annotations

import math

import torch

from crazy_safegil.reach.systems import InjectedInput


def _identity(v):
    return v


class Quadrotor6D(InjectedInput):
    """State (x, y, z, vx, vy, vz); inputs (roll, pitch, az); see the module docstring."""

    name = "quadrotor6d"
    state_names = ("x", "y", "z", "vx", "vy", "vz")
    control_names = ("roll", "pitch", "az")
    disturbance_names = ("d_roll", "d_pitch", "d_az")

    def __init__(self, g: float = 9.81, u_max: float = math.radians(25.0), d_scale: float = math.radians(25.0),
                 az_max: float = 2.0, az_d_scale: float = 0.0):
        self.g = float(g)
        self.az_max = float(az_max)
        self.u_max = (float(u_max), float(u_max), self.az_max)
        self._d_scale = (float(d_scale), float(d_scale), float(az_d_scale))
        self.phi = (torch.tan, torch.tan, _identity)
        self.saturation = (None, None, None)

    def params(self):
        return {"g": self.g, "u_max": self.u_max[0], "d_scale": self._d_scale[0],
                "az_max": self.az_max, "az_d_scale": self._d_scale[2]}

    def drift(self, x):
        return [x[3], x[4], x[5], None, None, None]

    def control_matrix(self, x):
        # columns: roll (vy' = -g tan), pitch (vx' = +g tan), az (vz' = az)
        return [[None, None, None], [None, None, None], [None, None, None],
                [None, self.g, None], [-self.g, None, None], [None, None, 1.0]]

    def hamiltonian(self, x, p, dbar):
        """The closed form of the module docstring (same value as InjectedInput's corner rule)."""
        dbar = torch.as_tensor(dbar, dtype=p[0].dtype, device=p[0].device)
        tilt = torch.tan(self.u_max[0] - dbar * self._d_scale[0])
        vert = self.az_max - dbar * self._d_scale[2]
        return (p[0] * x[3] + p[1] * x[4] + p[2] * x[5]
                + self.g * tilt * (p[3].abs() + p[4].abs()) + vert * p[5].abs())


def lift_planar(x4: torch.Tensor, z: float, vz: float = 0.0) -> torch.Tensor:
    """[..., 4] planar states (x, y, vx, vy) -> [..., 6] at height z, vertical speed vz."""
    x4 = torch.as_tensor(x4)
    zc = torch.full_like(x4[..., :1], float(z))
    vc = torch.full_like(x4[..., :1], float(vz))
    return torch.cat([x4[..., :2], zc, x4[..., 2:4], vc], dim=-1)
