"""Grid solver of the avoid HJI variational inequality (the paper's eq. 2),
run backward in time until it converges.

With tau = T - t (time to go, s), the value obeys
    dV/dtau = H(x, grad V)  where V < l,    V = min(V, l)  (the VI's obstacle),
    H = max_u min_d <grad V, f(x, u, d)>.
Discretised with the standard Level-Set-Toolbox / hj-reachability numerics:
upwind derivatives (first order, ENO2 or WENO5) on each axis, a Lax-Friedrichs
numerical Hamiltonian H((p- + p+)/2) + sum_i alpha_i (p+_i - p-_i) / 2, and
TVD Runge-Kutta (1-3 stages) with CFL-limited steps.

dbar levels are a leading batch dimension: dbar has zero dynamics, so each
slice evolves on its own. Each slice gets its own CFL step (its Lax-Friedrichs
coefficients depend on dbar), its own clock and its own convergence test, and
is frozen (step 0) once converged: a batched step costs the same either way,
and frozen slices stop drifting.

The hot path is torch ops only (no numpy, no host syncs between convergence
checks), so the same code runs on CPU or CUDA; `compile=True` fuses a whole RK
stage with torch.compile. On CPU, for Hamiltonians that split per axis (every
built-in system), the stage runs as one C loop instead (fused.py, stencil.c):
the same arithmetic, without torch.compile's seconds of first compile.
"""
from __future__ import annotations

import math
import os
import time
from dataclasses import dataclass, field
from typing import Callable, Sequence

import torch

from crazy_safegil import validate
from crazy_safegil.errors import UserError
from crazy_safegil.reach import fused
from crazy_safegil.reach.grid import Grid
from crazy_safegil.reach.options import BOUNDARIES, DISSIPATIONS, INTEGRATORS, SCHEMES
from crazy_safegil.reach.systems import System


@dataclass(frozen=True)
class SolverSettings:
    # upwind derivative: first | eno2 | weno3 | weno5 (weno3: converges where eno2 can cycle)
    scheme: str = "weno3"
    integrator: str = "rk2"          # TVD Runge-Kutta: rk1 | rk2 | rk3
    dissipation: str = "global"      # Lax-Friedrichs coefficient (max over the grid, or per point), or "godunov"
    boundary: str = "extrapolate"    # non-periodic edges: linear extrapolation (or away from zero, as hj)
    cfl: float = 0.75
    tolerance: float = 1e-3          # converged when max |dV| over `window` (s) is below this
    window: float = 0.5              # s
    max_horizon: float = 60.0        # s; give up (converged=False) past this
    horizon: float | None = None     # s; if set: solve exactly to this horizon, no convergence stop
    compile: bool = False            # torch.compile the RK stage (fast, cold compile ~ tens of s)
    fused: bool = True               # CPU, separable H: the fused C stage (fused.py; compile is then moot)
    threads: int | None = None       # CPU threads while solving; None: 1 below SMALL_CELLS cells, else torch's
    # Once a level has settled (its change over a window below SETTLE x tolerance), keep its running
    # minimum over the horizon (helperOC's "minVOverTime"). An avoid value with a fixed failure set can
    # only fall as the horizon grows, so this changes nothing exact; it ends the limit cycle of a few
    # millimetres that WENO's stencil switching sustains at a few kink cells, which otherwise never
    # meets a millimetre tolerance (w23 at dbar 0.4-0.5: 18 of 230k cells). Not from the start: the
    # early transient dips below the final value by centimetres and would be locked in.
    monotone: bool = False
    dtype: str = "float32"

    def check(self) -> None:
        if self.scheme not in SCHEMES:
            raise UserError(f"unknown scheme {self.scheme!r}; choose one of {', '.join(SCHEMES)}")
        if self.integrator not in INTEGRATORS:
            raise UserError(f"unknown integrator {self.integrator!r}; choose one of {', '.join(INTEGRATORS)}")
        if self.dissipation not in DISSIPATIONS:
            raise UserError(f"unknown dissipation {self.dissipation!r}; choose one of {', '.join(DISSIPATIONS)}")
        if self.boundary not in BOUNDARIES:
            raise UserError(f"unknown boundary {self.boundary!r}; choose one of {', '.join(BOUNDARIES)}")
        if self.threads is not None and self.threads < 1:
            raise UserError(f"threads must be >= 1, got {self.threads}")
        if not (0 < self.cfl <= 1):
            raise UserError(f"cfl must be in (0, 1], got {self.cfl}")
        validate.number(self.tolerance, "--tol", 0.0, lo_open=True)
        validate.number(self.window, "--window", 0.0, 1e4, lo_open=True, unit="s")
        validate.number(self.max_horizon, "--max-horizon", 0.0, 1e5, lo_open=True, unit="s")
        if self.horizon is not None:
            validate.number(self.horizon, "--horizon", 0.0, 1e5, lo_open=True, unit="s")
        if self.dtype not in ("float32", "float64"):
            raise UserError(f"dtype must be float32 or float64, got {self.dtype!r}")


# SolverSettings.monotone: a level's running minimum is kept from the window its change falls below
# this many tolerances on.
SETTLE = 3.0

# Below this many cells (levels x grid points) one CPU thread is faster: each
# parallel op ends in a barrier, and on a busy machine a descheduled worker makes
# every op wait for a whole scheduler slice (measured: ~11 ms per op).
SMALL_CELLS = 300_000
# Levels x grid points a solve may hold: a few arrays of this many floats (1 GB each at float32).
MAX_CELLS = 250_000_000
# Time steps a solve may need to reach its horizon (--horizon, else --max-horizon), judged from the
# CFL step before the first one: the defaults need hundreds to a few thousand; a tiny --cfl or a
# huge horizon would run for hours or days without a word.
MAX_STEPS = 1_000_000


@dataclass
class Solution:
    values: torch.Tensor            # [K, *grid.shape]
    dbar: torch.Tensor              # [K] float64, the levels as given
    grid: Grid
    horizons: list[float]           # s, per dbar level (time to go reached)
    converged: list[bool]           # per level
    max_changes: list[float]        # per level: max |dV| over the last full window
    steps: int
    wall_time: float                # s, including any compilation
    first_step_time: float          # s, the first RK step (shows compilation cost)
    settings: SolverSettings = field(default_factory=SolverSettings)
    kernel: str = "torch"           # the stage that ran: fused | torch | torch.compile

    @property
    def horizon(self) -> float:
        return max(self.horizons)

    @property
    def all_converged(self) -> bool:
        return all(self.converged)

    @property
    def max_change(self) -> float:
        return max(self.max_changes)


# ----------------------------------------------------------------------------- spatial derivatives


def _pad(v: torch.Tensor, dim: int, w: int, periodic: bool, boundary: str) -> torch.Tensor:
    n = v.shape[dim]
    if periodic:
        return torch.cat([v.narrow(dim, n - w, w), v, v.narrow(dim, 0, w)], dim)
    first, second = v.narrow(dim, 0, 1), v.narrow(dim, 1, 1)
    last, prev = v.narrow(dim, n - 1, 1), v.narrow(dim, n - 2, 1)
    if boundary == "extrapolate":
        ls, rs = first - second, last - prev          # slope continued outward
    elif boundary == "constant":
        # Zero outward slope: with Godunov's flux, nothing flows in from beyond the edge and the
        # optimal flow there can only point inward (a state constraint, not a failure).
        ls, rs = torch.zeros_like(first), torch.zeros_like(last)
    else:  # away from zero, as hj-reachability's default: edge values keep their sign
        ls, rs = torch.sign(first) * (first - second).abs(), torch.sign(last) * (last - prev).abs()
    left = [first + k * ls for k in range(w, 0, -1)]
    right = [last + k * rs for k in range(1, w + 1)]
    return torch.cat(left + [v] + right, dim)


def _choose_smaller(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    return torch.where(a.abs() <= b.abs(), a, b)


def upwind(v: torch.Tensor, dim: int, dx: float, periodic: bool, scheme: str, boundary: str):
    """Left and right one-sided derivatives of v along `dim`, same shape as v."""
    n = v.shape[dim]
    if scheme == "first":
        p = _pad(v, dim, 1, periodic, boundary)
        d = (p.narrow(dim, 1, n + 1) - p.narrow(dim, 0, n + 1)) * (1.0 / dx)
        return d.narrow(dim, 0, n), d.narrow(dim, 1, n)
    if scheme == "eno2":
        p = _pad(v, dim, 2, periodic, boundary)
        d = (p.narrow(dim, 1, n + 3) - p.narrow(dim, 0, n + 3)) * (1.0 / dx)  # d[k] = D+ at padded k
        e = d.narrow(dim, 1, n + 2) - d.narrow(dim, 0, n + 2)          # dx * second difference
        left = d.narrow(dim, 1, n) + 0.5 * _choose_smaller(e.narrow(dim, 0, n), e.narrow(dim, 1, n))
        right = d.narrow(dim, 2, n) - 0.5 * _choose_smaller(e.narrow(dim, 1, n), e.narrow(dim, 2, n))
        return left, right
    if scheme == "weno3":
        # ENO2's two stencils blended with smooth weights (Jiang & Peng 2000, third
        # order): ENO2's hard stencil switch can flip back and forth between steps and
        # keep max |dV| from ever settling; smooth weights let the solve converge.
        p = _pad(v, dim, 2, periodic, boundary)
        d = (p.narrow(dim, 1, n + 3) - p.narrow(dim, 0, n + 3)) * (1.0 / dx)
        s = [d.narrow(dim, k, n) for k in range(4)]   # D+ at i-2, i-1, i, i+1
        left = _weno3(s[0], s[1], s[2])
        right = _weno3(s[3], s[2], s[1])
        return left, right
    # WENO5 (Jiang & Peng; Osher & Fedkiw eq. 3.28-3.39)
    p = _pad(v, dim, 3, periodic, boundary)
    d = (p.narrow(dim, 1, n + 5) - p.narrow(dim, 0, n + 5)) * (1.0 / dx)
    s = [d.narrow(dim, k, n) for k in range(6)]
    left = _weno5(s[0], s[1], s[2], s[3], s[4])
    right = _weno5(s[5], s[4], s[3], s[2], s[1])
    return left, right


def _weno3(a, b, c):
    """Upwind-biased derivative from three consecutive first differences a, b, c
    (a farthest upwind): (b + c)/2 - w (a - 2b + c)/2 with w in [0, 1]; w = 1 is
    ENO2's upwind stencil, w = 0 its central one, w = 1/3 third order."""
    eps = 1e-6
    num, den = eps + (b - a) ** 2, eps + (c - b) ** 2
    den2 = den * den
    w = den2 / (den2 + 2.0 * num * num)   # = 1 / (1 + 2 r^2), r = num / den, with one division
    return 0.5 * (b + c) - 0.5 * w * (a - 2.0 * b + c)


def _weno5(v1, v2, v3, v4, v5):
    p1 = v1 / 3 - 7 * v2 / 6 + 11 * v3 / 6
    p2 = -v2 / 6 + 5 * v3 / 6 + v4 / 3
    p3 = v3 / 3 + 5 * v4 / 6 - v5 / 6
    s1 = 13 / 12 * (v1 - 2 * v2 + v3) ** 2 + 0.25 * (v1 - 4 * v2 + 3 * v3) ** 2
    s2 = 13 / 12 * (v2 - 2 * v3 + v4) ** 2 + 0.25 * (v2 - v4) ** 2
    s3 = 13 / 12 * (v3 - 2 * v4 + v5) ** 2 + 0.25 * (3 * v3 - 4 * v4 + v5) ** 2
    eps = 1e-6
    a1, a2, a3 = 0.1 / (s1 + eps) ** 2, 0.6 / (s2 + eps) ** 2, 0.3 / (s3 + eps) ** 2
    return (a1 * p1 + a2 * p2 + a3 * p3) / (a1 + a2 + a3)


# ----------------------------------------------------------------------------- one RK stage


def godunov_term(a, c, left: torch.Tensor, right: torch.Tensor) -> torch.Tensor:
    """Godunov's flux of one axis term h(p) = a p + c |p| of dV/dtau = H, from the one-sided
    derivatives: the max of h over [left, right] when left <= right, else the min over
    [right, left]. h is linear on each side of 0, so the extremes are at the ends or at 0.

    Unlike Lax-Friedrichs it adds no dissipation: at a smooth maximum of V along a velocity
    axis (hovering in the open), the flux is 0 and V stays at l, where LF's alpha (p+ - p-)/2
    erodes it a little every step (on a 0.25 m/s velocity grid, ~0.2 m per second of horizon)."""
    hl, hr = a * left + c * left.abs(), a * right + c * right.abs()
    straddles = (left * right) <= 0
    high = torch.maximum(hl, hr)
    low = torch.minimum(hl, hr)
    high = torch.where(straddles, high.clamp_min(0.0), high)
    low = torch.where(straddles, low.clamp_max(0.0), low)
    return torch.where(left <= right, high, low)


def _make_stage(system: System, grid: Grid, settings: SolverSettings) -> Callable:
    spacing, periodic = grid.spacing, grid.periodic
    scheme, boundary = settings.scheme, settings.boundary
    godunov = settings.dissipation == "godunov"

    def rate(v, xs, dbar, alphas):
        """dV/dtau from the numerical Hamiltonian; v is [K, *shape]. With Godunov, `alphas`
        holds the per-axis (a, c) of the separable Hamiltonian instead of LF coefficients."""
        if godunov:
            total = None
            for i in range(grid.ndim):
                left, right = upwind(v, i + 1, spacing[i], periodic[i], scheme, boundary)
                term = godunov_term(alphas[i][0], alphas[i][1], left, right)
                total = term if total is None else total + term
            return total
        mids, diss = [], None
        for i in range(grid.ndim):
            left, right = upwind(v, i + 1, spacing[i], periodic[i], scheme, boundary)
            mids.append(0.5 * (left + right))
            term = alphas[i] * (0.5 * (right - left))
            diss = term if diss is None else diss + term
        return system.hamiltonian(xs, mids, dbar) + diss

    def stage(v0, vs, a, b, dt, target, xs, dbar, alphas):
        # TVD RK stage a*v0 + b*(vs + dt L(vs)), projected on V <= l (the VI's obstacle)
        return torch.minimum(a * v0 + b * (vs + dt * rate(vs, xs, dbar, alphas)), target)

    return stage


def _compile(fn: Callable) -> Callable:
    # Kernels are cached on disk between runs; default to a folder of ours so the
    # cache survives /tmp cleaning and is shared by every command of this project.
    os.environ.setdefault("TORCHINDUCTOR_CACHE_DIR",
                          os.path.join(os.path.expanduser("~"), ".cache", "crazy_safegil", "inductor"))
    return torch.compile(fn, dynamic=False, fullgraph=True)


# ----------------------------------------------------------------------------- the solve


def solve(system: System, grid: Grid, failure: Callable | torch.Tensor, dbar: Sequence[float] | torch.Tensor,
          settings: SolverSettings = SolverSettings(), device: str | torch.device = "cpu",
          progress: Callable[[str], None] | None = None) -> Solution:
    """Converged avoid value V*(x; dbar) for every dbar level.

    failure: l(x) as a callable over state components (see sets.py) or a tensor of
    grid shape; l <= 0 is the failure set. dbar: the levels (dimensionless, times
    each input's disturbance scale). Returns values [K, *grid.shape]."""
    settings.check()
    cells = grid.size * max(1, torch.as_tensor(dbar).numel())
    if cells > MAX_CELLS:
        raise UserError(f"{max(1, torch.as_tensor(dbar).numel())} dbar level(s) x grid "
                        f"{'x'.join(map(str, grid.shape))} is {cells:.3g} cells, more than the {MAX_CELLS:.1e} "
                        f"the solver holds in memory; use a coarser grid")
    threads = settings.threads or (1 if cells < SMALL_CELLS else None)
    if threads is None or torch.device(device).type != "cpu":
        return _solve(system, grid, failure, dbar, settings, device, progress)
    before = torch.get_num_threads()
    torch.set_num_threads(threads)
    try:
        return _solve(system, grid, failure, dbar, settings, device, progress)
    finally:
        torch.set_num_threads(before)


def _solve(system, grid, failure, dbar, settings, device, progress) -> Solution:
    if grid.ndim != system.state_dim:
        raise UserError(f"system {system.name!r} has {system.state_dim} state axes, the grid {grid.ndim}")
    dtype = getattr(torch, settings.dtype)
    device = torch.device(device)
    levels = torch.as_tensor(dbar, dtype=torch.float64).reshape(-1)
    if levels.numel() == 0 or not torch.isfinite(levels).all() or (levels < 0).any():
        raise UserError("dbar levels must be finite, >= 0, at least one")
    system.check_dbar(float(levels.max()))
    k = levels.numel()
    ones = [1] * grid.ndim

    xs = grid.components(device, dtype, batch_dims=1)
    db = levels.to(device=device, dtype=dtype).reshape([k] + ones)
    if callable(failure) and not isinstance(failure, torch.Tensor):
        target = failure(xs)
    else:
        target = torch.as_tensor(failure)
    target = torch.broadcast_to(target.to(device=device, dtype=dtype).reshape([1] + list(target.shape[-grid.ndim:])),
                                [1] + list(grid.shape)).contiguous()
    if not torch.isfinite(target).all():
        raise UserError("the failure function has non-finite values on the grid")

    # Lax-Friedrichs coefficients: a bound of |dH/dp_i| per axis, state-only, so
    # the CFL step is fixed per slice for the whole solve.
    alphas = []
    for a in system.dissipation(xs, db):
        a = torch.broadcast_to(torch.as_tensor(a, dtype=dtype, device=device), [k] + list(grid.shape))
        if settings.dissipation == "global":
            a = a.amax(dim=tuple(range(1, grid.ndim + 1)), keepdim=True)
        alphas.append(a.contiguous())
    rate_bound = sum(a.amax(dim=tuple(range(1, grid.ndim + 1))).double().cpu() / dx
                     for a, dx in zip(alphas, grid.spacing))
    dt_cfl = torch.where(rate_bound > 0, settings.cfl / rate_bound.clamp_min(1e-300),
                         torch.full_like(rate_bound, settings.window)).tolist()  # no motion: any step is stable
    dt_cfl = [min(d, settings.window) for d in dt_cfl]
    end = settings.horizon if settings.horizon is not None else settings.max_horizon
    need = math.ceil(end / min(dt_cfl))
    if need > MAX_STEPS:
        raise UserError(f"this solve could need {need:.3g} time steps to reach {end:g} s at cfl {settings.cfl:g} "
                        f"(step {min(dt_cfl):.3g} s), over the {MAX_STEPS:.0e} allowed; raise --cfl (default 0.75) "
                        "or lower --max-horizon / --horizon")

    fixed = system.precomputed(xs, db)
    split = None
    if settings.dissipation == "godunov":
        split = fixed.separable_hamiltonian(xs, db)
        if split is None:
            raise UserError(f"system {system.name!r} has no separable Hamiltonian: use a Lax-Friedrichs "
                            "dissipation (global or local) instead of godunov")
        alphas = [tuple(torch.as_tensor(t, dtype=dtype, device=device) for t in ac) for ac in split]
    stage = fused.make_stage(fixed, grid, settings, xs, db, alphas, godunov_terms=split) if settings.fused else None
    kernel = "fused"
    if stage is None:
        stage = _make_stage(fixed, grid, settings)
        kernel = "torch"
        if settings.compile:
            stage, kernel = _compile(stage), "torch.compile"
    coeffs = [(torch.tensor(a, dtype=dtype, device=device), torch.tensor(b, dtype=dtype, device=device))
              for a, b in INTEGRATORS[settings.integrator]]

    v = target.expand([k] + list(grid.shape)).clone()
    tau = [0.0] * k
    snap, snap_tau = v.clone(), [0.0] * k
    settled_levels, settled = [False] * k, None
    converged = [False] * k
    changes = [math.inf] * k
    fixed = settings.horizon
    end = fixed if fixed is not None else settings.max_horizon
    steps, first_step = 0, 0.0
    t0 = time.perf_counter()

    # Check convergence about once per window of the fastest slice: a host sync
    # every step would stall a GPU, and a check costs a pass over the array.
    check_every = max(1, math.ceil(settings.window / max(dt_cfl) - 1e-9))
    while True:
        active = [not converged[j] and tau[j] < end - 1e-12 for j in range(k)]
        if not any(active):
            break
        dts = [min(dt_cfl[j], end - tau[j]) if active[j] else 0.0 for j in range(k)]
        dt = torch.tensor(dts, dtype=dtype, device=device).reshape([k] + ones)
        vs = v
        for n_stage, (a, b) in enumerate(coeffs):
            # The first stage ignores v0 (a = 0); pass another buffer so v0 and vs never
            # alias: torch.compile specialises on aliasing and would compile twice.
            vs = stage(snap if n_stage == 0 else v, vs, a, b, dt, target, xs, db, alphas)
        if settled is not None:
            # Every stage returns a new tensor: v is still the step's start.
            vs = torch.where(settled, torch.minimum(vs, v), vs)
        v = vs
        for j in range(k):
            tau[j] += dts[j]
        steps += 1
        if steps == 1:
            if device.type == "cuda":
                torch.cuda.synchronize(device)
            first_step = time.perf_counter() - t0
        if fixed is not None or steps % check_every:
            continue
        due = [j for j in range(k) if active[j] and tau[j] - snap_tau[j] >= settings.window - 1e-9]
        if not due:
            continue
        idx = torch.tensor(due, device=device)
        diff = (v.index_select(0, idx) - snap.index_select(0, idx)).abs().flatten(1).amax(1).double().cpu().tolist()
        for j, c in zip(due, diff):
            changes[j] = c
            if c < settings.tolerance:
                converged[j] = True
            if settings.monotone and c < SETTLE * settings.tolerance:
                settled_levels[j] = True
            snap_tau[j] = tau[j]
        if settings.monotone and any(settled_levels):
            settled = torch.tensor(settled_levels, device=device).reshape([k] + ones)
        snap.index_copy_(0, idx, v.index_select(0, idx))
        if progress is not None:
            progress(f"tau={max(tau):.2f}s steps={steps} max|dV|={max(changes):.2e} "
                     f"converged {sum(converged)}/{k}")

    if device.type == "cuda":
        torch.cuda.synchronize(device)
    wall = time.perf_counter() - t0
    if fixed is not None:
        converged = [False] * k
    return Solution(values=v, dbar=levels, grid=grid, horizons=tau,
                    converged=converged, max_changes=changes, steps=steps, wall_time=wall,
                    first_step_time=first_step, settings=settings, kernel=kernel)
