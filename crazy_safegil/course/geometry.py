"""Collisions, clearance and goal tests of drones in a Scene, batched over N.

The drone is a sphere of radius radius_m (body.DRONE_RADIUS_M) around its centre (state X, Y, Z)
for cylinders, walls and the ceiling; the floor is z = 0, where the drone rests (see the
simulator's dynamics.step). States in the layout of frames.py.
"""

from __future__ import annotations

import math

import numpy as np

from crazy_safegil.course.body import DRONE_RADIUS_M, FLOOR_IMPACT_SPEED_M_S, FLOOR_IMPACT_TILT_RAD
from crazy_safegil.course.frames import PITCH, ROLL, VZ, X, Y, Z
from crazy_safegil.course.scene import Scene

NONE, CYLINDER, WALL, CEILING, FLOOR = 0, 1, 2, 3, 4
CODE_NAMES = {NONE: "none", CYLINDER: "cylinder", WALL: "arena wall", CEILING: "ceiling", FLOOR: "floor impact"}

_COS_IMPACT_TILT = float(np.cos(FLOOR_IMPACT_TILT_RAD))
_cache: dict[int, tuple[Scene, np.ndarray, np.ndarray]] = {}


def cylinder_arrays(scene: Scene):
    """Cylinder centres [K, 2] and radii [K] (m) of a scene, cached per scene object."""
    hit = _cache.get(id(scene))
    if hit is not None and hit[0] is scene:
        return hit[1], hit[2]
    c = np.array([[cy.x_m, cy.y_m] for cy in scene.cylinders], dtype=np.float64).reshape(-1, 2)
    r = np.array([cy.radius_m for cy in scene.cylinders], dtype=np.float64)
    if len(_cache) > 64:
        _cache.clear()
    _cache[id(scene)] = (scene, c, r)
    return c, r


def _center_dist(xy, scene: Scene):
    c, r = cylinder_arrays(scene)
    dx = xy[:, 0:1] - c[:, 0]
    dy = xy[:, 1:2] - c[:, 1]
    return np.sqrt(dx * dx + dy * dy), r


def collisions(state, scene: Scene, radius_m: float) -> np.ndarray:
    """Collision code per drone, int8 [N]: 0 none, 1 cylinder, 2 arena wall, 3 ceiling,
    4 floor impact (touching the floor, z <= 0, falling faster than 1.0 m/s or tilted over 45 deg).
    Where several apply, the lowest non-zero code wins."""
    s = state
    n = s.shape[0]
    if n == 1:
        return np.array([collision_one(s[0].tolist(), scene, radius_m)], dtype=np.int8)
    code = np.zeros(n, dtype=np.int8)
    z = s[:, Z]
    on_floor = z <= 0.0
    if on_floor.any():
        cos_tilt = np.cos(s[:, ROLL]) * np.cos(s[:, PITCH])
        floor = on_floor & ((s[:, VZ] < -FLOOR_IMPACT_SPEED_M_S) | (cos_tilt < _COS_IMPACT_TILT))
        code[floor] = FLOOR
    code[z + radius_m > scene.ceiling_m] = CEILING
    x, y = s[:, X], s[:, Y]
    (lx, ly), (hx, hy) = scene.arena_lo_m, scene.arena_hi_m
    wall = (x < lx + radius_m) | (x > hx - radius_m) | (y < ly + radius_m) | (y > hy - radius_m)
    code[wall] = WALL
    if scene.cylinders:
        c, r = cylinder_arrays(scene)
        lim = r + radius_m
        lim2 = lim * lim
        dx = x[:, None] - c[:, 0]
        dy = y[:, None] - c[:, 1]
        hit = (dx * dx + dy * dy < lim2).any(axis=1)
        code[hit] = CYLINDER
    return code


def collision_one(v, scene: Scene, radius_m: float) -> int:
    """`collisions` for one drone whose state is a list of 9 floats (the same comparisons on the
    same IEEE values; tested equal)."""
    x, y, z = v[X], v[Y], v[Z]
    cyls, (wx0, wy0, wx1, wy1), top = _limits_one(scene, radius_m)
    for cx, cy, lim2 in cyls:
        dx = x - cx
        dy = y - cy
        if dx * dx + dy * dy < lim2:
            return CYLINDER
    if x < wx0 or x > wx1 or y < wy0 or y > wy1:
        return WALL
    if z + radius_m > top:
        return CEILING
    if z <= 0.0 and (v[VZ] < -FLOOR_IMPACT_SPEED_M_S or math.cos(v[ROLL]) * math.cos(v[PITCH]) < _COS_IMPACT_TILT):
        return FLOOR
    return NONE


_limits_cache: dict = {}


def _limits_one(scene: Scene, radius_m: float):
    """The limits collision_one compares against, as floats, computed with the batched path's
    operations (lim * lim, lo + r, hi - r) once per scene and radius."""
    key = (id(scene), radius_m)
    hit = _limits_cache.get(key)
    if hit is not None and hit[0] is scene:
        return hit[1]
    c, r = cylinder_arrays(scene)
    cyls = []
    for (cx, cy), rc in zip(c.tolist(), r.tolist()):
        lim = rc + radius_m
        cyls.append((cx, cy, lim * lim))
    (lx, ly), (hx, hy) = scene.arena_lo_m, scene.arena_hi_m
    limits = (tuple(cyls), (lx + radius_m, ly + radius_m, hx - radius_m, hy - radius_m), scene.ceiling_m)
    if len(_limits_cache) > 64:
        _limits_cache.clear()
    _limits_cache[key] = (scene, limits)
    return limits


def clearance_m(xy, scene: Scene, radius_m: float = DRONE_RADIUS_M) -> np.ndarray:
    """Distance (m) from the drone's surface to the nearest cylinder surface, [N]; negative when
    overlapping, inf where the scene has no cylinders. Walls are not counted."""
    xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
    if not scene.cylinders:
        return np.full(xy.shape[0], np.inf)
    d, r = _center_dist(xy, scene)
    return (d - r).min(axis=1) - radius_m


def in_goal(xy, scene: Scene) -> np.ndarray:
    """True where the (x, y) lies in the scene's goal box (edges included), bool [N]."""
    xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
    return in_goal_at(xy[:, 0], xy[:, 1], scene)


# The goal is reached by stopping in the goal box: inside it at no more than GOAL_STOP_M_S for
# GOAL_HOLD_S without a break. A pilot flies in and brakes there; a flight that crosses the box
# (and meets the far wall behind it) has not reached it, however slowly it crossed. A hovering
# drone's speed noise is a few cm/s; the pilots cruise at 0.5-0.9 m/s.
GOAL_STOP_M_S = 0.2
GOAL_HOLD_S = 0.5


def stopped_in_goal(x, y, vx, vy, scene: Scene):
    """True where the drone is inside the goal box (in_goal_at) at a horizontal speed of at most
    GOAL_STOP_M_S (m, m/s; arrays elementwise, or floats for one drone)."""
    slow = vx * vx + vy * vy <= GOAL_STOP_M_S ** 2
    return in_goal_at(x, y, scene) & slow


def goal_held_s(held_s, stopped, dt_s: float):
    """The time (s) each drone has now been stopped in the goal box without a break: held_s + dt_s
    where `stopped` (stopped_in_goal), else 0 (arrays, or floats for one drone). The goal is reached
    once that is GOAL_HOLD_S (reached_goal)."""
    if isinstance(stopped, np.ndarray):
        return np.where(stopped, held_s + dt_s, 0.0)
    return held_s + dt_s if stopped else 0.0


def reached_goal(held_s):
    """True where a drone has been stopped in the goal box for GOAL_HOLD_S (1 us tolerance: held_s
    is a sum of 10 ms periods)."""
    return held_s >= GOAL_HOLD_S - 1e-6


def in_goal_at(x, y, scene: Scene):
    """in_goal of x and y given apart: arrays (elementwise), or floats for one point (a bool, without
    numpy's per-call cost: the teleop loop asks every step)."""
    (lx, ly), (hx, hy) = scene.goal_lo_m, scene.goal_hi_m
    return (x >= lx) & (x <= hx) & (y >= ly) & (y <= hy)
