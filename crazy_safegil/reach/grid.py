"""Cartesian state grids.

A grid is `shape[i]` points per axis between `lo[i]` and `hi[i]` (state units,
e.g. m, rad, m/s). A periodic axis excludes its end point (hi is the same
point as lo), so its spacing is (hi - lo) / N; any other axis includes both
ends, spacing (hi - lo) / (N - 1). This is the convention of the Level Set
Toolbox and hj-reachability, so grids and files line up with theirs.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

import torch

from crazy_safegil.errors import UserError


@dataclass(frozen=True)
class Grid:
    lo: tuple[float, ...]
    hi: tuple[float, ...]
    shape: tuple[int, ...]
    periodic: tuple[bool, ...]

    def __post_init__(self) -> None:
        n = len(self.shape)
        if not (len(self.lo) == len(self.hi) == len(self.periodic) == n) or n == 0:
            raise UserError(
                f"grid has {len(self.lo)} lower bounds, {len(self.hi)} upper bounds, "
                f"{n} sizes and {len(self.periodic)} periodic flags; give one of each per state axis"
            )
        for i in range(n):
            if not (math.isfinite(self.lo[i]) and math.isfinite(self.hi[i]) and self.lo[i] < self.hi[i]):
                raise UserError(f"grid axis {i}: bounds [{self.lo[i]}, {self.hi[i]}] must be finite with lo < hi")
            if int(self.shape[i]) < 3:
                raise UserError(f"grid axis {i}: {self.shape[i]} points; use at least 3 per axis")

    @staticmethod
    def make(lo: Sequence[float], hi: Sequence[float], shape: Sequence[int],
             periodic: Sequence[bool] | None = None) -> "Grid":
        n = len(shape)
        per = tuple(bool(p) for p in periodic) if periodic is not None else (False,) * n
        return Grid(tuple(float(v) for v in lo), tuple(float(v) for v in hi),
                    tuple(int(s) for s in shape), per)

    @property
    def ndim(self) -> int:
        return len(self.shape)

    @property
    def spacing(self) -> tuple[float, ...]:
        return tuple(
            (h - l) / (n if p else n - 1)
            for l, h, n, p in zip(self.lo, self.hi, self.shape, self.periodic)
        )

    @property
    def size(self) -> int:
        return math.prod(self.shape)

    def axis(self, i: int, device=None, dtype=torch.float32) -> torch.Tensor:
        """The coordinates of axis i, shape [shape[i]]; computed in float64 then cast."""
        n = self.shape[i]
        idx = torch.arange(n, dtype=torch.float64)
        pts = self.lo[i] + idx * self.spacing[i]
        return pts.to(device=device, dtype=dtype)

    def components(self, device=None, dtype=torch.float32, batch_dims: int = 0) -> tuple[torch.Tensor, ...]:
        """The state components as broadcastable tensors: axis i has shape
        [1]*batch_dims + [1, ..., shape[i], ..., 1]. Broadcasting instead of a full
        meshgrid keeps the solver from materialising n copies of the grid."""
        out = []
        for i in range(self.ndim):
            view = [1] * (batch_dims + self.ndim)
            view[batch_dims + i] = self.shape[i]
            out.append(self.axis(i, device, dtype).reshape(view))
        return tuple(out)

    def states(self, device=None, dtype=torch.float32) -> torch.Tensor:
        """Every grid point, shape [*shape, ndim] (for plots and tests; it is n times the grid)."""
        axes = [self.axis(i, device, dtype) for i in range(self.ndim)]
        return torch.stack(torch.meshgrid(*axes, indexing="ij"), dim=-1)

    def wrap(self, x: torch.Tensor) -> torch.Tensor:
        """Map periodic coordinates (last dim = axes) into [lo, hi); others untouched."""
        if not any(self.periodic):
            return x
        cols = []
        for i in range(self.ndim):
            c = x[..., i]
            if self.periodic[i]:
                period = self.hi[i] - self.lo[i]
                c = torch.remainder(c - self.lo[i], period) + self.lo[i]
            cols.append(c)
        return torch.stack(cols, dim=-1)

    def to_dict(self) -> dict:
        return {"lo": list(self.lo), "hi": list(self.hi), "shape": list(self.shape),
                "periodic": list(self.periodic)}


MAX_POINTS_PER_AXIS = 100_000     # the solver's MAX_CELLS bounds the product; this, each size


def parse_grid_spec(spec: str, ndim: int) -> tuple[int, ...]:
    """'101' -> 101 on every axis; '41,41,31' -> one size per axis."""
    try:
        sizes = [int(s) for s in str(spec).split(",") if s.strip() != ""]
    except ValueError:
        raise UserError(f"bad --grid {spec!r}: give N or N,N,... (integers), e.g. --grid 101 or --grid 61,61,41") \
            from None
    if len(sizes) == 1:
        sizes = sizes * ndim
    if len(sizes) != ndim:
        raise UserError(f"bad --grid {spec!r}: the system has {ndim} state axes, got {len(sizes)} sizes")
    if any(s < 3 for s in sizes):
        raise UserError(f"bad --grid {spec!r}: use at least 3 points per axis")
    if any(s > MAX_POINTS_PER_AXIS for s in sizes):
        raise UserError(f"bad --grid {spec!r}: at most {MAX_POINTS_PER_AXIS} points per axis")
    return tuple(sizes)
