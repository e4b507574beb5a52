"""DeepReach-style neural solver of the avoid HJI-VI, parameter-conditioned on dbar.

The path past grids: the value is a network over (tau, x, dbar), trained on
sampled points, so its cost grows with the network, not exponentially with the
state dimension.

Conventions (as solver.py; tau = time to go, s):
    V(x, 0; dbar) = l(x),   max(dV/dtau - H(x, grad_x V; dbar), V - l(x)) = 0,
    H = max_u min_d <grad_x V, f(x, u, d)>   (System.hamiltonian),
so V <= 0 is the backward reachable tube of the failure set {l <= 0} over the
horizon tau. (With t = -tau this is DeepReach's min(dV/dt + H, l - V) = 0.)

Model. Inputs normalised to [-1, 1]: tau over [0, T], x over the state box,
dbar over [0, dbar_max]. An MLP (sine with SIREN init, or tanh) gives N; then
    "exact":    V = l(x) + (tau / T) * value_scale * N   (V = l at tau = 0 by construction)
    "boundary": V = l(x) + value_scale * N, with a boundary loss |V(0, x) - l(x)|.
l is any failure function over state components (reach.sets); its gradient is
taken by central differences in float64 (signed distances of unions and boxes
have kinks and sqrt(0) points where autograd gives NaN), and
grad_x V = grad l + (tau / T) value_scale grad_x N with grad_x N by autograd.

Loss (per batch): mean |max(dV/dtau - H, V - l)| over points with tau ~ U(0,
T_k), plus, for "boundary", w_b * mean |V(0, x) - l(x)|. Time curriculum: T_k =
T * min(1, k / K_c) with K_c = curriculum_fraction x iterations, i.e. the
horizon widens from 0 to T over the first part of training (DeepReach's
t ~ U(0, T k / K)); a share of each batch (tau0_fraction) is kept at tau = 0.
dbar ~ U(0, dbar_max) per point. States ~ U(box).

Checkpoints are torch.save of a dict of tensors, numbers, strings and lists
(state dict + config + box + failure spec + system name/params): no pickled
objects, loaded with torch.load(..., weights_only=True).
"""
from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Callable, Sequence

import numpy as np
import torch
from torch import nn

from crazy_safegil.errors import UserError
from crazy_safegil.reach import sets
from crazy_safegil.reach.systems import SYSTEMS, System

FORMAT = "crazy_safegil.reach.neural/1"


@dataclass(frozen=True)
class NeuralConfig:
    horizon: float = 1.0              # T, s (time to go at which the value is read)
    dbar_max: float = 0.5
    hidden: tuple[int, ...] = (64, 64, 64)
    activation: str = "tanh"          # tanh | sine (SIREN init)
    omega0: float = 3.0               # SIREN first-layer frequency (the SIREN paper's 30 is too
                                      # high-frequency for a few thousand CPU iterations; see docs)
    parameterisation: str = "exact"   # exact | boundary
    value_scale: float = 1.0          # units of V per unit of network output (m)
    iterations: int = 3000
    batch: int = 2048
    lr: float = 1e-3
    lr_final_fraction: float = 0.1    # cosine decay to lr * this
    curriculum_fraction: float = 0.6  # K_c / iterations
    tau0_fraction: float = 0.1        # share of each batch at tau = 0
    boundary_weight: float = 1.0      # "boundary" parameterisation only
    fd_step: float = 1e-5             # central-difference step of grad l (state units)
    seed: int = 0

    def check(self) -> None:
        if self.activation not in ("sine", "tanh"):
            raise UserError(f"activation must be sine or tanh, got {self.activation!r}")
        if self.parameterisation not in ("exact", "boundary"):
            raise UserError(f"parameterisation must be exact or boundary, got {self.parameterisation!r}")
        if not (self.horizon > 0 and self.dbar_max >= 0 and self.value_scale > 0):
            raise UserError("horizon and value_scale must be > 0, dbar_max >= 0")
        if self.iterations < 1 or self.batch < 1 or not self.hidden:
            raise UserError("iterations, batch and hidden must be non-empty / positive")
        if not (0 <= self.tau0_fraction < 1 and 0 < self.curriculum_fraction <= 1):
            raise UserError("tau0_fraction in [0, 1), curriculum_fraction in (0, 1]")

    def to_dict(self) -> dict:
        d = asdict(self)
        d["hidden"] = list(self.hidden)
        return d

    @classmethod
    def from_dict(cls, d: dict) -> "NeuralConfig":
        d = dict(d)
        d["hidden"] = tuple(int(h) for h in d["hidden"])
        return cls(**d)


class Sine(nn.Module):
    def forward(self, x):
        return torch.sin(x)


class MLP(nn.Module):
    """in -> hidden... -> 1; SIREN init (Sitzmann et al. 2020) for sine: first layer
    U(-1/n, 1/n) times omega0 folded into the weights, later layers U(-sqrt(6/n), sqrt(6/n))."""

    def __init__(self, n_in: int, hidden: Sequence[int], activation: str = "sine", omega0: float = 30.0):
        super().__init__()
        dims = [n_in, *hidden, 1]
        self.layers = nn.ModuleList(nn.Linear(a, b) for a, b in zip(dims[:-1], dims[1:]))
        self.act = Sine() if activation == "sine" else nn.Tanh()
        with torch.no_grad():
            for i, layer in enumerate(self.layers):
                n = layer.in_features
                if activation == "sine":
                    bound = omega0 / n if i == 0 else math.sqrt(6.0 / n)
                    layer.weight.uniform_(-bound, bound)
                    layer.bias.uniform_(-1.0 / math.sqrt(n), 1.0 / math.sqrt(n))
                else:
                    nn.init.xavier_uniform_(layer.weight)
                    layer.bias.zero_()

    def forward(self, z):
        for layer in self.layers[:-1]:
            z = self.act(layer(z))
        return self.layers[-1](z).squeeze(-1)


def _components(x: torch.Tensor) -> list[torch.Tensor]:
    return list(x.unbind(-1))


class NeuralValue(nn.Module):
    """V(tau, x; dbar) over a state box. Batched: x [B, n], dbar [B] or scalar, tau [B] or scalar."""

    def __init__(self, system: System, failure: sets.Shape, lo: Sequence[float], hi: Sequence[float],
                 cfg: NeuralConfig = NeuralConfig()):
        super().__init__()
        cfg.check()
        if len(lo) != system.state_dim or len(hi) != system.state_dim:
            raise UserError(f"box of {len(lo)}/{len(hi)} axes for system {system.name!r} of {system.state_dim}")
        if any(not h > l_ for l_, h in zip(lo, hi)):
            raise UserError(f"box lo {list(lo)} must be < hi {list(hi)}")
        system.check_dbar(cfg.dbar_max)
        self.system, self.failure, self.cfg = system, failure, cfg
        self.register_buffer("lo", torch.tensor(lo, dtype=torch.float32))
        self.register_buffer("hi", torch.tensor(hi, dtype=torch.float32))
        with torch.random.fork_rng(devices=[]):     # the initial weights depend on cfg.seed only
            torch.manual_seed(cfg.seed)
            self.net = MLP(system.state_dim + 2, cfg.hidden, cfg.activation, cfg.omega0)

    @property
    def state_dim(self) -> int:
        return self.system.state_dim

    # ------------------------------------------------------------------ pieces

    def _inputs(self, tau, x, dbar):
        t = tau / self.cfg.horizon * 2 - 1
        xs = (x - self.lo) / (self.hi - self.lo) * 2 - 1
        b = dbar / max(self.cfg.dbar_max, 1e-12) * 2 - 1
        return torch.cat([t[:, None], xs, b[:, None]], dim=1)

    def failure_value(self, x: torch.Tensor) -> torch.Tensor:
        with torch.no_grad():
            return self.failure(_components(x.double())).to(x.dtype)

    def failure_gradient(self, x: torch.Tensor) -> torch.Tensor:
        """Central differences of l in float64, [B, n]."""
        h = self.cfg.fd_step
        with torch.no_grad():
            xd = x.double()
            cols = []
            for i in range(x.shape[1]):
                e = torch.zeros(x.shape[1], dtype=torch.float64, device=x.device)
                e[i] = h
                cols.append((self.failure(_components(xd + e)) - self.failure(_components(xd - e))) / (2 * h))
            return torch.stack(cols, 1).to(x.dtype)

    def _gate(self, tau):
        """c(tau) multiplying the network output and dc/dtau."""
        s = self.cfg.value_scale
        if self.cfg.parameterisation == "exact":
            return tau * (s / self.cfg.horizon), torch.full_like(tau, s / self.cfg.horizon)
        return torch.full_like(tau, s), torch.zeros_like(tau)

    def _prep(self, x, dbar, tau):
        x = torch.as_tensor(x, dtype=torch.float32, device=self.lo.device)
        if x.ndim == 0 or x.shape[-1] != self.state_dim:
            raise UserError(f"states must have shape [..., {self.state_dim}], got {tuple(x.shape)}")
        batch = x.shape[:-1]
        x = x.reshape(-1, self.state_dim)
        b = torch.broadcast_to(torch.as_tensor(dbar, dtype=torch.float32, device=x.device), batch).reshape(-1)
        t = self.cfg.horizon if tau is None else tau
        t = torch.broadcast_to(torch.as_tensor(t, dtype=torch.float32, device=x.device), batch).reshape(-1)
        return x, b, t, batch

    def value_and_derivatives(self, tau, x, dbar, create_graph: bool = True):
        """V [B], dV/dtau [B], grad_x V [B, n] (graph kept for training when create_graph)."""
        tau = tau.detach().requires_grad_(True)
        xr = x.detach().requires_grad_(True)
        n = self.net(self._inputs(tau, xr, dbar))
        dn_dtau, dn_dx = torch.autograd.grad(n.sum(), (tau, xr), create_graph=create_graph)
        c, dc = self._gate(tau.detach())
        l = self.failure_value(x)
        v = l + c * n
        dv_dtau = dc * n + c * dn_dtau
        grad = self.failure_gradient(x) + c[:, None] * dn_dx
        return v, dv_dtau, grad, l

    def forward(self, tau, x, dbar):
        c, _ = self._gate(tau)
        return self.failure_value(x) + c * self.net(self._inputs(tau, x, dbar))

    # ------------------------------------------------------------------ queries (as query.ValueFunction)

    def value(self, x, dbar, tau=None) -> torch.Tensor:
        """V at time to go tau (default: the horizon T), shaped like x[..., 0]."""
        x, b, t, batch = self._prep(x, dbar, tau)
        with torch.no_grad():
            return self.forward(t, x, b).reshape(batch)

    def gradient(self, x, dbar, tau=None) -> torch.Tensor:
        """grad_x V at tau (default T), [..., n]."""
        x, b, t, batch = self._prep(x, dbar, tau)
        with torch.enable_grad():
            _, _, g, _ = self.value_and_derivatives(t, x, b, create_graph=False)
        return g.detach().reshape(*batch, self.state_dim)

    def optimal_disturbance(self, x, dbar, tau=None) -> torch.Tensor:
        xs, b, t, batch = self._prep(x, dbar, tau)
        g = self.gradient(xs, b, t)
        d = self.system.optimal_disturbance(_components(xs), _components(g), b)
        return torch.stack([torch.broadcast_to(di, b.shape) for di in d], -1).reshape(*batch, -1)

    # ------------------------------------------------------------------ training pieces

    def sample(self, n: int, tau_max: float, gen: torch.Generator):
        x = self.lo + (self.hi - self.lo) * torch.rand(n, self.state_dim, generator=gen, device=self.lo.device)
        tau = tau_max * torch.rand(n, generator=gen, device=x.device)
        n0 = int(round(self.cfg.tau0_fraction * n))
        if n0:
            tau[:n0] = 0.0
        dbar = self.cfg.dbar_max * torch.rand(n, generator=gen, device=x.device)
        return tau, x, dbar

    def loss(self, tau, x, dbar) -> tuple[torch.Tensor, dict]:
        v, dv_dtau, grad, l = self.value_and_derivatives(tau, x, dbar)
        ham = self.system.hamiltonian(_components(x), _components(grad), dbar)
        residual = torch.maximum(dv_dtau - ham, v - l)
        pde = residual.abs().mean()
        total, parts = pde, {"pde": pde.item()}
        if self.cfg.parameterisation == "boundary":
            c, _ = self._gate(torch.zeros_like(tau))
            b = (c * self.net(self._inputs(torch.zeros_like(tau), x, dbar))).abs().mean()
            total = total + self.cfg.boundary_weight * b
            parts["boundary"] = b.item()
        parts["loss"] = total.item()
        return total, parts


# ----------------------------------------------------------------------------- training


def train(model: NeuralValue, progress: Callable[[dict], None] | None = None, every: int = 100,
          checkpoint: str | Path | None = None, checkpoint_every: int = 0) -> dict:
    """Train in place. progress(info) every `every` iterations with iteration, loss, pde,
    tau_max, elapsed_s. Optional state-dict checkpoints every `checkpoint_every` iterations
    (and at the end) to `checkpoint`. Returns timings and the final loss."""
    cfg = model.cfg
    torch.manual_seed(cfg.seed)
    gen = torch.Generator(device=model.lo.device).manual_seed(cfg.seed)
    opt = torch.optim.Adam(model.net.parameters(), lr=cfg.lr)
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, cfg.iterations, eta_min=cfg.lr * cfg.lr_final_fraction)
    k_c = max(1, int(round(cfg.curriculum_fraction * cfg.iterations)))
    history = []
    t0 = time.perf_counter()
    parts = {}
    model.train()
    for k in range(1, cfg.iterations + 1):
        tau_max = cfg.horizon * min(1.0, k / k_c)
        tau, x, dbar = model.sample(cfg.batch, tau_max, gen)
        loss, parts = model.loss(tau, x, dbar)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        sched.step()
        if not math.isfinite(parts["loss"]):
            raise UserError(f"training diverged at iteration {k} (loss {parts['loss']})")
        if k % every == 0 or k == cfg.iterations:
            info = {"iteration": k, "tau_max": tau_max, "elapsed_s": time.perf_counter() - t0, **parts}
            history.append(info)
            if progress:
                progress(info)
        if checkpoint and checkpoint_every and k % checkpoint_every == 0:
            save(checkpoint, model, extra={"iteration": k})
    model.eval()
    wall = time.perf_counter() - t0
    if checkpoint:
        save(checkpoint, model, extra={"iteration": cfg.iterations})
    return {"train_time_s": wall, "iterations": cfg.iterations, "iterations_per_s": cfg.iterations / wall,
            "final": parts, "history": history}


# ----------------------------------------------------------------------------- checkpoints


def _system_classes() -> dict:
    from crazy_safegil.reach.quadrotor6d import Quadrotor6D

    return {**SYSTEMS, Quadrotor6D.name: Quadrotor6D}


def save(path: str | Path, model: NeuralValue, extra: dict | None = None) -> Path:
    """State dict + everything to rebuild the model, as plain data (no pickled objects)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    blob = {"format": FORMAT, "config": model.cfg.to_dict(),
            "system": {"name": model.system.name, "params": model.system.params()},
            "failure": model.failure.to_dict(), "lo": model.lo.tolist(), "hi": model.hi.tolist(),
            "state_dict": {k: v.detach().cpu() for k, v in model.state_dict().items()},
            "extra": dict(extra or {})}
    tmp = path.with_name(path.name + ".tmp")
    torch.save(blob, tmp)
    tmp.replace(path)
    return path


def load(path: str | Path, system: System | None = None) -> NeuralValue:
    """Rebuild a NeuralValue from save(); torch.load with weights_only=True."""
    blob = torch.load(Path(path), map_location="cpu", weights_only=True)
    if not isinstance(blob, dict) or blob.get("format") != FORMAT:
        raise UserError(f"{path}: not a {FORMAT} checkpoint")
    if system is None:
        classes = _system_classes()
        name = blob["system"]["name"]
        if name not in classes:
            raise UserError(f"{path}: unknown system {name!r}; pass system=")
        system = classes[name](**blob["system"]["params"])
    model = NeuralValue(system, sets.from_dict(blob["failure"]), blob["lo"], blob["hi"],
                        NeuralConfig.from_dict(blob["config"]))
    model.load_state_dict(blob["state_dict"])
    return model.eval()


# ----------------------------------------------------------------------------- validation


def sign_agreement(v_model: torch.Tensor, v_ref: torch.Tensor, threshold: float = 0.05) -> dict:
    """Share of equal signs (V > 0 = safe) overall and where |v_ref| > threshold, plus the confusion."""
    a, r = v_model > 0, v_ref > 0
    conf = v_ref.abs() > threshold
    return {"n": int(r.numel()), "agreement": float((a == r).float().mean()),
            "n_confident": int(conf.sum()), "threshold": float(threshold),
            "agreement_confident": float((a == r)[conf].float().mean()) if conf.any() else float("nan"),
            "model_safe_ref_unsafe": float((a & ~r).float().mean()),   # the dangerous error
            "model_unsafe_ref_safe": float((~a & r).float().mean()),
            "ref_unsafe_share": float((~r).float().mean())}


def validate_against_grid(model: NeuralValue, grid_vf, n: int = 20000, seed: int = 0,
                          lift: Callable[[torch.Tensor], torch.Tensor] | None = None,
                          threshold: float = 0.05, tau: float | None = None) -> dict:
    """Sample states uniformly in the grid's box and dbar in its level range, lift them to
    the model's state (lift: [B, n_grid] -> [B, n_model]; identity if None), and compare the
    sign of the neural V at time to go tau (default T) with the grid's V."""
    rng = np.random.default_rng(seed)
    lo, hi = np.asarray(grid_vf.grid.lo), np.asarray(grid_vf.grid.hi)
    x = torch.as_tensor(lo + (hi - lo) * rng.random((n, len(lo))), dtype=torch.float32)
    b = torch.as_tensor(grid_vf.levels[0] + (grid_vf.levels[-1] - grid_vf.levels[0]) * rng.random(n),
                        dtype=torch.float32)
    v_ref = grid_vf.value(x, b).cpu()
    xm = lift(x) if lift is not None else x
    v = torch.cat([model.value(xm[i:i + 8192], b[i:i + 8192], tau) for i in range(0, n, 8192)])
    out = sign_agreement(v, v_ref, threshold)
    out["tau"] = float(model.cfg.horizon if tau is None else tau)
    out["seed"] = seed
    return out
