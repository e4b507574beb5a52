"""The ToF memory: the nearest obstacle the ToF row has seen in the last 4 s, as a policy input.

Why: the VL53L5CX row looks 45 deg wide, straight ahead. A drone passing between two cylinders
has them beside it, outside that view, for the last 0.3-0.5 m before the closest approach. On
the unseen w22c course, whose gaps are 0.16 m narrower than w22's, nearly every collision of the
policies without memory was with a cylinder of the row the drone was passing through (measured
on the demo's flights: 110 of 133 BC crashes, 132 of 140 SAFE-GIL crashes on the same cylinder,
at its side facing the gap). The policy saw it on the approach and forgot it. The memory keeps
what was seen where it was seen (world frame, from the state estimate), so the policy knows the
geometry it is passing.

Definition, identical here, offline over an episode's frames (`episode_features`), online for N
drones (`ToFMemory`) and in the generated C (`crazy_safegil.export.cgen`, policy_memory_t):

- every SAMPLE_EVERY-th step since the start of the episode (steps 0, 10, 20, ... of 100 Hz, so
  at 10 Hz; the row is new at 15 Hz, so some rows are skipped, but the cylinders stand still and
  at 0.7 m/s the stored rows are 7 cm apart), the hits of that step's row are stored: zone k's reading
  d_k (m) with 0 < d_k < TOF_MAX_M is the world point (x, y) + d_k (cos a_k, sin a_k), with
  a_k = yaw + the zone's centre angle (`course.frames.tof_zone_angles_rad`, d0 leftmost);
- the last SLOTS stored rows are kept (SLOTS x SAMPLE_EVERY = 400 steps = 4 s);
- the inputs, after storing: `seen_m`, the distance (m) from (x, y) to the nearest kept hit, and
  `seen_ux`, `seen_uy`, the world-frame unit vector towards the obstacle it lies on: towards the
  sum of the kept hits within CLUSTER_M of the nearest one, taken from (x, y); (TOF_MAX_M, 0, 0)
  when nothing is kept or the nearest is TOF_MAX_M or farther;
- a step whose x, y or yaw is not finite stores no hit (on a sampling step its slot is emptied)
  and gives NaN inputs, so the policy falls back to level hover.

x, y (m) and yaw (deg) are the state estimate's, the same numbers the other inputs come from.
Arithmetic is float32, as on board.
"""
from __future__ import annotations

import numpy as np

from crazy_safegil.course import frames
from crazy_safegil.course.frames import TOF_MAX_M, TOF_ZONES

# Why 4 s, kept as 40 rows at 10 Hz: with 2 s (40 rows at 20 Hz) the nearest kept hit pointed more
# than 45 deg away from the nearest cylinder on about half the frames at 0.4-0.8 m clearance, and
# the direction was what the policies lacked (a privileged direction alone gave most of the gain).
# On development pilots and starts only (pilots 900, 1300, 2100, starts 30000, 6 seeds), w22c
# collisions with 2 s / 4 s at 20 Hz / 4 s at 10 Hz: SAFE-GIL 37 / 10 / 5, 12 / 2 / 3 and
# 8 / 1 / 2 %; BC 23 / 82 / 77 % with 2 s and 7 / 20 / 27 % with 4 s at 10 Hz. The on-board scan
# costs per kept point, so 40 rows at 10 Hz keep the 2 s memory's RAM and cycles (6 s: w23 worse).
SAMPLE_EVERY = 10         # steps of 10 ms between stored rows
SLOTS = 40                # stored rows kept: 4 s of memory
# Why the direction aims at the hits around the nearest one, not at the nearest alone: chosen on
# development pilots and starts only (pilots 900, 1300, 2100 at starts 30000 and 3100, 3500, 3900,
# 4300 at 60000; 6 seeds each), w22c collisions per pilot, nearest hit -> this: SAFE-GIL 8/1/2/8/
# 15/5/1 -> 7/1/1/5/7/2/0 %, BC 7/20/27/12/28/31/22 -> 3/17/23/11/25/35/6 %, the other courses
# within 3 points where both were flown. Not because it points closer to the cylinder's centre:
# on the training frames at 0.2-0.8 m clearance both are off by more than 45 deg equally often
# (0-20 % of frames, pilot 900). What differs is along the track: the hits kept of a cylinder are
# those of the face the row saw on the approach, so as the drone passes it their sum turns behind
# it (0.045 m past a cylinder's centre at 0.16 m clearance: (-0.49, -0.87) where the nearest hit
# gives (-0.19, -0.98)), which tells how far past it the drone is; that this is what the policies
# use is a reading, not measured. 0.3 m takes in one cylinder (diameter 0.33 m) and never the
# next: the courses' gaps are 0.6 m or wider.
CLUSTER_M = 0.3
MEMORY_S = SLOTS * SAMPLE_EVERY * 0.01
FEATURES = ("seen_m", "seen_ux", "seen_uy")
NOTHING = (TOF_MAX_M, 0.0, 0.0)

_F = np.float32

_ZONE_COS = np.cos(frames.tof_zone_angles_rad()).astype(_F)
_ZONE_SIN = np.sin(frames.tof_zone_angles_rad()).astype(_F)


LEGACY_DEFINITION = {"sample_every": 5, "slots": 40}   # the 2 s memory, before runs recorded it


def definition() -> dict:
    """What a trained run records of the memory it learned (train.policy checks it on load).
    A definition without cluster_m aimed its direction at the nearest hit alone."""
    return {"sample_every": SAMPLE_EVERY, "slots": SLOTS, "cluster_m": CLUSTER_M}


def describe(d) -> str:
    try:
        aim = f"the hits within {float(d['cluster_m']):g} m of the nearest" if "cluster_m" in d else "the nearest hit"
        return f"{int(d['slots'])} rows every {int(d['sample_every']) * 10} ms " \
               f"({int(d['slots']) * int(d['sample_every']) * 0.01:g} s), aimed at {aim}"
    except (KeyError, TypeError, ValueError):
        return f"an unreadable definition {d!r}"


def read_by(features) -> bool:
    """Whether a policy with these inputs reads the memory (else its step can be left out)."""
    return any(f in FEATURES for f in features)


def hits(x_m, y_m, yaw_deg, tof_m) -> tuple[np.ndarray, np.ndarray]:
    """World points of one ToF row per drone: ([N, 8, 2] m, [N, 8] bool: a hit in range)."""
    x, y = np.asarray(x_m, _F).reshape(-1, 1), np.asarray(y_m, _F).reshape(-1, 1)
    yaw = np.radians(np.asarray(yaw_deg, np.float64)).reshape(-1, 1)
    with np.errstate(invalid="ignore"):
        c, s = np.cos(yaw).astype(_F), np.sin(yaw).astype(_F)
    d = np.asarray(tof_m, _F).reshape(-1, TOF_ZONES)
    # the zone's direction: the body-frame one turned by yaw (cos(a + b) = ..., as the C does)
    ux, uy = c * _ZONE_COS - s * _ZONE_SIN, s * _ZONE_COS + c * _ZONE_SIN
    pts = np.stack([x + d * ux, y + d * uy], -1).astype(_F)
    with np.errstate(invalid="ignore"):
        return pts, (d > 0) & (d < _F(TOF_MAX_M)) & _finite(x, y, yaw)


def _finite(x, y, yaw) -> np.ndarray:
    return np.isfinite(x) & np.isfinite(y) & np.isfinite(yaw)


def nearest(x_m, y_m, pts: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """[N, 3] (seen_m, seen_ux, seen_uy) from points [N, P, 2] and their validity [N, P]: the
    distance to the nearest valid point, and the unit vector to the sum of the valid points within
    CLUSTER_M of it (taken from the drone)."""
    x, y = np.asarray(x_m, _F).reshape(-1, 1), np.asarray(y_m, _F).reshape(-1, 1)
    with np.errstate(invalid="ignore"):
        dx, dy = pts[..., 0] - x, pts[..., 1] - y
        d2 = np.where(valid, dx * dx + dy * dy, np.inf).astype(_F)
    j = d2.argmin(1)
    k = np.arange(len(d2))
    r = np.sqrt(d2[k, j]).astype(_F)
    with np.errstate(invalid="ignore"):
        ex, ey = pts[..., 0] - pts[k, j, 0][:, None], pts[..., 1] - pts[k, j, 1][:, None]
        same = valid & (ex * ex + ey * ey < _F(CLUSTER_M) * _F(CLUSTER_M))   # as the C: float products
    sx, sy = np.where(same, dx, _F(0)).sum(1, dtype=_F), np.where(same, dy, _F(0)).sum(1, dtype=_F)
    s = np.sqrt(sx * sx + sy * sy).astype(_F)
    out = np.empty((len(d2), 3), _F)
    near = r < _F(TOF_MAX_M)
    # the sum holds the nearest hit, so it vanishes only if the drone sits amid the hits it adds
    # up: then the nearest hit's own direction
    aim = near & (s > _F(1e-6))
    out[:] = NOTHING
    out[near, 0] = r[near]
    out[near, 1] = dx[k, j][near] / r[near]
    out[near, 2] = dy[k, j][near] / r[near]
    out[aim, 1] = sx[aim] / s[aim]
    out[aim, 2] = sy[aim] / s[aim]
    return out


class ToFMemory:
    """The memory of N drones flown side by side, one `step` per 10 ms control step."""

    def __init__(self, n: int = 1):
        self.reset(n)

    def reset(self, n: int) -> None:
        self.n, self.calls = int(n), 0
        self.pts = np.zeros((self.n, SLOTS, TOF_ZONES, 2), _F)
        self.valid = np.zeros((self.n, SLOTS, TOF_ZONES), bool)

    def step(self, x_m, y_m, yaw_deg, tof_m) -> np.ndarray:
        """Store this step's row if it is a sampling step, then [N, 3] (seen_m, seen_ux, seen_uy)."""
        if self.calls % SAMPLE_EVERY == 0:
            slot = (self.calls // SAMPLE_EVERY) % SLOTS
            self.pts[:, slot], self.valid[:, slot] = hits(x_m, y_m, yaw_deg, tof_m)
        self.calls += 1
        out = nearest(x_m, y_m, self.pts.reshape(self.n, -1, 2), self.valid.reshape(self.n, -1))
        out[~_finite(*(np.asarray(v, _F).reshape(-1) for v in (x_m, y_m, yaw_deg)))] = np.nan
        return out


def episode_features(x_m, y_m, yaw_deg, tof_m) -> np.ndarray:
    """[T, 3] memory inputs along one episode's frames (100 Hz, in order, from its first frame):
    the numbers `ToFMemory.step` gives frame by frame, computed at once."""
    x, y = np.asarray(x_m, _F).reshape(-1), np.asarray(y_m, _F).reshape(-1)
    t = len(x)
    if t == 0:
        return np.zeros((0, 3), _F)
    pts, ok = hits(x, y, yaw_deg, tof_m)                          # [T, 8, 2], [T, 8]
    last = np.arange(t) - np.arange(t) % SAMPLE_EVERY              # the newest stored row at each step
    rows = last[:, None] - SAMPLE_EVERY * np.arange(SLOTS)[None]   # [T, SLOTS] frames kept
    kept = rows >= 0
    rows = np.clip(rows, 0, None)
    out = np.empty((t, 3), _F)
    for a in range(0, t, 2048):                                    # bounded temporaries
        b = min(t, a + 2048)
        p = pts[rows[a:b]].reshape(b - a, -1, 2)
        v = (ok[rows[a:b]] & kept[a:b, :, None]).reshape(b - a, -1)
        out[a:b] = nearest(x[a:b], y[a:b], p, v)
    out[~_finite(x, y, np.asarray(yaw_deg, _F).reshape(-1))] = np.nan
    return out


def episodes_features(x_m, y_m, yaw_deg, tof_m, episode) -> np.ndarray:
    """`episode_features` of every episode in frames [N] whose episode ids are `episode` [N] (each
    episode's frames in order; the memory starts empty at each episode's first frame)."""
    ep = np.asarray(episode).reshape(-1)
    out = np.empty((len(ep), 3), _F)
    x, y, yaw = (np.asarray(v).reshape(-1) for v in (x_m, y_m, yaw_deg))
    tof = np.asarray(tof_m).reshape(-1, TOF_ZONES)
    for e in np.unique(ep):
        m = np.nonzero(ep == e)[0]
        out[m] = episode_features(x[m], y[m], yaw[m], tof[m])
    return out
