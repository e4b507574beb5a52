"""Scenes: a rectangular arena with a ceiling, vertical cylinder obstacles, a start box and a goal box.

Built-in scenes live in ``crazy_safegil/course/scenes/<name>.json`` (copy one and edit it; load it
with its path). Geometry in the world frame of frames.py (x forward, y left, metres).
"""

from __future__ import annotations

import hashlib
import json
import math
import re
from dataclasses import dataclass
from pathlib import Path

from crazy_safegil import validate
from crazy_safegil.course.body import DRONE_RADIUS_M
from crazy_safegil.errors import UserError

SCENE_DIR = Path(__file__).resolve().parent / "scenes"
EXAMPLE = "crazy_safegil/course/scenes/w11.json"
_BUILTIN = ("empty", "w11", "w22", "w22c", "w23")
# A scene's name becomes part of file names (caches, evaluation folders): one plain path component.
_NAME = re.compile(r"[A-Za-z0-9_][A-Za-z0-9_.+-]{0,63}")
# An indoor course: the scripted pilot's route grid (5 cm) and the guidance grid grow with the
# area, so the arena is bounded (50 m x 50 m is 1e6 route cells, seconds to plan).
MAX_ARENA_SIDE_M = 50.0
MAX_CEILING_M = 10.0
# Room above the drone's top at flight height: the takeoff's overshoot and the height hold's error.
# With less, every episode ends in a ceiling strike (code CEILING: z + radius > ceiling).
CEILING_HEADROOM_M = 0.2


class SceneError(UserError):
    """A scene name, file or field that cannot be used; the message is one line for the user."""


@dataclass(frozen=True)
class Cylinder:
    """A vertical cylinder from the floor to the ceiling."""

    x_m: float
    y_m: float
    radius_m: float


@dataclass(frozen=True)
class Scene:
    name: str
    arena_lo_m: tuple[float, float]
    arena_hi_m: tuple[float, float]
    ceiling_m: float
    cylinders: tuple[Cylinder, ...]
    start_lo_m: tuple[float, float]
    start_hi_m: tuple[float, float]
    goal_lo_m: tuple[float, float]
    goal_hi_m: tuple[float, float]
    flight_height_m: float
    description: str = ""

    def to_dict(self) -> dict:
        return {
            "name": self.name,
            "description": self.description,
            "arena_lo_m": list(self.arena_lo_m),
            "arena_hi_m": list(self.arena_hi_m),
            "ceiling_m": self.ceiling_m,
            "flight_height_m": self.flight_height_m,
            "start_lo_m": list(self.start_lo_m),
            "start_hi_m": list(self.start_hi_m),
            "goal_lo_m": list(self.goal_lo_m),
            "goal_hi_m": list(self.goal_hi_m),
            "cylinders": [{"x_m": c.x_m, "y_m": c.y_m, "radius_m": c.radius_m} for c in self.cylinders],
        }

    @classmethod
    def from_dict(cls, d, name: str | None = None) -> "Scene":
        """Validate a scene dict (as in the .json files); SceneError names the faulty field."""
        if not isinstance(d, dict):
            raise SceneError(f"scene must be a JSON object, got {type(d).__name__}; see {EXAMPLE}")
        known = {"name", "description", "arena_lo_m", "arena_hi_m", "ceiling_m", "flight_height_m",
                 "start_lo_m", "start_hi_m", "goal_lo_m", "goal_hi_m", "cylinders"}
        extra = sorted(set(d) - known)
        if extra:
            raise SceneError(f"scene has unknown field(s) {', '.join(extra)}; allowed: {', '.join(sorted(known))}")
        missing = sorted(known - {"name", "description"} - set(d))
        if missing:
            raise SceneError(f"scene lacks field(s) {', '.join(missing)}; see {EXAMPLE}")
        nm = name if name is not None else d.get("name")
        if not isinstance(nm, str) or not _NAME.fullmatch(nm) or ".." in nm:
            raise SceneError(f"scene field 'name' must be a plain name (letters, digits, _ . + -, at most 64, "
                             f"no path), got {nm!r}")
        desc = d.get("description", "")
        if not isinstance(desc, str):
            raise SceneError("scene field 'description' must be a string")
        lo = _pair(d, "arena_lo_m")
        hi = _pair(d, "arena_hi_m")
        if not (lo[0] < hi[0] and lo[1] < hi[1]):
            raise SceneError(f"scene field 'arena_hi_m' {list(hi)} must exceed 'arena_lo_m' {list(lo)} in x and y")
        if max(hi[0] - lo[0], hi[1] - lo[1]) > MAX_ARENA_SIDE_M:
            raise SceneError(f"scene arena {list(lo)}..{list(hi)} is larger than {MAX_ARENA_SIDE_M:.0f} m a side; "
                             f"an indoor course is metres across")
        ceiling = _num(d, "ceiling_m")
        if ceiling > MAX_CEILING_M:
            raise SceneError(f"scene field 'ceiling_m' ({ceiling}) is above {MAX_CEILING_M:.0f} m")
        fh = _num(d, "flight_height_m")
        if not 0.0 < fh < ceiling:
            raise SceneError(f"scene field 'flight_height_m' ({fh}) must lie between 0 and ceiling_m ({ceiling})")
        if ceiling < fh + DRONE_RADIUS_M + CEILING_HEADROOM_M:
            raise SceneError(f"scene field 'ceiling_m' ({ceiling}) leaves the drone (radius {DRONE_RADIUS_M} m) at "
                             f"flight_height_m {fh} less than {CEILING_HEADROOM_M} m of headroom: every flight would "
                             f"strike it; raise the ceiling to at least "
                             f"{fh + DRONE_RADIUS_M + CEILING_HEADROOM_M:.2f} m or lower the flight height")
        boxes = {}
        for b in ("start", "goal"):
            blo, bhi = _pair(d, f"{b}_lo_m"), _pair(d, f"{b}_hi_m")
            if not (blo[0] <= bhi[0] and blo[1] <= bhi[1]):
                raise SceneError(f"scene field '{b}_hi_m' {list(bhi)} must not be below '{b}_lo_m' {list(blo)}")
            if not (lo[0] <= blo[0] and lo[1] <= blo[1] and bhi[0] <= hi[0] and bhi[1] <= hi[1]):
                raise SceneError(f"scene {b} box {list(blo)}..{list(bhi)} ('{b}_lo_m', '{b}_hi_m') "
                                 "must lie inside the arena")
            boxes[b] = (blo, bhi)
        slo, shi = boxes["start"]
        glo, ghi = boxes["goal"]
        if slo[0] <= ghi[0] and glo[0] <= shi[0] and slo[1] <= ghi[1] and glo[1] <= shi[1]:
            raise SceneError(f"scene start box {list(slo)}..{list(shi)} overlaps the goal box "
                             f"{list(glo)}..{list(ghi)}: an episode starting there would end at once; separate them")
        if min(slo[0] - lo[0], slo[1] - lo[1], hi[0] - shi[0], hi[1] - shi[1]) < DRONE_RADIUS_M:
            raise SceneError(f"scene start box {list(slo)}..{list(shi)} lies within {DRONE_RADIUS_M} m (the drone's "
                             f"radius) of the arena wall: move it inwards")
        cyl_raw = d["cylinders"]
        if not isinstance(cyl_raw, list):
            raise SceneError("scene field 'cylinders' must be a list of {x_m, y_m, radius_m} objects")
        cyls = []
        for i, c in enumerate(cyl_raw):
            where = f"cylinders[{i}]"
            if not isinstance(c, dict) or set(c) != {"x_m", "y_m", "radius_m"}:
                raise SceneError(f"scene field '{where}' must be an object with exactly x_m, y_m, radius_m")
            cx, cy, r = (_num(c, k, f"{where}.{k}") for k in ("x_m", "y_m", "radius_m"))
            if r <= 0.0:
                raise SceneError(f"scene field '{where}.radius_m' must be > 0, got {r}")
            if not (lo[0] <= cx <= hi[0] and lo[1] <= cy <= hi[1]):
                raise SceneError(f"scene field '{where}' centre ({cx}, {cy}) lies outside the arena")
            cyls.append(Cylinder(cx, cy, r))
            # The drone starts anywhere in the start box: all of it must be clear of this cylinder.
            slo, shi = boxes["start"]
            gap = math.hypot(cx - min(max(cx, slo[0]), shi[0]), cy - min(max(cy, slo[1]), shi[1])) - r
            if gap < DRONE_RADIUS_M:
                raise SceneError(f"scene start box {list(slo)}..{list(shi)} lies within {DRONE_RADIUS_M} m (the "
                                 f"drone's radius) of '{where}' at ({cx}, {cy}): move the start or the cylinder")
        return cls(name=nm, arena_lo_m=lo, arena_hi_m=hi, ceiling_m=ceiling, cylinders=tuple(cyls),
                   start_lo_m=boxes["start"][0], start_hi_m=boxes["start"][1],
                   goal_lo_m=boxes["goal"][0], goal_hi_m=boxes["goal"][1],
                   flight_height_m=fh, description=desc)

    def geometry(self) -> dict:
        d = self.to_dict()
        del d["name"], d["description"]
        return d

    def content_hash(self) -> str:
        """sha256 hex of the canonical JSON of the geometry (name and description excluded)."""
        text = json.dumps(self.geometry(), sort_keys=True, separators=(",", ":"), allow_nan=False)
        return hashlib.sha256(text.encode("utf-8")).hexdigest()

    @property
    def start_center_m(self) -> tuple[float, float]:
        return ((self.start_lo_m[0] + self.start_hi_m[0]) / 2, (self.start_lo_m[1] + self.start_hi_m[1]) / 2)

    @property
    def goal_center_m(self) -> tuple[float, float]:
        return ((self.goal_lo_m[0] + self.goal_hi_m[0]) / 2, (self.goal_lo_m[1] + self.goal_hi_m[1]) / 2)


def _num(d: dict, key: str, label: str | None = None) -> float:
    v = d[key]
    label = label or key
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise SceneError(f"scene field '{label}' must be a finite number, got {v!r}")
    return float(v)


def _pair(d: dict, key: str) -> tuple[float, float]:
    v = d[key]
    if not isinstance(v, (list, tuple)) or len(v) != 2:
        raise SceneError(f"scene field '{key}' must be a pair [x, y] of numbers, got {v!r}")
    return (_num({key: v[0]}, key, f"{key}[0]"), _num({key: v[1]}, key, f"{key}[1]"))


def scene_names() -> list[str]:
    """The built-in scene names."""
    return list(_BUILTIN)


def load_scene(name_or_path: str) -> Scene:
    """A built-in scene by name, or a scene .json file by path."""
    if not isinstance(name_or_path, str) or not name_or_path:
        raise SceneError(f"scene must be a name or a path, got {name_or_path!r}")
    if name_or_path in _BUILTIN:
        path = SCENE_DIR / f"{name_or_path}.json"
    else:
        path = Path(name_or_path)
        if path.suffix.lower() != ".json" and not path.is_file():
            raise SceneError(f"unknown scene '{name_or_path}': use one of {', '.join(_BUILTIN)} "
                           "or a path to a scene .json")
    if not path.is_file():
        raise SceneError(f"scene file '{path}' not found: give an existing .json path or one of {', '.join(_BUILTIN)}")
    try:
        d = validate.load_json(path, f"scene file '{path}'", kind=None)
    except UserError as e:
        raise SceneError(f"{e}; fix it or copy {EXAMPLE}") from None
    name = None
    if isinstance(d, dict) and "name" not in d:
        name = path.stem
    try:
        return Scene.from_dict(d, name=name)
    except SceneError as e:
        raise SceneError(f"scene file '{path}': {e}") from None
