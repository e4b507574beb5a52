"""Distil a grid value function V(x, y, vx, vy; dbar) into the tiny ValueNet, and measure agreement.

Training is Sobolev-style: the loss fits V and its gradient, because the network
is used for d*, the sign of the lookahead gradient dV/dv + h/2 dV/dp
(guidance.runtime.push_gradient); fitting V alone leaves the sign noisy where V
is flat.
Samples are drawn uniformly over the grid's box and dbar in [0, dbar_max], with
half of them resampled near the safety boundary (|V| < 0.5 m), where the
disturbance matters most.
"""
from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass

import numpy as np
import torch

from crazy_safegil import validate
from crazy_safegil.errors import UserError
from crazy_safegil.guidance.network import ValueAndGradient, ValueNet
from crazy_safegil.guidance.runtime import push_gradient
from crazy_safegil.progress import due
from crazy_safegil.reach.query import ValueFunction

NEAR_BOUNDARY_M = 0.5
# Of the lookahead gradient per axis (s, as dV/dv):
AMBIGUOUS_GRAD = 1e-3      # below this the grid does not determine d* at all
DETERMINED_GRAD = 0.05     # above this the grid's d* is well determined (and matters)


@dataclass(frozen=True)
class DistillConfig:
    hidden: tuple[int, ...] = (64, 64, 64)
    samples: int = 200_000
    epochs: int = 40
    batch: int = 2048
    lr: float = 3e-2                 # 3e-3 needed ~6k steps for 1.5 cm; this gets there in ~2k
    grad_weight: float = 0.5
    seed: int = 0
    eval_samples: int = 50_000       # fresh samples for the agreement figures

    def __post_init__(self):
        validate.integer(self.samples, "--samples", 1000, 100_000_000)
        validate.integer(self.epochs, "--epochs", 1, 100_000)
        validate.integer(self.batch, "batch", 1, 1_000_000)
        validate.number(self.lr, "lr", 0.0, 1.0, lo_open=True)
        validate.number(self.grad_weight, "grad_weight", 0.0, 100.0)
        validate.integer(self.eval_samples, "eval_samples", 100, 100_000_000)
        if not self.hidden or any(validate.integer(h, "hidden width", 1, 4096) < 1 for h in self.hidden):
            raise UserError("hidden must list at least one layer width")

    def to_dict(self) -> dict:
        d = asdict(self)
        d["hidden"] = list(self.hidden)
        return d


def state_box(vf: ValueFunction, v_trust: float | None) -> tuple[np.ndarray, np.ndarray]:
    """The (x, y, vx, vy) box the network is trained and queried on: the grid's positions, its
    velocities cut to +-v_trust."""
    lo, hi = np.array(vf.grid.lo, dtype=float), np.array(vf.grid.hi, dtype=float)
    if v_trust is not None:
        lo[2:], hi[2:] = np.maximum(lo[2:], -v_trust), np.minimum(hi[2:], v_trust)
    return lo, hi


def sample_states(vf: ValueFunction, n: int, dbar_max: float, rng: np.random.Generator,
                  near_fraction: float = 0.5, v_trust: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """n states [n, 4] and levels [n]: uniform, with `near_fraction` of them near the boundary.

    Velocities are drawn within +-v_trust (where V does not depend on the grid's velocity edge),
    positions over the whole grid."""
    lo, hi = state_box(vf, v_trust)

    def uniform(m):
        return lo + (hi - lo) * rng.random((m, 4)), dbar_max * rng.random(m)

    x, b = uniform(n)
    want = int(n * near_fraction)
    if want:
        pool_x, pool_b = uniform(want * 6)
        v = vf.value(torch.as_tensor(pool_x, dtype=torch.float32), torch.as_tensor(pool_b, dtype=torch.float32))
        near = np.nonzero(np.abs(v.numpy()) < NEAR_BOUNDARY_M)[0][:want]
        x[: len(near)], b[: len(near)] = pool_x[near], pool_b[near]
    return x.astype(np.float32), b.astype(np.float32)


def grid_targets(vf: ValueFunction, x: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    xt, bt = torch.as_tensor(x), torch.as_tensor(b)
    return vf.value(xt, bt).numpy(), vf.gradient(xt, bt).numpy()


def train(vf: ValueFunction, dbar_max: float, cfg: DistillConfig = DistillConfig(),
          progress=None, v_trust: float | None = None) -> tuple[ValueNet, dict]:
    # A 3 x 64 net on 2k-sample batches: one thread is faster than two fighting over the cores.
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        return _train(vf, dbar_max, cfg, progress, v_trust)
    finally:
        torch.set_num_threads(threads)


def _train(vf: ValueFunction, dbar_max: float, cfg: DistillConfig, progress, v_trust) -> tuple[ValueNet, dict]:
    torch.manual_seed(cfg.seed)
    rng = np.random.default_rng(cfg.seed)
    x, b = sample_states(vf, cfg.samples, dbar_max, rng, v_trust=v_trust)
    v, g = grid_targets(vf, x, b)
    inputs = torch.as_tensor(np.concatenate([x, b[:, None]], 1))
    target_v = torch.as_tensor(v)
    target_g = torch.as_tensor(g[:, 0:4])
    box_lo, box_hi = state_box(vf, v_trust)
    lo = list(box_lo) + [0.0]
    hi = list(box_hi) + [dbar_max]
    net = ValueNet(lo, hi, cfg.hidden, v_scale_m=float(np.abs(v).max()))
    both = ValueAndGradient(net)
    opt = torch.optim.Adam(net.parameters(), lr=cfg.lr)
    steps = cfg.epochs * math.ceil(cfg.samples / cfg.batch)
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, steps)
    gscale = target_g.abs().mean(0) + 1e-6      # per input: dV/dp ~ 1, dV/dv ~ 0.3 s
    t0 = time.perf_counter()
    history = []
    for epoch in range(cfg.epochs):
        perm = torch.randperm(cfg.samples)
        total = 0.0
        for i in range(0, cfg.samples, cfg.batch):
            idx = perm[i:i + cfg.batch]
            pv, pg = both(inputs[idx])
            loss = torch.mean((pv - target_v[idx]) ** 2) + \
                cfg.grad_weight * torch.mean(((pg[:, 0:4] - target_g[idx]) / gscale) ** 2) * 1e-2
            opt.zero_grad()
            loss.backward()
            opt.step()
            sched.step()
            total += float(loss.detach()) * len(idx)
        history.append(total / cfg.samples)
        if due(progress, epoch + 1, cfg.epochs):
            progress(f"distil epoch {epoch + 1}/{cfg.epochs} loss {history[-1]:.5f}")
    return net.eval(), {"train_time_s": time.perf_counter() - t0, "loss_history": history}


def d_star_signs(grad: np.ndarray) -> np.ndarray:
    """Per axis (roll, pitch), the sign of d* for the planar model from grad = dV/d(x, y, vx, vy):
    d* pushes against the lookahead gradient P = push_gradient(grad). Roll drives vy with -g,
    pitch drives vx with +g, so sign(d_roll) = +sign(P_y), sign(d_pitch) = -sign(P_x)."""
    p = push_gradient(grad)
    return np.stack([np.sign(p[:, 1]), -np.sign(p[:, 0])], 1)


def agreement(vf: ValueFunction, net: ValueNet, dbar_max: float, n: int = 50_000, seed: int = 1234,
              v_trust: float | None = None) -> dict:
    """Value error, sign agreement of V, and agreement of d* near the boundary (|V| < 0.5 m),
    on fresh samples (another seed than training's)."""
    rng = np.random.default_rng(seed)
    x, b = sample_states(vf, n, dbar_max, rng, near_fraction=0.5, v_trust=v_trust)
    v, g = grid_targets(vf, x, b)
    with torch.no_grad():
        pv, pg = ValueAndGradient(net)(torch.as_tensor(np.concatenate([x, b[:, None]], 1)))
    pv, pg = pv.numpy(), pg.numpy()
    err = pv - v
    near = np.abs(v) < NEAR_BOUNDARY_M
    s_grid, s_net = d_star_signs(g), d_star_signs(pg)
    sens = np.abs(push_gradient(g)[:, ::-1])                           # (roll<-y, pitch<-x)
    determined = sens > AMBIGUOUS_GRAD
    match = (s_grid == s_net) | ~determined
    strong = near[:, None] & (sens > DETERMINED_GRAD)
    # First-order effect of d on dV/dt is |dV/dv_i| g tan(d_i): the share of the grid d*'s effect
    # that the network's d* achieves (1 = as adversarial as the grid's).
    effect = float((sens * (s_grid == s_net))[near].sum() / max(sens[near].sum(), 1e-12))
    return {
        "samples": int(n),
        "value_mae_m": float(np.abs(err).mean()),
        "value_rmse_m": float(np.sqrt((err ** 2).mean())),
        "value_mae_near_m": float(np.abs(err[near]).mean()),
        "sign_agreement": float((np.sign(pv) == np.sign(v)).mean()),
        "sign_agreement_near": float((np.sign(pv[near]) == np.sign(v[near])).mean()),
        "dstar_agreement_near": float(match[near].all(1).mean()),
        "dstar_agreement_near_per_axis": [float(m) for m in match[near].mean(0)],
        "dstar_undetermined_near": float((~determined[near]).any(1).mean()),
        "dstar_agreement_determined_per_axis": [float((s_grid == s_net)[strong[:, i], i].mean())
                                                for i in range(2)],
        "dstar_determined_share_near": [float(strong[near][:, i].mean()) for i in range(2)],
        "dstar_effect_ratio_near": effect,
        "sign_agreement_where_abs_v_gt_5cm": float((np.sign(pv) == np.sign(v))[np.abs(v) > 0.05].mean()),
        "near_boundary_samples": int(near.sum()),
    }
