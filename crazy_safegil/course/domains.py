"""Reachability domains of the studies' systems: a state box (grid bounds, periodic axes) and a
failure set, with optional goal and start sets. (The Crazyflie's obstacle courses are
`scene.Scene`; the guidance problem turns one into a failure set, guidance/problem.py.)

Built in: `dubins/circle` (one obstacle of radius 1 m at the origin in
[-5, 5]^2 x [-pi, pi), for cross-checks and benchmarks), `dubins/paper` (a
navigation course kept in crazy_safegil/course/dubins_paper.json), `taxi/runway`
(failure |px| >= 10 m) and `double-integrator/wall` (failure x <= 0). Any
other domain can be a JSON file of the same form as dubins_paper.json, given
by path (`--scene course.json`).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path

from crazy_safegil import validate
from crazy_safegil.errors import UserError
from crazy_safegil.reach import sets
from crazy_safegil.reach.grid import Grid


@dataclass(frozen=True)
class Domain:
    name: str
    system: str
    lo: tuple[float, ...]
    hi: tuple[float, ...]
    periodic: tuple[bool, ...]
    failure: sets.Shape
    default_grid: tuple[int, ...]
    goal: sets.Shape | None = None
    start: sets.Shape | None = None
    description: str = ""
    extra: dict = field(default_factory=dict)

    def grid(self, shape=None) -> Grid:
        return Grid.make(self.lo, self.hi, shape or self.default_grid, self.periodic)

    def to_dict(self) -> dict:
        d = {"name": self.name, "system": self.system, "description": self.description,
             "lo": list(self.lo), "hi": list(self.hi), "periodic": list(self.periodic),
             "default_grid": list(self.default_grid), "failure": self.failure.to_dict()}
        if self.goal is not None:
            d["goal"] = self.goal.to_dict()
        if self.start is not None:
            d["start"] = self.start.to_dict()
        return d


def domain_from_dict(d: dict, where: str = "scene") -> Domain:
    try:
        n = len(d["lo"])
        scene = Domain(
            name=str(d.get("name", where)), system=str(d["system"]),
            lo=tuple(float(v) for v in d["lo"]), hi=tuple(float(v) for v in d["hi"]),
            periodic=tuple(bool(v) for v in d.get("periodic", [False] * n)),
            failure=sets.from_dict(d["failure"]),
            default_grid=tuple(int(v) for v in d.get("default_grid", [51] * n)),
            goal=sets.from_dict(d["goal"]) if d.get("goal") else None,
            start=sets.from_dict(d["start"]) if d.get("start") else None,
            description=str(d.get("description", "")),
            extra={k: v for k, v in d.items() if k not in {
                "name", "system", "lo", "hi", "periodic", "failure", "default_grid", "goal", "start", "description"}},
        )
    except (KeyError, TypeError, ValueError) as exc:
        raise UserError(f"{where}: bad scene ({exc!r}); it needs system, lo, hi, failure "
                        "(and optionally periodic, default_grid, goal)") from None
    if not (len(scene.hi) == len(scene.periodic) == len(scene.default_grid) == len(scene.lo)):
        raise UserError(f"{where}: lo, hi, periodic and default_grid must have one entry per state axis")
    if scene.failure.max_axis() >= len(scene.lo):
        raise UserError(f"{where}: the failure set uses axis {scene.failure.max_axis()}, "
                        f"but the scene has {len(scene.lo)} axes")
    return scene


def _load_json(text: str, where: str) -> Domain:
    return domain_from_dict(validate.parse_json(text, where, kind=None), where)


def _builtin() -> dict[tuple[str, str], Domain]:
    pi = math.pi
    return {
        ("dubins", "circle"): Domain(
            "circle", "dubins", (-5.0, -5.0, -pi), (5.0, 5.0, pi), (False, False, True),
            sets.Circle((0.0, 0.0), 1.0, (0, 1)), (101, 101, 101),
            description="one obstacle of radius 1 m at the origin"),
        ("taxi", "runway"): Domain(
            "runway", "taxi", (-15.0, 0.0, -pi), (15.0, 200.0, pi), (False, False, True),
            sets.Complement(sets.Box((-10.0,), (10.0,), (0,))), (121, 5, 101),
            description="leaving the runway: |px| >= 10 m (the value does not depend on py)"),
        ("double-integrator", "wall"): Domain(
            "wall", "double-integrator", (-1.0, -2.0), (4.0, 2.0), (False, False),
            sets.HalfPlane((1.0,), 0.0, (0,)), (101, 81),
            description="failure x <= 0"),
    }


def builtin_names(system: str | None = None) -> list[str]:
    names = [f"{s}/{n}" for s, n in _builtin()] + ["dubins/paper"]
    return [n for n in names if system is None or n.startswith(system + "/")]


def get_domain(system: str, name: str) -> Domain:
    """A built-in scene of `system`, or a scene JSON file given by path."""
    if name.endswith(".json") or "/" in name or Path(name).is_file():
        path = Path(name)
        if not path.is_file():
            raise UserError(f"scene file {name!r} not found; give a built-in scene "
                            f"({', '.join(builtin_names(system)) or 'none for ' + system}) or a JSON file")
        scene = domain_from_dict(validate.load_json(path, str(path), kind=None), str(path))
    elif (system, name) == ("dubins", "paper"):
        text = resources.files("crazy_safegil").joinpath("course/dubins_paper.json").read_text()
        scene = _load_json(text, "dubins_paper.json")
    elif (system, name) in _builtin():
        scene = _builtin()[(system, name)]
    else:
        known = builtin_names(system)
        raise UserError(f"unknown scene {name!r} for system {system!r}; built in: "
                        f"{', '.join(known) if known else 'none'}; or give a scene JSON file")
    if scene.system != system:
        raise UserError(f"scene {name!r} is for system {scene.system!r}, not {system!r}")
    return scene
