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

Failure (l <= 0): the planar failure of guidance.problem (cylinders grown by the
drone radius + margin, leaving the shrunk arena, |vx| or |vy| > v_limit) union the
floor z < z_floor_m (0.2 m by default; the published evaluation used 0.37 m), the
ceiling z > scene ceiling - ceiling_clearance_m, and |vz| > vz_limit_m_s (1.2 m/s,
which closes the problem as the planar speed limit does). Signed distances in m.
"""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field

import torch

from crazy_safegil.guidance.problem import GuidanceConfig
from crazy_safegil.reach import sets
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


@dataclass(frozen=True)
class Quadrotor6DConfig:
    guidance: GuidanceConfig = field(default_factory=GuidanceConfig)
    az_max_m_s2: float = 2.0          # |vertical acceleration command| about hover
    az_d_scale_m_s2: float = 0.0      # vertical disturbance bound = dbar x this (paper: none)
    z_floor_m: float = 0.2            # failure below (the published evaluation: 0.37 m)
    ceiling_clearance_m: float = 0.1  # failure above scene.ceiling_m - this
    vz_limit_m_s: float = 1.2         # |vz| above this counts as failure
    vz_max_m_s: float = 1.5           # sampled vz extent (as GuidanceConfig.v_max_m_s for vx, vy)

    def system(self) -> Quadrotor6D:
        g = self.guidance
        return Quadrotor6D(g=g.gravity_m_s2, u_max=math.radians(g.u_max_deg), d_scale=math.radians(g.d_scale_deg),
                           az_max=self.az_max_m_s2, az_d_scale=self.az_d_scale_m_s2)

    def to_dict(self) -> dict:
        return asdict(self)


def failure(scene, cfg: Quadrotor6DConfig = Quadrotor6DConfig()) -> sets.Shape:
    """l(x) on (x, y, z, vx, vy, vz): the planar failure lifted, union floor, ceiling and |vz| limit."""
    g = cfg.guidance
    grow = g.drone_radius_m + g.margin_m
    lo, hi = scene.arena_lo_m, scene.arena_hi_m
    arena = sets.Box((lo[0] + grow, lo[1] + grow), (hi[0] - grow, hi[1] - grow), axes=(0, 1))
    poles = [sets.Circle((c.x_m, c.y_m), c.radius_m + grow, axes=(0, 1)) for c in scene.cylinders]
    vl = g.v_limit_m_s
    speed = sets.Box((-vl, -vl), (vl, vl), axes=(3, 4))
    height = sets.Box((cfg.z_floor_m,), (scene.ceiling_m - cfg.ceiling_clearance_m,), axes=(2,))
    climb = sets.Box((-cfg.vz_limit_m_s,), (cfg.vz_limit_m_s,), axes=(5,))
    return sets.Union(*poles, sets.Complement(arena), sets.Complement(speed),
                      sets.Complement(height), sets.Complement(climb))


def box(scene, cfg: Quadrotor6DConfig = Quadrotor6DConfig()) -> tuple[list[float], list[float]]:
    """The sampled state box: arena x floor-to-ceiling (0 .. ceiling) x velocities."""
    g = cfg.guidance
    lo, hi = scene.arena_lo_m, scene.arena_hi_m
    v, vz = g.v_max_m_s, cfg.vz_max_m_s
    return ([lo[0], lo[1], 0.0, -v, -v, -vz], [hi[0], hi[1], float(scene.ceiling_m), v, v, vz])


def lift_planar(x4: torch.Tensor, z: float, vz: float = 0.0) -> torch.Tensor:
    """[..., 4] planar states (x, y, vx, vy) -> [..., 6] at height z, vertical speed vz."""
    x4 = torch.as_tensor(x4)
    zc = torch.full_like(x4[..., :1], float(z))
    vc = torch.full_like(x4[..., :1], float(vz))
    return torch.cat([x4[..., :2], zc, x4[..., 2:4], vc], dim=-1)
