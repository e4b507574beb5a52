"""Batched BC (train_bc_many): a model trained beside others is the model trained alone (its own
minibatches, schedule, steps, Adam state), a model stops at its own last step, seeds reproduce,
Adam is torch's, and each model learns its own data."""
import math
from dataclasses import replace

import numpy as np
import pytest
import torch

from crazy_safegil.train.bc import BCConfig, BCPolicy, BCProblem, train_bc, train_bc_many


def _problem(n, seed, steps, **kw):
    rng = np.random.default_rng(100 + seed)
    s = rng.normal(size=(n, 5)) * [1, 10, 0.1, 3, 1]
    a = np.stack([np.tanh(s[:, 0] + 0.1 * s[:, 1]), s[:, 2] * 5 - s[:, 3] / 3], 1)
    cfg = BCConfig(hidden=(16, 16), steps=steps, batch_size=64, eval_every=max(1, steps // 7), seed=seed,
                   threads=1, **kw)
    return BCProblem(s, a, cfg, groups=np.arange(n) // 25)


def _params(pol):
    return torch.cat([p.detach().reshape(-1) for p in pol.state_dict().values()])


def test_a_model_in_a_batch_is_the_model_alone():
    # different data sizes, seeds, steps, eval intervals, lr and weight decay in one batch
    probs = [_problem(400, 1, 120, lr=3e-3), _problem(900, 2, 40, weight_decay=1e-2),
             _problem(250, 3, 90, lr=1e-2, lr_final=1e-3)]
    together = train_bc_many(probs)
    for p, (pol, rep) in zip(probs, together):
        alone, rep1 = train_bc_many([p])[0]
        assert rep.n_train == rep1.n_train and rep.best_step == rep1.best_step
        assert [h[0] for h in rep.history] == [h[0] for h in rep1.history]
        np.testing.assert_allclose(np.array([h[1:] for h in rep.history], float),
                                   np.array([h[1:] for h in rep1.history], float), atol=1e-6)
        torch.testing.assert_close(_params(pol), _params(alone), atol=1e-6, rtol=0)
        # a model leaves the batch at its own last step: its last check is that step
        assert rep.history[-1][0] == p.config.steps


def test_seeded_and_initialised_as_a_fresh_policy():
    p = _problem(300, 7, 30)
    a, _ = train_bc(p.states, p.actions, p.config, groups=p.groups)
    b, _ = train_bc(p.states, p.actions, p.config, groups=p.groups)
    assert torch.equal(_params(a), _params(b))
    c, _ = train_bc(p.states, p.actions, replace(p.config, seed=8), groups=p.groups)
    assert not torch.equal(_params(a), _params(c))
    # steps=1, lr tiny: the weights are those of BCPolicy built right after torch.manual_seed(seed)
    one = BCConfig(hidden=(16, 16), steps=1, lr=1e-30, lr_final=1e-30, seed=7, threads=1)
    pol, _ = train_bc(p.states, p.actions, one, groups=p.groups)
    torch.manual_seed(7)
    fresh = BCPolicy(5, 2, (16, 16))
    for k, v in fresh.net.state_dict().items():
        torch.testing.assert_close(pol.net.state_dict()[k], v, atol=1e-12, rtol=0)


@pytest.mark.parametrize("activation", ["tanh", "relu", "elu"])
def test_adam_and_schedule_are_torchs(activation):
    # the reference: torch's modules, autograd, torch.optim.Adam (L2 weight decay) and
    # CosineAnnealingLR on the same minibatches
    p = _problem(300, 4, 25, weight_decay=0.05)
    p = BCProblem(p.states, p.actions, replace(p.config, val_fraction=0.0, eval_every=25, activation=activation))
    pol, _ = train_bc_many([p])[0]
    cfg = p.config
    torch.manual_seed(cfg.seed)
    ref = BCPolicy(5, 2, cfg.hidden, activation)
    S = torch.tensor(p.states, dtype=torch.float32); A = torch.tensor(p.actions, dtype=torch.float32)
    ref.in_mean.copy_(S.mean(0)); ref.in_std.copy_(S.std(0)); ref.out_mean.copy_(A.mean(0)); ref.out_std.copy_(A.std(0))
    An = (A - ref.out_mean) / ref.out_std
    opt = torch.optim.Adam(ref.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, cfg.steps, eta_min=cfg.lr_final)
    gen = torch.Generator().manual_seed(cfg.seed)
    for _ in range(cfg.steps):
        idx = torch.randint(0, len(S), (cfg.batch_size,), generator=gen)
        loss = ((ref.normalised(S[idx]) - An[idx]) ** 2).mean()
        opt.zero_grad(); loss.backward(); opt.step(); sched.step()
    torch.testing.assert_close(_params(pol), _params(ref), atol=1e-5, rtol=0)


def test_each_model_learns_its_own_linear_map():
    rng = np.random.default_rng(0)
    probs, maps = [], []
    for j, n in enumerate((500, 1500)):
        s = rng.uniform(-1, 1, (n, 3))
        w = rng.normal(size=(3, 1)) * (j + 1)
        maps.append(w)
        cfg = BCConfig(hidden=(16,), steps=400 + 200 * j, batch_size=128, lr=1e-2, eval_every=50, seed=j, threads=1)
        probs.append(BCProblem(s, s @ w + 3.0 * j, cfg))
    out = train_bc_many(probs)
    for j, ((pol, rep), w) in enumerate(zip(out, maps)):
        x = rng.uniform(-1, 1, (2000, 3))
        y = x @ w + 3.0 * j
        # fresh inputs: within a few % of the map's spread (the other model's map is far off)
        assert np.sqrt(((pol.act(x) - y) ** 2).mean()) < 0.1 * y.std()
        assert rep.val_loss < 0.01 and math.isfinite(rep.train_loss)
