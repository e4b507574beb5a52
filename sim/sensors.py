"""Sensors of the simulated Crazyflie: the Flow deck v2 state estimate and its down-facing ToF
(VL53L1x), a forward-facing multizone ToF row (VL53L5CX reduced to 8 zones) and the battery.

All batched over N drones; randomness only through a seeded ``np.random.Generator``.
Internal conventions of course/frames.py (rad, user-sense pitch); the firmware side converts to
the log conventions.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np

from crazy_safegil.course.frames import TOF_FOV_DEG, TOF_MAX_M, TOF_ZONES, tof_zone_angles_rad
from crazy_safegil.course.geometry import cylinder_arrays
from crazy_safegil.course.scene import Scene

from .dynamics import PITCH, ROLL, STATE_DIM, VX, YAW, DroneParams, X, Y, Z

ZRANGE_MAX_MM = 4000  # VL53L1x long-distance mode, about 4 m


class Schedule:
    """A sensor that produces a new reading every period_s from t0_s on (the 15 Hz ToF row):
    `schedule(t_s)` is True once per period, at the first call at or after its time."""

    def __init__(self, period_s: float, t0_s: float = 0.0):
        self.period_s, self.next_s = float(period_s), float(t0_s)

    def __call__(self, t_s: float) -> bool:
        if t_s + 1e-9 >= self.next_s:
            self.next_s += self.period_s
            return True
        return False


@dataclass(frozen=True)
class SensorNoise:
    """Noise of the sensors (standard deviations, Gaussian). Defaults are rough figures for a
    Flow deck v2 indoors over a textured floor: x/y drift a random walk of 1 cm/sqrt(s)
    (optical-flow integration error), velocity noise 2 cm/s, attitude noise 0.3 deg,
    VL53L1x range noise 3 mm (datasheet: a few mm in short mode), VL53L5CX zone noise 10 mm."""

    pos_drift_m_per_sqrt_s: float = 0.01
    vel_noise_m_s: float = 0.02
    att_noise_rad: float = math.radians(0.3)
    zrange_noise_mm: float = 3.0
    tof_noise_mm: float = 10.0

    @classmethod
    def none(cls) -> "SensorNoise":
        """Exact sensors."""
        return cls(0.0, 0.0, 0.0, 0.0, 0.0)

    @property
    def is_exact(self) -> bool:
        return not any((self.pos_drift_m_per_sqrt_s, self.vel_noise_m_s, self.att_noise_rad,
                        self.zrange_noise_mm, self.tof_noise_mm))


class FlowDeckEstimator:
    """The firmware's state estimate with a Flow deck v2: truth + x/y drift (random walk, per drone)
    + white noise on z (from the ToF range), velocity and attitude. est [N, 9], same convention as
    the state."""

    def __init__(self, n: int, noise: SensorNoise = SensorNoise(), rng: np.random.Generator | int | None = 0):
        self.n = int(n)
        self.noise = noise
        # a Generator, or anything that draws like one (batch.RepeatedNoise)
        self.rng = np.random.default_rng(rng) if rng is None or isinstance(rng, (int, np.integer)) else rng
        self.drift_m = np.zeros((self.n, 2))

    def reset(self) -> None:
        self.drift_m[:] = 0.0

    def estimate(self, state, dt_s: float) -> np.ndarray:
        """Advance the drift by dt_s and return the estimate of state [N, 9]."""
        nz = self.noise
        est = np.array(state, dtype=np.float64, copy=True)
        if est.shape != (self.n, STATE_DIM):
            raise ValueError(f"state must be [{self.n}, {STATE_DIM}], got {est.shape}")
        if nz.pos_drift_m_per_sqrt_s > 0.0:
            self.drift_m += (nz.pos_drift_m_per_sqrt_s * math.sqrt(dt_s)) * self.rng.standard_normal((self.n, 2))
        est[:, X:Y + 1] += self.drift_m
        if nz.zrange_noise_mm > 0.0:
            est[:, Z] += (nz.zrange_noise_mm * 1e-3) * self.rng.standard_normal(self.n)
        if nz.vel_noise_m_s > 0.0:
            est[:, VX:VX + 3] += nz.vel_noise_m_s * self.rng.standard_normal((self.n, 3))
        if nz.att_noise_rad > 0.0:
            est[:, ROLL:YAW + 1] += nz.att_noise_rad * self.rng.standard_normal((self.n, 3))
        return est

    def estimate_one(self, s: list, dt_s: float) -> list:
        """`estimate` for one drone (n = 1) whose state is a list of 9 floats: the same random
        draws in the same order (drawn in one call: a Generator's normals do not depend on how
        they are split into calls) and the same arithmetic, on floats."""
        nz = self.noise
        e = list(s)
        d = self.drift_m[0]
        n = 2 * (nz.pos_drift_m_per_sqrt_s > 0.0) + (nz.zrange_noise_mm > 0.0) + 3 * (nz.vel_noise_m_s > 0.0) \
            + 3 * (nz.att_noise_rad > 0.0)
        w = self.rng.standard_normal(n).tolist() if n else []
        k = 0
        if nz.pos_drift_m_per_sqrt_s > 0.0:
            c = nz.pos_drift_m_per_sqrt_s * math.sqrt(dt_s)
            d[0] += c * w[0]
            d[1] += c * w[1]
            k = 2
        dx, dy = d.tolist()
        e[X] += dx
        e[Y] += dy
        if nz.zrange_noise_mm > 0.0:
            e[Z] += (nz.zrange_noise_mm * 1e-3) * w[k]
            k += 1
        if nz.vel_noise_m_s > 0.0:
            for i in range(3):
                e[VX + i] += nz.vel_noise_m_s * w[k + i]
            k += 3
        if nz.att_noise_rad > 0.0:
            for i in range(3):
                e[ROLL + i] += nz.att_noise_rad * w[k + i]
        return e


def zrange_mm(state, noise: SensorNoise | None = None, rng: np.random.Generator | None = None) -> np.ndarray:
    """Down-facing ToF range (mm), uint16 [N]: the distance from the drone's centre to the floor
    along the tilted body -z axis, z / (cos roll cos pitch); ZRANGE_MAX_MM when out of range or
    when the sensor does not face the floor."""
    c = np.cos(state[:, ROLL]) * np.cos(state[:, PITCH])
    with np.errstate(divide="ignore", invalid="ignore"):
        r = np.where(c > 1e-3, state[:, Z] / np.maximum(c, 1e-3), np.inf) * 1000.0
    valid = r < ZRANGE_MAX_MM
    if noise is not None and noise.zrange_noise_mm > 0.0:
        if rng is None:
            raise ValueError("zrange_mm: noise given without rng")
        r = r + noise.zrange_noise_mm * rng.standard_normal(r.shape)
    r = np.where(valid, np.clip(r, 0.0, ZRANGE_MAX_MM), ZRANGE_MAX_MM)
    return np.rint(r).astype(np.uint16)


# The VL53L5CX in 8x8 mode and the row the onboard code makes of it. The firmware app's C
# (firmware_policy/src/tofrow.c, tofrow_reduce) implements tof_row_from_frame zone for zone;
# tests/test_tofrow.py feeds the same frames to both.
TOF_GRID = TOF_ZONES               # zones per side of the frame: one row zone per frame column
TOF_ROW_FRAME_ROWS = (3, 4)        # the two frame rows that straddle the horizon (either count)
TOF_VALID_STATUS = (5, 9)          # ULD target_status: 5 = range valid, 9 = valid with a large pulse
TOF_NO_TARGET_STATUS = 255         # ULD: no target detected in the zone
TOF_MAX_RANGE_MM = round(TOF_MAX_M * 1000)


def tof_frame_mm(state, scene: Scene, noise: SensorNoise | None = None, rng: np.random.Generator | None = None,
                 fov_deg: float = TOF_FOV_DEG, max_range_mm: int = TOF_MAX_RANGE_MM) -> tuple[np.ndarray, np.ndarray]:
    """The 8x8 frame of a forward-facing VL53L5CX as ST's ULD API reports it: (distance_mm int16
    [N, 64], target_status uint8 [N, 64]), zone 8 r + c.

    Layout (ULD order, sensor upright and facing forward): r = 0 is the top row; column c looks
    at horizontal zone 7 - c of `course.frames.tof_zone_angles_rad` (the ULD's columns run right to left as
    seen from behind the sensor, so c = 7 is the leftmost, +y side). Each zone spans fov_deg / 8
    in azimuth and elevation and reports the nearest hit over its whole angular extent (radial
    distance): the walls and the vertical cylinders at the horizontal nearest distance (exact, see
    _tof_dist_m) over the cosine of the zone's elevation closest to level, the floor and the ceiling
    at the zone's steepest ray. Tilt is ignored (the frame rotates with yaw only). No hit within
    max_range_mm: status 255 and distance 0. Noise (tof_noise_mm per zone) is added to hits and the
    result clipped to [0, max_range_mm].
    """
    s = state
    n = s.shape[0]
    off = tof_zone_angles_rad(TOF_GRID, fov_deg)
    w = math.radians(fov_deg) / TOF_GRID
    hw = w / 2.0
    t_h = np.empty((n, TOF_GRID))
    for i in range(0, n, _CHUNK):  # chunks keep the temporaries in cache
        j = min(n, i + _CHUNK)
        t_h[i:j] = _tof_dist_m(s[i:j, X], s[i:j, Y], s[i:j, YAW], scene, off, hw)
    e_top, e_bot, cos_level, sin_floor, sin_ceil = _tof_frame_rows(fov_deg)
    z = np.clip(s[:, Z], 0.0, None)[:, None]
    with np.errstate(divide="ignore"):
        floor = np.where(e_bot < 0.0, z / sin_floor, np.inf)            # [N, R]
        ceil = np.where(e_top > 0.0, np.clip(scene.ceiling_m - s[:, Z], 0.0, None)[:, None] / sin_ceil, np.inf)
    # [N, R, k] with k the horizontal zone (0 = leftmost); the ULD's column c is k = 7 - c.
    t = np.minimum(t_h[:, None, :] / cos_level[None, :, None], np.minimum(floor, ceil)[:, :, None])
    t = t[:, :, ::-1]
    mm = t * 1000.0
    hit = mm < max_range_mm
    if noise is not None and noise.tof_noise_mm > 0.0:
        if rng is None:
            raise ValueError("tof_frame_mm: noise given without rng")
        mm = mm + noise.tof_noise_mm * rng.standard_normal(mm.shape)
    dist = np.where(hit, np.rint(np.clip(mm, 0.0, max_range_mm)), 0.0).astype(np.int16)
    status = np.where(hit, TOF_VALID_STATUS[0], TOF_NO_TARGET_STATUS).astype(np.uint8)
    return dist.reshape(n, TOF_GRID * TOF_GRID), status.reshape(n, TOF_GRID * TOF_GRID)


@functools.lru_cache(maxsize=4)
def _tof_frame_rows(fov_deg: float) -> tuple[np.ndarray, ...]:
    """Per frame row [R] (read-only): upper and lower edge (rad), the cosine of the elevation closest
    to level, the sines of the steepest rays down (floor) and up (ceiling); see tof_frame_mm."""
    w = math.radians(fov_deg) / TOF_GRID
    e_top = math.radians(fov_deg) / 2.0 - np.arange(TOF_GRID) * w
    e_bot = e_top - w
    e_level = np.where((e_top > 0.0) & (e_bot < 0.0), 0.0, np.minimum(np.abs(e_top), np.abs(e_bot)))
    rows = (e_top, e_bot, np.cos(e_level), np.sin(np.maximum(-e_bot, 1e-9)), np.sin(np.maximum(e_top, 1e-9)))
    for a in rows:
        a.flags.writeable = False
    return rows


def tof_row_from_frame(distance_mm, status, flip: bool = False) -> np.ndarray:
    """The 8-zone row (uint16 [N, 8], mm, d0 leftmost) of 8x8 frames in ULD order ([N, 64] or [64]).

    Per column, the nearest valid zone (target_status 5 or 9) of frame rows 3 and 4, the pair that
    straddles the horizon whichever way the ULD counts rows (the rows above and below see the
    ceiling and, from 2.5 m at 0.5 m height, the floor); distances clipped to [0, 4000] mm; no
    valid zone in the column: 4000 mm (the simulator's 'nothing within range'). Column c gives
    d[7 - c]; flip=True (a sensor mounted upside down) gives d[c].
    """
    d = np.asarray(distance_mm).reshape(-1, TOF_GRID, TOF_GRID)[:, TOF_ROW_FRAME_ROWS, :].astype(np.int32)
    st = np.asarray(status).reshape(-1, TOF_GRID, TOF_GRID)[:, TOF_ROW_FRAME_ROWS, :]
    valid = np.isin(st, TOF_VALID_STATUS)
    d = np.where(valid, np.clip(d, 0, TOF_MAX_RANGE_MM), TOF_MAX_RANGE_MM).min(axis=1)
    return (d if flip else d[:, ::-1]).astype(np.uint16)


def tof_row_mm(state, scene: Scene, noise: SensorNoise | None = None, rng: np.random.Generator | None = None,
               fov_deg: float = TOF_FOV_DEG, max_range_mm: int = TOF_MAX_RANGE_MM) -> np.ndarray:
    """The 8-zone row of the forward-facing VL53L5CX (mm), uint16 [N, 8]: the 8x8 frame
    (tof_frame_mm) reduced as the onboard app does (tof_row_from_frame).

    Frame rows 3 and 4 include level, so the row is the horizontal-plane ray cast from the drone's
    centre at heading yaw against the cylinders and the arena walls: zone k (0 leftmost = +y side)
    covers fov_deg / 8 of the field of view and reports the nearest hit over its whole angular
    width, computed exactly (the limit of infinitely many sub-rays), because the nearest point of
    a circle (or a wall line) within a wedge lies on the ray closest in angle to the circle's
    centre (the wall's normal). No hit within max_range_mm -> max_range_mm.
    """
    return tof_row_from_frame(*tof_frame_mm(state, scene, noise, rng, fov_deg, max_range_mm))


_CHUNK = 2048


def tof_row_one(s: list, scene: Scene, noise: SensorNoise | None = None, rng: np.random.Generator | None = None,
                fov_deg: float = TOF_FOV_DEG, max_range_mm: int = TOF_MAX_RANGE_MM) -> list:
    """`tof_row_mm` for one drone whose state is a list of 9 floats: the same arithmetic on floats
    and the same random draws (a whole frame's, tested equal), for the frame rows the row is made of
    only (TOF_ROW_FRAME_ROWS); a list of 8 ints (mm)."""
    n_zones = TOF_GRID
    half, w = math.radians(fov_deg) / 2.0, math.radians(fov_deg) / n_zones
    hw = w / 2.0
    ch, sh = math.cos(hw), math.sin(hw)
    px, py, yaw = s[X], s[Y], s[YAW]
    cyw, syw = math.cos(yaw), math.sin(yaw)
    (lx, ly), (hx, hy) = scene.arena_lo_m, scene.arena_hi_m
    cyls = cylinder_arrays(scene)
    cyls = list(zip(cyls[0].tolist(), cyls[1].tolist())) if scene.cylinders else []
    out = []
    for k in range(n_zones):
        off = half - (k + 0.5) * w
        co, so = math.cos(off), math.sin(off)
        ux, uy = cyw * co - syw * so, syw * co + cyw * so
        aux, auy = abs(ux), abs(uy)
        t = math.inf
        for dist, dot, crs in ((hx - px, ux, auy), (hy - py, uy, aux), (px - lx, -ux, auy), (py - ly, -uy, aux)):
            sg = crs * ch - dot * sh
            cg = dot * ch + crs * sh if sg > 0.0 else 1.0
            if cg > 1e-12:
                t = min(t, max(dist, 0.0) / cg)
        for (cx, cy), r in cyls:
            wx, wy = cx - px, cy - py
            d2 = wx * wx + wy * wy
            if d2 < r * r:
                t = 0.0
                continue
            dot = ux * wx + uy * wy
            crs = abs(ux * wy - uy * wx)
            sg = max(crs * ch - dot * sh, 0.0)
            cg = dot * ch + crs * sh if sg > 0.0 else math.sqrt(d2)
            disc = r * r - sg * sg
            if disc >= 0.0 and cg > 0.0:
                t = min(t, cg - math.sqrt(max(disc, 0.0)))
        out.append(t)
    normals = None
    if noise is not None and noise.tof_noise_mm > 0.0:
        if rng is None:
            raise ValueError("tof_row_one: noise given without rng")
        normals = rng.standard_normal(n_zones * n_zones).tolist()     # the frame's draws, zone 8 r + c
    e_top, e_bot, cos_level, sin_floor, sin_ceil = _tof_frame_rows(fov_deg)
    z, head = max(s[Z], 0.0), max(scene.ceiling_m - s[Z], 0.0)
    rows = [(r, float(cos_level[r]), z / float(sin_floor[r]) if e_bot[r] < 0.0 else math.inf,
             head / float(sin_ceil[r]) if e_top[r] > 0.0 else math.inf) for r in TOF_ROW_FRAME_ROWS]
    row = []
    for k, t_h in enumerate(out):
        c = n_zones - 1 - k                     # the ULD's column of horizontal zone k
        nearest = TOF_MAX_RANGE_MM              # tof_row_from_frame: the nearest valid zone of the column
        for r, cos_l, floor, ceil in rows:
            mm = min(t_h / cos_l, min(floor, ceil)) * 1000.0
            if mm < max_range_mm:               # a hit (status valid)
                if normals is not None:
                    mm = mm + noise.tof_noise_mm * normals[n_zones * r + c]
                nearest = min(nearest, round(min(max(mm, 0.0), max_range_mm)))
        row.append(nearest)
    return row


def zrange_one(s: list, noise: SensorNoise | None = None, rng: np.random.Generator | None = None) -> int:
    """`zrange_mm` for one drone whose state is a list of 9 floats (tested equal)."""
    c = math.cos(s[ROLL]) * math.cos(s[PITCH])
    r = s[Z] / max(c, 1e-3) * 1000.0 if c > 1e-3 else math.inf
    valid = r < ZRANGE_MAX_MM
    if noise is not None and noise.zrange_noise_mm > 0.0:
        if rng is None:
            raise ValueError("zrange_one: noise given without rng")
        r = r + noise.zrange_noise_mm * rng.standard_normal()
    return round(min(max(r, 0.0), ZRANGE_MAX_MM)) if valid else ZRANGE_MAX_MM


FLOW_NPIX = 35.0              # PMW3901 pixels across its aperture (the firmware's mm_flow.c)
FLOW_THETAPIX_RAD = 0.71674   # 2 sin(42 deg / 2), the aperture in mm_flow.c
FLOW_RESOLUTION = 0.10        # counts reported per motion pixel, inverse (mm_flow.c)
FLOW_COUNTS_PER_RAD = FLOW_NPIX / FLOW_THETAPIX_RAD / FLOW_RESOLUTION   # counts per rad of image motion


def flow_counts_one(vx_body_m_s: float, vy_body_m_s: float, z_m: float, cos_tilt: float, gyro_x_rad_s: float,
                    gyro_y_rad_s: float, dt_s: float, noise_counts: float = 0.0,
                    rng: np.random.Generator | None = None) -> tuple[int, int]:
    """The Flow deck v2's accumulated motion (deltaX, deltaY as flowdeck_v1v2.c hands them to the
    estimator: `accpx`, `accpy`, integer counts) over dt_s: the inverse of the firmware's flow
    measurement model (mm_flow.c, lever arm 0), so the firmware's Kalman filter fed these sees
    a camera that agrees with its own model, plus Gaussian count noise and the integer rounding
    of the sensor. Body-frame velocities (the Kalman filter's PX, PY), height above the floor,
    cos_tilt = R[2][2] = cos roll cos pitch, body rates (rad/s, right-handed)."""
    k = dt_s * FLOW_COUNTS_PER_RAD
    z = max(z_m, 0.1)      # mm_flow.c saturates its height at 0.1 m
    nx = k * (vx_body_m_s * cos_tilt / z - gyro_y_rad_s)
    ny = k * (vy_body_m_s * cos_tilt / z + gyro_x_rad_s)
    if noise_counts > 0.0:
        if rng is None:
            raise ValueError("flow_counts_one: noise given without rng")
        wx, wy = rng.standard_normal(2).tolist()
        nx, ny = nx + noise_counts * wx, ny + noise_counts * wy
    return round(nx), round(ny)


def _tof_dist_m(px, py, yaw, scene: Scene, off, hw):
    """Nearest hit distance (m, inf for none) per horizontal zone, [n, Z]; see tof_row_mm."""
    n = px.shape[0]
    ch, sh = math.cos(hw), math.sin(hw)
    cyw, syw = np.cos(yaw)[:, None], np.sin(yaw)[:, None]
    co, so = np.cos(off), np.sin(off)
    ux = cyw * co - syw * so  # [N, Z] unit vectors of the zone centre directions (world)
    uy = syw * co + cyw * so
    # A target direction at angle delta from a zone's centre: the zone's nearest ray is at
    # g = max(|delta| - hw, 0) from it. With dot = cos(delta), crs = |sin(delta)| (times the
    # distance D): D sin g = max(crs ch - dot sh, 0), D cos g = dot ch + crs sh (or D if g = 0).
    # Walls: outward normals +x, +y, -x, -y; the nearest ray over a zone is the one closest to
    # the normal, at distance d / cos g.
    (lx, ly), (hx, hy) = scene.arena_lo_m, scene.arena_hi_m
    t = np.full((n, off.shape[0]), np.inf)
    aux, auy = np.abs(ux), np.abs(uy)
    for dist, dot, crs in ((hx - px, ux, auy), (hy - py, uy, aux), (px - lx, -ux, auy), (py - ly, -uy, aux)):
        sg = crs * ch - dot * sh
        cg = np.where(sg > 0.0, dot * ch + crs * sh, 1.0)
        with np.errstate(divide="ignore", invalid="ignore"):
            tw = np.where(cg > 1e-12, np.maximum(dist, 0.0)[:, None] / cg, np.inf)
        np.minimum(t, tw, out=t)
    if scene.cylinders:
        c, r = cylinder_arrays(scene)
        for (cx, cy), rc in zip(c.tolist(), r.tolist()):
            np.minimum(t, _cyl_hits(px, py, ux, uy, cx, cy, rc, ch, sh), out=t)
    return t


def _cyl_hits(px, py, ux, uy, cx, cy, r, ch, sh):
    """Nearest hit per zone [n, Z] of one cylinder (inf for none); see tof_row_mm."""
    wx = (cx - px)[:, None]  # [n, 1]
    wy = (cy - py)[:, None]
    d2 = wx * wx + wy * wy
    dot = ux * wx + uy * wy  # [n, Z] = D cos(delta)
    crs = np.abs(ux * wy - uy * wx)  # D |sin(delta)|
    sg = np.maximum(crs * ch - dot * sh, 0.0)  # D sin g
    cg = np.where(sg > 0.0, dot * ch + crs * sh, np.sqrt(d2))  # D cos g
    disc = r * r - sg * sg
    hit = (disc >= 0.0) & (cg > 0.0)
    tc = np.where(hit, cg - np.sqrt(np.maximum(disc, 0.0)), np.inf)
    return np.where(d2 < r * r, 0.0, tc)  # inside the cylinder: 0

class Battery:
    """A 1S 250 mAh LiPo (the Crazyflie 2.1 stock battery), batched over N.

    Open-circuit voltage: a piecewise-linear LiPo curve of the state of charge (4.20 V full,
    3.70 V nominal around the middle, 3.30 V near empty, 3.00 V empty); terminal voltage
    vbat = ocv(soc) - r_int * current, with current = idle + hover_current * (F / F_hover)^1.5
    (momentum theory: rotor power ~ thrust^1.5). Defaults give ~2.1 A at hover, so a full
    battery lasts ~7 min of hover (0.25 Ah / 2.14 A), and sag of ~0.25 V at hover.
    """

    _SOC = np.array([0.0, 0.05, 0.1, 0.2, 0.5, 0.8, 0.95, 1.0])
    _OCV = np.array([3.00, 3.30, 3.50, 3.62, 3.75, 3.95, 4.10, 4.20])

    def __init__(self, n: int, params: DroneParams = DroneParams(), capacity_mah: float = 250.0,
                 r_int_ohm: float = 0.12, hover_current_a: float = 2.06, idle_current_a: float = 0.08,
                 soc0: float = 1.0):
        self.n = int(n)
        self.params = params
        self.capacity_c = capacity_mah * 3.6  # coulombs
        self.r_int_ohm = r_int_ohm
        self.hover_current_a = hover_current_a
        self.idle_current_a = idle_current_a
        self._f_hover = params.mass_kg * params.gravity_m_s2
        self.soc = np.full(self.n, float(soc0))

    @classmethod
    def soc_at(cls, ocv_v: float | None) -> float:
        """The state of charge (0..1) whose open-circuit voltage is ocv_v (V); None: full."""
        return 1.0 if ocv_v is None else float(np.interp(ocv_v, cls._OCV, cls._SOC))

    def current_a(self, thrust_pwm) -> np.ndarray:
        f = self.params.thrust_n(thrust_pwm)
        return self.idle_current_a + self.hover_current_a * (f / self._f_hover) ** 1.5

    def step(self, thrust_pwm, dt_s: float) -> None:
        """Discharge by the current drawn at thrust_pwm [N] over dt_s."""
        self.soc = np.maximum(self.soc - self.current_a(thrust_pwm) * dt_s / self.capacity_c, 0.0)

    def ocv_v(self) -> np.ndarray:
        return np.interp(self.soc, self._SOC, self._OCV)

    def vbat_v(self, thrust_pwm=0.0) -> np.ndarray:
        """Terminal voltage (V) [N] under the load of thrust_pwm (0 = motors off)."""
        i = np.broadcast_to(self.current_a(thrust_pwm), self.soc.shape)
        return self.ocv_v() - self.r_int_ohm * i

    # One battery (n = 1) on floats, for the single simulated drone's 100 Hz loop.
    def _current_one(self, thrust_pwm: float) -> float:
        p = self.params
        pwm = min(max(thrust_pwm, 0.0), p.pwm_max)
        f = p.n_motors * ((p.thrust_a * pwm + p.thrust_b) * pwm + p.thrust_c) if pwm > 0.0 else 0.0
        return self.idle_current_a + self.hover_current_a * (f / self._f_hover) ** 1.5

    def step_one(self, thrust_pwm: float, dt_s: float) -> None:
        self.soc[0] = max(float(self.soc[0]) - self._current_one(thrust_pwm) * dt_s / self.capacity_c, 0.0)

    def vbat_one(self, thrust_pwm: float) -> float:
        return float(np.interp(self.soc[0], self._SOC, self._OCV)) - self.r_int_ohm * self._current_one(thrust_pwm)
