"""Algorithm 1 of SAFE-GIL as one per-step function, for one state or a batch.

Each step: sample dbar ~ U(0, dmax), get d*(x; dbar) from a value model (eq. 5),
apply pi*(x) + d*, and store (x, pi*(x)) with dbar, d and V(x; dbar).

The same `guided_action` serves a batched simulation study (x of shape [B, n])
and a teleop loop that calls it once per 10 ms tick with x of shape [n] and a
value model that is an onnxruntime network: the value model only needs the two
methods of `ValueModel`, on numpy or torch arrays. The noise baselines are other
`DisturbanceSource`s plugged into the same step (see noise.py), so there is one
implementation of "execute expert + disturbance, label with the expert".

Units: actions and disturbances are in the system's control units (rad/s for
the Dubins car, rad of steering for the taxi); dbar and dmax are dimensionless
fractions of the disturbance scale (the reach systems' `d_scale`), so for a
control bound of 1 rad/s and d_scale 1, dmax = 0.6 means |d| <= 0.6 rad/s.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Protocol, runtime_checkable

import numpy as np

from crazy_safegil.errors import UserError


@runtime_checkable
class ValueModel(Protocol):
    """What guidance needs from a value function V*(x; dbar): a grid
    `crazy_safegil.reach.query.ValueFunction`, or a network wrapped to match.
    x: [..., n] (state units), dbar: scalar or [...]; numpy or torch in, numpy
    or torch out (the caller converts)."""

    def value(self, x, dbar) -> Any: ...            # [...]
    def optimal_disturbance(self, x, dbar) -> Any: ...  # [..., q], |d_j| <= dbar * d_scale_j


def to_numpy(a) -> np.ndarray:
    """float64 numpy view of a numpy array, torch tensor, list or scalar."""
    if hasattr(a, "detach"):
        a = a.detach().cpu().numpy()
    return np.asarray(a, dtype=np.float64)


def _like(a: np.ndarray, ref):
    """Return `a` in the array kind of `ref` (torch in -> torch out)."""
    if hasattr(ref, "detach"):
        import torch
        return torch.as_tensor(a, dtype=ref.dtype if ref.is_floating_point() else torch.float32, device=ref.device)
    return a


@dataclass
class StepRecord:
    """What Algorithm 1 stores next to (x, pi*(x)) at one step.
    Shapes: dbar [B] (or scalar for one state), d [B, m] (or [m]), value [B] (or scalar;
    NaN when no value model was available); guided_action_one's: floats, d a list of m floats.
    d is in control units; dbar dimensionless."""
    dbar: np.ndarray
    d: np.ndarray
    value: np.ndarray


class DisturbanceSource(Protocol):
    """A rule for the disturbance added to the executed action at one step.
    `sample(x, action, rng)` gets states [B, n] and actions [B, m] as float64
    numpy arrays and returns (d [B, m], dbar [B], value [B] or None)."""

    name: str

    def sample(self, x: np.ndarray, action: np.ndarray, rng: np.random.Generator
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]: ...


DMAX_RANGE = (0.0, 1.0)


def check_dmax(dmax: float, levels=None) -> float:
    """The disturbance bound, checked where it enters (a command's --dmax, a SafeGILSource).

    dmax is the largest dbar: a fraction of the disturbance scale d_scale, in DMAX_RANGE = [0, 1].
    With `levels` (the dbar levels a value model was solved or trained for), dmax must not exceed
    the largest: a grid ValueFunction clamps a dbar outside its levels, which would silently
    weaken the guidance. UserError names what is wrong."""
    lo, hi = DMAX_RANGE
    try:
        dmax = float(dmax)
    except (TypeError, ValueError):
        raise UserError(f"dmax must be a number in [{lo:g}, {hi:g}] (a fraction of the disturbance scale), "
                        f"got {dmax!r}") from None
    if not (lo <= dmax <= hi):
        raise UserError(f"dmax {dmax:g} is outside [{lo:g}, {hi:g}]: it is a fraction of the disturbance scale; "
                        "give e.g. --dmax 0.6")
    if levels is not None and len(levels) and dmax > float(max(levels)) + 1e-9:
        raise UserError(f"dmax {dmax:g} exceeds the value model's largest dbar level "
                        f"{float(max(levels)):g}; recompute the value function with levels up to dmax")
    return dmax


class SafeGILSource:
    """The SAFE-GIL disturbance: dbar ~ U(0, dmax) per step and state, d = d*(x; dbar).

    The value model's levels must cover [0, dmax] (check_dmax, when the model exposes its levels)."""

    name = "safegil"

    def __init__(self, model: ValueModel, dmax: float, d_scale=None):
        """d_scale: per-input disturbance scale (control units per unit dbar); default the
        model's `system.d_scale` if it has one, else 1. Only used to clip d to the stated bound."""
        if not isinstance(model, ValueModel):
            raise UserError("the value model needs value(x, dbar) and optimal_disturbance(x, dbar)")
        self.model, self.dmax = model, check_dmax(dmax, getattr(model, "levels", None))
        if d_scale is None:
            d_scale = getattr(getattr(model, "system", None), "d_scale", None)
        self.d_scale = None if d_scale is None else np.atleast_1d(np.asarray(d_scale, np.float64))
        self._d_scale_list = None if self.d_scale is None else self.d_scale.tolist()

    def sample(self, x, action, rng):
        dbar = rng.uniform(0.0, self.dmax, size=x.shape[0])
        x32, dbar32 = x.astype(np.float32), dbar.astype(np.float32)
        d = to_numpy(self.model.optimal_disturbance(x32, dbar32)).reshape(x.shape[0], -1)
        # |d| <= dbar * d_scale holds for the bang-bang d*; clip anyway so a network
        # model that overshoots can never inject more than the stated bound.
        bound = dbar[:, None] if self.d_scale is None else dbar[:, None] * self.d_scale
        d = np.minimum(np.maximum(d, -bound), bound)
        v = to_numpy(self.model.value(x32, dbar32)).reshape(-1)
        return d, dbar, v

    def sample_one(self, x, action, rng):
        """sample() of one state in Python floats: (d, a list of m floats; dbar; V), the same numbers.

        The value model's `evaluate_one(x, dbar) -> (d_1..d_m, V)` (floats rounded to float32, as its
        array methods return them) is asked when it has one; any other model goes through sample()
        on [1, n] arrays. For a loop that calls it every tick: numpy's per-call cost on [1, n]
        arrays was most of Algorithm 1's time in the teleop step."""
        one = getattr(self.model, "evaluate_one", None)
        if one is None:
            d, dbar, v = self.sample(np.asarray(x, np.float64).reshape(1, -1), np.asarray(action, np.float64)
                                     .reshape(1, -1), rng)
            return d[0].tolist(), float(dbar[0]), float(v[0])
        dbar = float(rng.uniform(0.0, self.dmax))          # the one draw sample() takes for one state
        *d, v = one(x, dbar)
        scales = [1.0] if self._d_scale_list is None else self._d_scale_list
        scales = scales * len(d) if len(scales) == 1 else scales         # numpy's broadcast of [1] over m
        # sample()'s clip to the bound, np.minimum(np.maximum(d, -bound), bound).
        return [_clip_as_numpy(di, dbar * s) for di, s in zip(d, scales, strict=True)], dbar, v


def guided_action(x, expert_action, source: DisturbanceSource, rng: np.random.Generator,
                  value_model: ValueModel | None = None, value_dbar: float = 0.0):
    """One step of Algorithm 1: (applied action, StepRecord).

    x: [n] or [B, n]; expert_action: pi*(x), [m] or [B, m] (numpy or torch; the
    applied action comes back in the kind of expert_action). The label to store is
    expert_action itself; `applied = expert_action + d` is what the system executes.
    If the source has no value of its own (noise baselines), V(x; value_dbar) is
    recorded from `value_model` when one is given, else NaN.
    """
    xn, un = to_numpy(x), to_numpy(expert_action)
    single = xn.ndim == 1
    xb = xn.reshape(1, -1) if single else xn
    ub = un.reshape(xb.shape[0], -1)
    d, dbar, v = source.sample(xb, ub, rng)
    if v is None:
        if value_model is not None:
            v = to_numpy(value_model.value(xb.astype(np.float32), np.full(xb.shape[0], value_dbar, np.float32)))
        else:
            v = np.full(xb.shape[0], np.nan)
    applied = ub + d
    if single:
        rec = StepRecord(np.asarray(dbar[0]), d[0], np.asarray(v.reshape(-1)[0]))
        return _like(applied[0], expert_action), rec
    return _like(applied, expert_action), StepRecord(dbar, d, v.reshape(-1))


def guided_action_one(x, expert_action, source: DisturbanceSource, rng: np.random.Generator,
                      value_model: ValueModel | None = None, value_dbar: float = 0.0):
    """guided_action for one state in Python floats, for a loop that calls it every tick: (applied,
    a list of m floats; StepRecord with float dbar, d a list of m floats, float value), the numbers
    guided_action gives for that state, bit for bit.

    x: n floats (state units); expert_action: pi*(x), m floats. A source with `sample_one(x, action,
    rng)` (SafeGILSource, ZeroSource) is asked in floats; any other goes through guided_action on
    [n] arrays. The value V(x; value_dbar) of a source without one comes from value_model's
    `evaluate_one` when it has one."""
    sample_one = getattr(source, "sample_one", None)
    if sample_one is None:
        applied, rec = guided_action(np.asarray(x, np.float64), np.asarray(expert_action, np.float64), source, rng,
                                     value_model, value_dbar)
        return applied.tolist(), StepRecord(float(rec.dbar), rec.d.tolist(), float(rec.value))
    d, dbar, v = sample_one(x, expert_action, rng)
    if v is None:
        if value_model is None:
            v = math.nan
        elif hasattr(value_model, "evaluate_one"):
            v = value_model.evaluate_one(x, value_dbar)[-1]
        else:
            v = float(to_numpy(value_model.value(np.asarray(x, np.float64).astype(np.float32).reshape(1, -1),
                                                 np.full(1, value_dbar, np.float32))).reshape(-1)[0])
    applied = [u + di for u, di in zip(expert_action, d, strict=True)]
    return applied, StepRecord(dbar, d, v)


def _clip_as_numpy(v: float, bound: float) -> float:
    """np.minimum(np.maximum(v, -bound), bound) of floats, as numpy gives it: a NaN operand gives NaN,
    and of two equal operands the second comes back (with dbar = 0, d = -0.0 clips to +0.0; Python's
    min and max would keep the first)."""
    lo = -bound
    v = v if (v > lo or v != v) else lo
    return v if (v < bound or v != v) else bound


def safegil_action(x, expert_action, model: ValueModel, dmax: float, rng: np.random.Generator):
    """Algorithm 1's step with the SAFE-GIL source: pi*(x) + d*(x; dbar), dbar ~ U(0, dmax).
    For a loop that calls it every tick, build the SafeGILSource once and call guided_action."""
    return guided_action(x, expert_action, SafeGILSource(model, dmax), rng)
