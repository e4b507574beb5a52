"""Batched queries of a parameter-conditioned value function V(x; dbar).

Values are multilinear in x on the grid and linear in dbar between levels.
Queries never return NaN: non-periodic coordinates are clamped to the grid
(so a state outside the grid reads the edge value), periodic ones wrap, dbar
is clamped to [first level, last level], and non-finite inputs are replaced
(NaN by the grid centre / lowest level, +-inf by the bounds) before that.

The gradient is the central-difference gradient of the grid values
(one-sided at non-periodic edges), computed once per device and then
interpolated like the values; d* and the safe control use it.
"""
from __future__ import annotations

import itertools
from typing import Sequence

import torch

from crazy_safegil.errors import UserError
from crazy_safegil.reach.grid import Grid
from crazy_safegil.reach.systems import System


class ValueFunction:
    """values [K, *grid.shape] at dbar levels [K] (strictly increasing)."""

    def __init__(self, values: torch.Tensor, grid: Grid, dbar: Sequence[float] | torch.Tensor,
                 system: System, meta: dict | None = None):
        values = torch.as_tensor(values)
        exact = torch.as_tensor(dbar, dtype=torch.float64).reshape(-1).cpu()
        self.levels = tuple(float(v) for v in exact)  # float64 levels, as given (files keep these)
        levels = exact.to(device=values.device, dtype=torch.float32)
        if values.ndim != grid.ndim + 1 or tuple(values.shape[1:]) != tuple(grid.shape):
            raise UserError(f"values of shape {tuple(values.shape)} do not match [n_dbar, *{grid.shape}]")
        if values.shape[0] != levels.numel():
            raise UserError(f"{values.shape[0]} value slices but {levels.numel()} dbar levels")
        if levels.numel() > 1 and not bool((levels[1:] > levels[:-1]).all()):
            raise UserError("dbar levels must be strictly increasing")
        if grid.ndim != system.state_dim:
            raise UserError(f"the grid has {grid.ndim} axes, system {system.name!r} {system.state_dim}")
        self.values = values.to(torch.float32)
        self.grid, self.dbar, self.system = grid, levels, system
        self.meta = dict(meta or {})
        self._grads: torch.Tensor | None = None

    @property
    def device(self) -> torch.device:
        return self.values.device

    def to(self, device) -> "ValueFunction":
        return ValueFunction(self.values.to(device), self.grid, self.levels, self.system, self.meta)

    @classmethod
    def from_solution(cls, sol, system: System, meta: dict | None = None) -> "ValueFunction":
        return cls(sol.values, sol.grid, sol.dbar, system, meta)

    # ------------------------------------------------------------------ internals

    def _prep(self, x, dbar):
        x = torch.as_tensor(x, dtype=torch.float32, device=self.device)
        if x.ndim == 0 or x.shape[-1] != self.grid.ndim:
            raise UserError(f"states must have shape [..., {self.grid.ndim}], got {tuple(x.shape)}")
        batch = x.shape[:-1]
        x = x.reshape(-1, self.grid.ndim)
        lo = torch.tensor(self.grid.lo, device=self.device)
        hi = torch.tensor(self.grid.hi, device=self.device)
        per = torch.tensor(self.grid.periodic, device=self.device)
        x = torch.where(torch.isnan(x), 0.5 * (lo + hi), x)
        x = torch.where(per & torch.isinf(x), lo, x)                   # a periodic axis has no "end"
        x = torch.where(per, x, torch.maximum(torch.minimum(x, hi), lo))  # clamp (also +-inf) the others
        b = torch.as_tensor(dbar, dtype=torch.float32, device=self.device)
        if b.ndim == 0:
            b = b.expand(x.shape[0])
        else:
            try:
                b = torch.broadcast_to(b, batch).reshape(-1)
            except RuntimeError:
                raise UserError(f"dbar of shape {tuple(b.shape)} does not match states {tuple(batch)}") from None
        b = torch.nan_to_num(b, nan=float(self.dbar[0]))
        b = b.clamp(float(self.dbar[0]), float(self.dbar[-1]))
        return x, b, batch

    def _corners(self, x, b):
        """Flat indices and weights of the 2^(n+1) interpolation corners."""
        g = self.grid
        per_axis = []
        for i in range(g.ndim):
            n = g.shape[i]
            u = (x[:, i] - g.lo[i]) / g.spacing[i]
            if g.periodic[i]:
                u = torch.remainder(u, n)
                i0 = torch.floor(u).long().clamp(0, n - 1)
                w = (u - i0).clamp(0, 1)
                i1 = torch.remainder(i0 + 1, n)
            else:
                u = u.clamp(0, n - 1)
                i0 = torch.floor(u).long().clamp(0, n - 2)
                w = (u - i0).clamp(0, 1)
                i1 = i0 + 1
            per_axis.append(((i0, 1 - w), (i1, w)))
        k = self.dbar.numel()
        if k == 1:
            z = torch.zeros_like(b, dtype=torch.long)
            kb = ((z, torch.ones_like(b)), (z, torch.zeros_like(b)))
        else:
            j1 = torch.searchsorted(self.dbar, b.contiguous(), right=False).clamp(1, k - 1)
            j0 = j1 - 1
            w = ((b - self.dbar[j0]) / (self.dbar[j1] - self.dbar[j0])).clamp(0, 1)
            kb = ((j0, 1 - w), (j1, w))
        strides = [1] * (g.ndim + 1)
        dims = [k] + list(g.shape)
        for i in range(g.ndim - 1, -1, -1):
            strides[i] = strides[i + 1] * dims[i + 1]
        out = []
        for combo in itertools.product(*([kb] + per_axis)):
            idx = sum(c[0] * s for c, s in zip(combo, strides))
            wt = combo[0][1]
            for c in combo[1:]:
                wt = wt * c[1]
            out.append((idx, wt))
        return out

    def _interp(self, field: torch.Tensor, x, b) -> torch.Tensor:
        """field [C, K, *shape] -> [B, C]."""
        flat = field.reshape(field.shape[0], -1)
        acc = None
        for idx, wt in self._corners(x, b):
            term = flat[:, idx] * wt
            acc = term if acc is None else acc + term
        return acc.T

    def grid_gradient(self) -> torch.Tensor:
        """[n, K, *shape] central differences (one-sided at non-periodic edges)."""
        if self._grads is None:
            v, g = self.values, self.grid
            out = []
            for i in range(g.ndim):
                dim, dx = i + 1, g.spacing[i]
                if g.periodic[i]:
                    d = (torch.roll(v, -1, dim) - torch.roll(v, 1, dim)) / (2 * dx)
                else:
                    d = torch.gradient(v, spacing=dx, dim=dim, edge_order=1)[0]
                out.append(d)
            self._grads = torch.stack(out)
        return self._grads

    # ------------------------------------------------------------------ public queries

    def value(self, x, dbar) -> torch.Tensor:
        """V(x; dbar): x [..., n] (state units), dbar scalar or [...] -> [...]."""
        x, b, batch = self._prep(x, dbar)
        return self._interp(self.values.unsqueeze(0), x, b)[:, 0].reshape(batch)

    def gradient(self, x, dbar) -> torch.Tensor:
        """grad_x V(x; dbar): [..., n]."""
        x, b, batch = self._prep(x, dbar)
        return self._interp(self.grid_gradient(), x, b).reshape(*batch, self.grid.ndim)

    def _comps(self, x, dbar):
        xc, b, batch = self._prep(x, dbar)
        p = self._interp(self.grid_gradient(), xc, b)
        xw = self.grid.wrap(xc)
        return [xw[:, i] for i in range(xw.shape[1])], [p[:, i] for i in range(p.shape[1])], b, batch

    def optimal_disturbance(self, x, dbar) -> torch.Tensor:
        """d*(x; dbar) of eq. 5 (the system's disturbance units, e.g. rad/s): [..., q]."""
        xs, ps, b, batch = self._comps(x, dbar)
        d = self.system.optimal_disturbance(xs, ps, b)
        return torch.stack([torch.broadcast_to(di, b.shape) for di in d], -1).reshape(*batch, len(d))

    def optimal_control(self, x, dbar=None) -> torch.Tensor:
        """The safe control argmax_u min_d <grad V, f> (least-restrictive filters): [..., m].
        dbar defaults to the largest level (the most conservative value)."""
        level = self.dbar[-1] if dbar is None else dbar
        xs, ps, b, batch = self._comps(x, level)
        u = self.system.optimal_control(xs, ps, b)
        return torch.stack([torch.broadcast_to(ui, b.shape) for ui in u], -1).reshape(*batch, len(u))
