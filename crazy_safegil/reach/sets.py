"""Failure functions l(x): l <= 0 on the failure set, > 0 outside.

Shapes are small composable objects: call one on state components (a sequence
of broadcastable tensors, see systems.py) to get l; `to_dict` / `from_dict`
give a JSON form, so scenes live in data files. Primitive shapes return signed
distances (m, or the units of their axes), which keeps the value function a
distance-to-failure and composes well under min / max.

Example (a Crazyflie course on x, y, vx, vy):
    pole = lambda cx, cy: Circle((cx, cy), 0.165 + drone_radius + margin, axes=(0, 1))
    arena = Complement(Box((0.0, -1.5), (4.0, 1.5), axes=(0, 1)))   # failure: leaving it
    failure = Union(pole(1.5, 0.4), pole(2.5, -0.4), arena)
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

import torch

from crazy_safegil.errors import UserError


class Shape:
    def __call__(self, x: Sequence[torch.Tensor]) -> torch.Tensor:
        raise NotImplementedError

    def to_dict(self) -> dict:
        raise NotImplementedError

    def max_axis(self) -> int:
        return -1


def _check_lengths(kind, axes, *vectors):
    for v in vectors:
        if len(v) != len(axes):
            raise UserError(f"{kind}: {len(v)} coordinates for {len(axes)} axes {list(axes)}")


def _check_axes(x, axes):
    if max(axes) >= len(x):
        raise UserError(f"shape uses state axis {max(axes)}, but the state has {len(x)} axes")


@dataclass(frozen=True)
class Circle(Shape):
    """Disk (ball, or cylinder when other axes are free): l = |x[axes] - center| - radius."""
    center: tuple[float, ...]
    radius: float
    axes: tuple[int, ...] | None = None   # default: the first len(center) axes

    def __post_init__(self):
        if self.axes is None:
            object.__setattr__(self, "axes", tuple(range(len(self.center))))
        object.__setattr__(self, "center", tuple(float(c) for c in self.center))
        object.__setattr__(self, "axes", tuple(int(a) for a in self.axes))
        _check_lengths("circle", self.axes, self.center)

    def __call__(self, x):
        _check_axes(x, self.axes)
        sq = None
        for c, a in zip(self.center, self.axes):
            t = (x[a] - c) ** 2
            sq = t if sq is None else sq + t
        return torch.sqrt(sq) - self.radius

    def to_dict(self):
        return {"type": "circle", "center": list(self.center), "radius": self.radius, "axes": list(self.axes)}

    def max_axis(self):
        return max(self.axes)


Cylinder = Circle  # a circle over (x, y) of a state with more axes is a cylinder


@dataclass(frozen=True)
class Box(Shape):
    """Axis-aligned box [lo, hi] on `axes`: signed distance, negative inside."""
    lo: tuple[float, ...]
    hi: tuple[float, ...]
    axes: tuple[int, ...] | None = None   # default: the first len(lo) axes

    def __post_init__(self):
        if self.axes is None:
            object.__setattr__(self, "axes", tuple(range(len(self.lo))))
        object.__setattr__(self, "lo", tuple(float(c) for c in self.lo))
        object.__setattr__(self, "hi", tuple(float(c) for c in self.hi))
        object.__setattr__(self, "axes", tuple(int(a) for a in self.axes))
        _check_lengths("box", self.axes, self.lo, self.hi)
        if any(not lo <= hi for lo, hi in zip(self.lo, self.hi)):
            raise UserError(f"box: lo {list(self.lo)} must be <= hi {list(self.hi)}")

    def __call__(self, x):
        _check_axes(x, self.axes)
        outside_sq, inside = None, None
        for lo, hi, a in zip(self.lo, self.hi, self.axes):
            c, h = 0.5 * (lo + hi), 0.5 * (hi - lo)
            q = (x[a] - c).abs() - h          # > 0 outside this slab
            o = torch.clamp(q, min=0) ** 2
            outside_sq = o if outside_sq is None else outside_sq + o
            inside = q if inside is None else torch.maximum(inside, q)
        return torch.sqrt(outside_sq) + torch.clamp(inside, max=0)

    def to_dict(self):
        return {"type": "box", "lo": list(self.lo), "hi": list(self.hi), "axes": list(self.axes)}

    def max_axis(self):
        return max(self.axes)


@dataclass(frozen=True)
class HalfPlane(Shape):
    """Failure where <normal, x[axes]> <= offset: l = (<n, x> - offset) / |n|."""
    normal: tuple[float, ...]
    offset: float
    axes: tuple[int, ...] | None = None   # default: the first len(normal) axes

    def __post_init__(self):
        if self.axes is None:
            object.__setattr__(self, "axes", tuple(range(len(self.normal))))
        object.__setattr__(self, "normal", tuple(float(c) for c in self.normal))
        object.__setattr__(self, "axes", tuple(int(a) for a in self.axes))
        _check_lengths("half-plane", self.axes, self.normal)
        if not any(self.normal):
            raise UserError("half-plane normal must be non-zero")

    def __call__(self, x):
        _check_axes(x, self.axes)
        norm = math.sqrt(sum(n * n for n in self.normal))
        s = None
        for n, a in zip(self.normal, self.axes):
            t = (n / norm) * x[a]
            s = t if s is None else s + t
        return s - self.offset / norm

    def to_dict(self):
        return {"type": "half-plane", "normal": list(self.normal), "offset": self.offset, "axes": list(self.axes)}

    def max_axis(self):
        return max(self.axes)


@dataclass(frozen=True)
class Union(Shape):
    """Failure if in any part: l = min of the parts."""
    parts: tuple[Shape, ...]

    def __init__(self, *parts: Shape):
        if not parts:
            raise UserError("a union needs at least one part")
        object.__setattr__(self, "parts", tuple(parts))

    def __call__(self, x):
        out = self.parts[0](x)
        for p in self.parts[1:]:
            out = torch.minimum(out, p(x))
        return out

    def to_dict(self):
        return {"type": "union", "parts": [p.to_dict() for p in self.parts]}

    def max_axis(self):
        return max(p.max_axis() for p in self.parts)


@dataclass(frozen=True)
class Intersection(Shape):
    """Failure if in every part: l = max of the parts."""
    parts: tuple[Shape, ...]

    def __init__(self, *parts: Shape):
        if not parts:
            raise UserError("an intersection needs at least one part")
        object.__setattr__(self, "parts", tuple(parts))

    def __call__(self, x):
        out = self.parts[0](x)
        for p in self.parts[1:]:
            out = torch.maximum(out, p(x))
        return out

    def to_dict(self):
        return {"type": "intersection", "parts": [p.to_dict() for p in self.parts]}

    def max_axis(self):
        return max(p.max_axis() for p in self.parts)


@dataclass(frozen=True)
class Complement(Shape):
    """Swap inside and outside: l = -l(part). Failure outside an arena = Complement(Box(arena))."""
    part: Shape

    def __call__(self, x):
        return -self.part(x)

    def to_dict(self):
        return {"type": "complement", "part": self.part.to_dict()}

    def max_axis(self):
        return self.part.max_axis()


@dataclass(frozen=True)
class Grown(Shape):
    """The part grown by `margin` (e.g. a robot radius): l = l(part) - margin."""
    part: Shape
    margin: float

    def __call__(self, x):
        return self.part(x) - self.margin

    def to_dict(self):
        return {"type": "grown", "part": self.part.to_dict(), "margin": self.margin}

    def max_axis(self):
        return self.part.max_axis()


def from_dict(spec: dict) -> Shape:
    """Inverse of to_dict; raises UserError on a malformed spec."""
    if not isinstance(spec, dict) or "type" not in spec:
        raise UserError(f"a shape must be an object with a 'type', got {spec!r}")
    kind = spec["type"]
    try:
        axes = tuple(int(a) for a in spec["axes"]) if "axes" in spec else None
        if kind == "circle" or kind == "cylinder":
            c = tuple(float(v) for v in spec["center"])
            return Circle(c, float(spec["radius"]), axes)
        if kind == "box":
            lo = tuple(float(v) for v in spec["lo"])
            return Box(lo, tuple(float(v) for v in spec["hi"]), axes)
        if kind == "half-plane":
            n = tuple(float(v) for v in spec["normal"])
            return HalfPlane(n, float(spec["offset"]), axes)
        if kind == "union":
            return Union(*[from_dict(p) for p in spec["parts"]])
        if kind == "intersection":
            return Intersection(*[from_dict(p) for p in spec["parts"]])
        if kind == "complement":
            return Complement(from_dict(spec["part"]))
        if kind == "grown":
            return Grown(from_dict(spec["part"]), float(spec["margin"]))
    except (KeyError, TypeError, ValueError) as exc:
        raise UserError(f"bad {kind!r} shape {spec!r}: {exc!r}") from None
    raise UserError(f"unknown shape type {kind!r}; use circle, box, half-plane, union, intersection, "
                    "complement or grown")
