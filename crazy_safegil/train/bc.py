"""Behaviour cloning: an MLP from state to action with input/output normalisation,
a validation split by episode, a seed, and checkpoints that load without pickle.

Checkpoint layout (a directory):
    config.json   BCConfig, input/output sizes, action bound, training report
    model.pt      plain state_dict (tensors only), read with torch.load(weights_only=True)
The normalisation statistics are buffers of the module, so they travel in the
state_dict and a loaded policy needs nothing else. Reused for the Crazyflie policy.
"""
from __future__ import annotations

import json
import math
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import torch
from torch import nn

from crazy_safegil.errors import UserError

ACTIVATIONS = {"tanh": nn.Tanh, "relu": nn.ReLU, "elu": nn.ELU}


@dataclass(frozen=True)
class BCConfig:
    hidden: tuple[int, ...] = (64, 64)
    activation: str = "tanh"
    steps: int = 1000            # gradient steps (fixed, so training time does not grow with data)
    batch_size: int = 512
    lr: float = 3e-3
    lr_final: float = 1e-4       # cosine decay to this
    weight_decay: float = 0.0
    val_fraction: float = 0.15   # of episodes (not samples: neighbouring samples are near copies)
    eval_every: int = 100        # steps between validation checks; the best checkpoint is kept
    seed: int = 0
    threads: int | None = None   # torch intra-op threads during training (None: leave as is)

    def check(self) -> None:
        if self.activation not in ACTIVATIONS:
            raise UserError(f"unknown activation {self.activation!r}; choose one of {', '.join(ACTIVATIONS)}")
        if not (0 <= self.val_fraction < 1):
            raise UserError(f"val_fraction must be in [0, 1), got {self.val_fraction}")
        if self.steps < 1 or self.batch_size < 1 or not self.lr > 0:
            raise UserError("steps, batch_size and lr must be positive")


@dataclass
class TrainReport:
    train_loss: float
    val_loss: float | None
    best_step: int
    n_train: int
    n_val: int
    wall_s: float
    history: list = field(default_factory=list)


class BCPolicy(nn.Module):
    """a = out_mean + out_std * MLP((s - in_mean) / in_std), clipped to +-u_max at act()."""

    def __init__(self, n_in: int, n_out: int, hidden=(64, 64), activation: str = "tanh", u_max=None):
        super().__init__()
        layers, k = [], n_in
        for h in hidden:
            layers += [nn.Linear(k, h), ACTIVATIONS[activation]()]
            k = h
        layers.append(nn.Linear(k, n_out))
        self.net = nn.Sequential(*layers)
        self.register_buffer("in_mean", torch.zeros(n_in))
        self.register_buffer("in_std", torch.ones(n_in))
        self.register_buffer("out_mean", torch.zeros(n_out))
        self.register_buffer("out_std", torch.ones(n_out))
        u = torch.full((n_out,), math.inf) if u_max is None \
            else torch.as_tensor(u_max, dtype=torch.float32).reshape(n_out)
        self.register_buffer("u_max", u)
        self.n_in, self.n_out = n_in, n_out

    def normalised(self, s: torch.Tensor) -> torch.Tensor:
        return self.net((s - self.in_mean) / self.in_std)

    def forward(self, s: torch.Tensor) -> torch.Tensor:
        return self.out_mean + self.out_std * self.normalised(s)

    @torch.no_grad()
    def act(self, s) -> np.ndarray:
        """numpy states [B, n] (or [n]) -> clipped actions [B, m] (or [m])."""
        t = torch.as_tensor(np.asarray(s), dtype=torch.float32)
        out = torch.clamp(self.forward(t), -self.u_max, self.u_max)
        return out.double().numpy()

    __call__ = nn.Module.__call__


def _split(groups: np.ndarray, frac: float, rng: np.random.Generator):
    ids = np.unique(groups)
    n_val = int(round(frac * len(ids)))
    if frac > 0 and len(ids) >= 2:
        n_val = max(1, min(len(ids) - 1, n_val))
    else:
        n_val = 0
    val_ids = rng.permutation(ids)[:n_val]
    val = np.isin(groups, val_ids)
    return ~val, val


@dataclass(frozen=True)
class BCProblem:
    """One model to fit: states [N, n], actions [N, m], its config (seed, steps, lr, ...), episode
    ids [N] for the validation split (None: every sample its own group) and the action bound."""
    states: object
    actions: object
    config: BCConfig = BCConfig()
    groups: object = None
    u_max: object = None


@dataclass
class _Model:
    """A problem made ready: its policy (initialised, normalisation set) and normalised splits."""
    config: BCConfig
    policy: BCPolicy
    X: torch.Tensor              # normalised states: the n_train training rows, then the validation rows
    A_n: torch.Tensor            # normalised actions, the same rows
    n_train: int
    n_val: int
    history: list = field(default_factory=list)
    best: float = math.inf
    best_step: int = 0
    best_params: torch.Tensor | None = None     # the flat [P] weights of the best check
    loss_val: float | None = None

    @property
    def Xt(self) -> torch.Tensor:
        return self.X[:self.n_train]

    @property
    def At_n(self) -> torch.Tensor:
        return self.A_n[:self.n_train]


def _prepare(p: BCProblem) -> _Model:
    config = p.config
    config.check()
    S = np.asarray(p.states, np.float32); A = np.asarray(p.actions, np.float32)
    if S.ndim != 2 or A.ndim != 2 or S.shape[0] != A.shape[0] or S.shape[0] == 0:
        raise UserError(f"BC needs states [N, n] and actions [N, m] with N > 0; got {S.shape} and {A.shape}")
    if not (np.isfinite(S).all() and np.isfinite(A).all()):
        raise UserError("BC data holds non-finite states or actions")
    groups = np.arange(S.shape[0]) if p.groups is None else np.asarray(p.groups)
    tr, va = _split(groups, config.val_fraction, np.random.default_rng(config.seed))
    # the initial weights are those of a policy built right after seeding, whatever else is trained
    torch.manual_seed(config.seed)
    pol = BCPolicy(S.shape[1], A.shape[1], config.hidden, config.activation, p.u_max)
    St, At = torch.from_numpy(S[tr]), torch.from_numpy(A[tr])
    Sv, Av = torch.from_numpy(S[va]), torch.from_numpy(A[va])
    # normalisation from the training part only; a constant input keeps std 1
    pol.in_mean.copy_(St.mean(0)); pol.in_std.copy_(torch.where(St.std(0) > 1e-6, St.std(0), torch.ones(())))
    pol.out_mean.copy_(At.mean(0)); pol.out_std.copy_(torch.where(At.std(0) > 1e-6, At.std(0), torch.ones(())))
    return _Model(config, pol, (torch.cat([St, Sv]) - pol.in_mean) / pol.in_std,
                  (torch.cat([At, Av]) - pol.out_mean) / pol.out_std, int(tr.sum()), int(va.sum()))


_BETA1, _BETA2, _EPS = 0.9, 0.999, 1e-8     # torch.optim.Adam's defaults
_DRAW_CHUNK = 64                            # minibatches drawn ahead per model (same sequence as one by one)


_HIDDEN_ACTIVATIONS = {"relu": torch.relu, "elu": nn.functional.elu}   # tanh: see _mlp


def _linears(pol: BCPolicy) -> list[nn.Linear]:
    return [x for x in pol.net if isinstance(x, nn.Linear)]


class _Layout:
    """The parameters of M same-shaped MLPs as one flat [M, P] tensor (one Adam update for all of
    them), viewed as weights [M, in, out] and biases [M, 1, out]."""

    def __init__(self, pol: BCPolicy):
        self.shapes = [s for lin in _linears(pol) for s in ((lin.in_features, lin.out_features),
                                                            (1, lin.out_features))]
        self.sizes = [a * b for a, b in self.shapes]

    def flatten(self, pol: BCPolicy) -> torch.Tensor:
        return torch.cat([t.reshape(-1) for lin in _linears(pol) for t in (lin.weight.t(), lin.bias)])

    def views(self, flat: torch.Tensor) -> list:
        """[W1, b1, W2, b2, ...] of flat [M, P] (or of one model's [P], without the leading M)."""
        out = torch.split(flat, self.sizes, dim=-1)
        return [t.reshape(*flat.shape[:-1], *s) for t, s in zip(out, self.shapes)]

    def load(self, pol: BCPolicy, flat: torch.Tensor) -> None:
        v = self.views(flat)
        with torch.no_grad():
            for lin, W, b in zip(_linears(pol), v[0::2], v[1::2]):
                lin.weight.copy_(W.t()); lin.bias.copy_(b.reshape(-1))


def _mlp(x, params, activation: str):
    """x [M, B, in] (or [B, in] with one model's params) -> outputs. A tanh MLP is computed as the
    same function of sigmoids, tanh(a) = 2 sigmoid(2a) - 1 with the scale and shift folded into the
    weights: torch's CPU tanh is ~10x slower than its sigmoid (2.7 against 0.28 ns per element
    here) and was most of a small policy's training time."""
    n = len(params) // 2
    fold = activation == "tanh"
    for i in range(n):
        W, b = params[2 * i], params[2 * i + 1]
        if fold and i > 0:           # this layer reads s = (h + 1) / 2 of the one before
            b, W = b - W.sum(-2, keepdim=True), W * 2
        if fold and i < n - 1:       # and gives sigmoid(2 a)
            b, W = b * 2, W * 2
        x = torch.baddbmm(b, x, W) if x.dim() == 3 else torch.addmm(b, x, W)
        if i < n - 1:
            x = torch.sigmoid(x) if fold else _HIDDEN_ACTIVATIONS[activation](x)
    return x


@torch.no_grad()
def _loss_grad(flat, xb, yb, layout, activation: str) -> torch.Tensor:
    """The gradient [M, P] of the sum over models of each model's minibatch MSE, by hand (autograd's
    graph bookkeeping cost as much as the arithmetic for these small layers)."""
    params = layout.views(flat)
    n = len(params) // 2
    fold = activation == "tanh"
    hs, x = [xb], xb
    for i in range(n):                       # _mlp, keeping each layer's output
        W, b = params[2 * i], params[2 * i + 1]
        if fold and i > 0:
            b, W = b - W.sum(-2, keepdim=True), W * 2
        if fold and i < n - 1:
            b, W = b * 2, W * 2
        x = torch.baddbmm(b, x, W)
        if i < n - 1:
            x = torch.sigmoid_(x) if fold else _HIDDEN_ACTIVATIONS[activation](x)
            hs.append(x)
    delta = (x - yb).mul_(2.0 / (yb.shape[1] * yb.shape[2]))      # d(mean squared error)/d(output)
    grads = [None] * (2 * n)
    for i in range(n - 1, -1, -1):
        inp = hs[i]
        db = delta.sum(1, keepdim=True)
        dW = torch.bmm(inp.transpose(1, 2), delta)
        if fold and i > 0:                   # inp is s = (h + 1) / 2: h^T delta = 2 s^T delta - sum delta
            dW = dW.mul_(2).sub_(db)
        grads[2 * i], grads[2 * i + 1] = dW, db
        if i > 0:
            g = torch.bmm(delta, params[2 * i].transpose(1, 2))
            if fold:                         # tanh' = 1 - h^2 = 4 s (1 - s)
                delta = g.mul_(inp).mul_(1 - inp).mul_(4)
            elif activation == "relu":
                delta = g.mul_(inp > 0)
            else:                            # elu (alpha 1): 1 where positive, elu + 1 elsewhere
                delta = g.mul_(torch.where(inp > 0, 1.0, inp + 1))
    return torch.cat([t.reshape(flat.shape[0], -1) for t in grads], 1)


def _evaluate(m: _Model, step: int, flat_m: torch.Tensor, layout: _Layout, act: str) -> None:
    """train_bc's periodic check: losses on the whole splits; the best validation loss's weights kept."""
    params = layout.views(flat_m)
    with torch.no_grad():
        err = (_mlp(m.X, params, act) - m.A_n) ** 2         # both splits in one pass
        tl = float(err[:m.n_train].mean())
        vl = float(err[m.n_train:].mean()) if m.n_val else tl
    m.history.append((step, tl, vl if m.n_val else None))
    if vl < m.best:
        m.best, m.best_step, m.best_params = vl, step, flat_m.clone()
        m.loss_val = vl if m.n_val else None


def _train_group(models: list[_Model], batch: int, on_step) -> None:
    """Adam on M same-shaped MLPs at once, each with its own minibatches (own generator, own
    training split), cosine lr over its own steps and weight decay. A model leaves the batch after
    its last step, so its weights are never touched again."""
    act = models[0].config.activation
    layout = _Layout(models[0].policy)
    with torch.no_grad():
        flat = torch.stack([layout.flatten(m.policy) for m in models])
    exp_avg, exp_avg_sq = torch.zeros_like(flat), torch.zeros_like(flat)
    X = torch.cat([m.Xt for m in models]); Y = torch.cat([m.At_n for m in models])
    sizes = [m.Xt.shape[0] for m in models]
    offsets = torch.tensor(np.cumsum([0] + sizes[:-1]), dtype=torch.int64)
    gens = [torch.Generator().manual_seed(m.config.seed) for m in models]

    def per_model(key):
        return np.array([float(getattr(m.config, key)) for m in models])

    steps, lr0, lr1, wd = per_model("steps"), per_model("lr"), per_model("lr_final"), per_model("weight_decay")
    eval_every = [m.config.eval_every for m in models]
    alive = list(range(len(models)))       # the models of the rows of flat
    wd_t = torch.from_numpy(wd.astype(np.float32)).view(-1, 1)
    draws = torch.empty(0)
    for step in range(1, int(steps.max()) + 1):
        k = (step - 1) % _DRAW_CHUNK
        if k == 0:
            draws = torch.stack([torch.randint(0, sizes[j], (_DRAW_CHUNK, batch), generator=gens[j])
                                 for j in alive]) + offsets[alive].view(-1, 1, 1)
        idx = draws[:, k].reshape(-1)
        xb = X.index_select(0, idx).view(len(alive), batch, -1)
        yb = Y.index_select(0, idx).view(len(alive), batch, -1)
        grad = _loss_grad(flat, xb, yb, layout, act)
        a = np.asarray(alive)
        # CosineAnnealingLR(T_max=steps, eta_min=lr_final): this step's lr is the one after step-1 steps
        lr = lr1[a] + (lr0[a] - lr1[a]) * (1 + np.cos(math.pi * (step - 1) / steps[a])) / 2
        step_size = torch.from_numpy((-lr / (1 - _BETA1 ** step)).astype(np.float32)).view(-1, 1)
        with torch.no_grad():
            # torch.optim.Adam's update, with weight_decay as an L2 term in the gradient
            grad.addcmul_(flat, wd_t)
            exp_avg.lerp_(grad, 1 - _BETA1)
            exp_avg_sq.mul_(_BETA2).addcmul_(grad, grad, value=1 - _BETA2)
            denom = exp_avg_sq.sqrt().div_((1 - _BETA2 ** step) ** 0.5).add_(_EPS)
            flat.add_(step_size * exp_avg / denom)
        for r, j in enumerate(alive):
            if step % eval_every[j] == 0 or step == steps[j]:
                _evaluate(models[j], step, flat[r], layout, act)
        if on_step is not None:
            on_step(1)
        keep = [r for r, j in enumerate(alive) if steps[j] > step]
        if len(keep) < len(alive):
            if not keep:
                break
            sel = torch.tensor(keep)
            flat, exp_avg, exp_avg_sq, draws, wd_t = flat[sel], exp_avg[sel], exp_avg_sq[sel], draws[sel], wd_t[sel]
            alive = [alive[r] for r in keep]


def train_bc_many(problems, on_step=None) -> list[tuple[BCPolicy, TrainReport]]:
    """Fit one BCPolicy per BCProblem, batched: models of the same shape (inputs, outputs, hidden,
    activation, minibatch size) train as one stacked model, each exactly as it would train alone
    (its own split, normalisation, initial weights, minibatch sequence, cosine lr over its own
    steps, Adam with its weight decay, best validation checkpoint). Returns [(policy, report)] in
    the order of problems; a report's wall_s is the seconds of the whole call. on_step(done, total)
    is called after each batched step (a step of a whole batch counts once). Torch threads: the
    largest config.threads given (None: left as is)."""
    problems = list(problems)
    threads = max((p.config.threads for p in problems if p.config.threads), default=None)
    old_threads = torch.get_num_threads()
    if threads:
        torch.set_num_threads(threads)
    t0 = time.perf_counter()
    try:
        models = [_prepare(p) for p in problems]
        groups = list(_groups(models).values())
        total = sum(max(models[j].config.steps for j in g) for g in groups)
        done = [0]

        def tick(n: int) -> None:
            done[0] += n
            on_step(done[0], total)

        for group in groups:
            _train_group([models[j] for j in group], _batch(models[group[0]]), tick if on_step else None)
        out = []
        for m in models:
            pol = m.policy
            if m.best_params is not None:      # none when every check was NaN: the diverged weights stay
                _Layout(pol).load(pol, m.best_params)
            with torch.no_grad():
                tl = float(((pol.net(m.Xt) - m.At_n) ** 2).mean())
            pol.eval()
            pol.config = m.config  # type: ignore[attr-defined]
            out.append((pol, TrainReport(tl, m.loss_val, m.best_step, m.n_train, m.n_val, 0.0,
                                         m.history)))
    finally:
        torch.set_num_threads(old_threads)
    wall = time.perf_counter() - t0
    for _, rep in out:
        rep.wall_s = wall
    return out


def _batch(m: _Model) -> int:
    return min(m.config.batch_size, int(m.Xt.shape[0]))


def _groups(models: list[_Model]) -> dict:
    groups: dict = {}
    for j, m in enumerate(models):
        key = (m.policy.n_in, m.policy.n_out, tuple(m.config.hidden), m.config.activation, _batch(m))
        groups.setdefault(key, []).append(j)
    return groups


def train_bc(states, actions, config: BCConfig = BCConfig(), groups=None, u_max=None) -> tuple[BCPolicy, TrainReport]:
    """Fit a BCPolicy to (states [N, n], actions [N, m]); groups [N] are episode ids
    for the validation split (default: every sample its own group). train_bc_many of one problem."""
    return train_bc_many([BCProblem(states, actions, config, groups, u_max)])[0]


def save_policy(policy: BCPolicy, directory: str | Path, config: BCConfig | None = None,
                report: TrainReport | None = None, extra: dict | None = None) -> Path:
    d = Path(directory)
    d.mkdir(parents=True, exist_ok=True)
    cfg = config or getattr(policy, "config", BCConfig())
    meta = {"format": "crazy_safegil.bc/1", "n_in": policy.n_in, "n_out": policy.n_out,
            "config": asdict(cfg), "report": asdict(report) if report else None, "extra": extra or {}}
    torch.save(policy.state_dict(), d / "model.pt")
    (d / "config.json").write_text(json.dumps(meta, indent=2, default=float))
    return d


def load_policy(directory: str | Path) -> BCPolicy:
    d = Path(directory)
    if not (d / "config.json").is_file() or not (d / "model.pt").is_file():
        raise UserError(f"{d}: not a BC checkpoint (needs config.json and model.pt)")
    try:
        meta = json.loads((d / "config.json").read_text())
        cfg = meta["config"]
        pol = BCPolicy(int(meta["n_in"]), int(meta["n_out"]), tuple(cfg["hidden"]), cfg["activation"])
        state = torch.load(d / "model.pt", map_location="cpu", weights_only=True)
        pol.load_state_dict(state)
    except (KeyError, ValueError, TypeError, RuntimeError) as exc:
        raise UserError(f"{d}: bad BC checkpoint ({exc})") from None
    pol.config = BCConfig(**{**cfg, "hidden": tuple(cfg["hidden"])})  # type: ignore[attr-defined]
    pol.eval()
    return pol
