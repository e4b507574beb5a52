"""Time per policy of the demo's BC training, one by one (a train_bc call per policy, as the demo's
train stage does today) against batched (one train_bc_many call for all), in one run.

Data shaped like the demo's: 14 inputs, 6000-16000 frames per policy in episodes of ~800 frames
(synthetic: a smooth function of the inputs plus noise), the demo's TrainConfig turned into BC
steps as policy.fit does (30 epochs of batch 256, 3 x 32 tanh, lr 3e-3, weight decay 1e-3, a
check every steps // 50). Each policy has its own data and seed.
Usage: .venv/bin/python benchmarks/train_batched.py [--models 40] [--alone 10] [--threads 1,2] [--baseline-rev REV]
(--baseline-rev: also time train_bc one by one as bc.py was at that git revision, e.g. 7080abb^, the
torch.optim loop before train_bc_many.)
(--alone: how many of the policies also train one by one; the median of those is reported.)
On a shared machine the CPU seconds (process time) say more than the wall time.
"""
from __future__ import annotations

import argparse
import math
import os
import statistics
import subprocess
import sys
import time
import types

import numpy as np
import torch

from crazy_safegil.train.bc import BCConfig, BCProblem, train_bc, train_bc_many


def problems(n_models: int, seed: int = 0) -> list[BCProblem]:
    rng = np.random.default_rng(seed)
    out = []
    for j in range(n_models):
        n = int(rng.integers(6000, 16001))
        s = rng.normal(size=(n, 14)).astype(np.float32) * rng.uniform(0.1, 3.0, 14).astype(np.float32)
        mix = rng.normal(size=(14, 2)) / 4
        a = 20 * np.tanh(s @ mix + 0.3 * np.sin(s[:, :2])) + rng.normal(0, 0.5, (n, 2))
        groups = np.arange(n) // 800
        n_train = int(round(0.8 * n))     # about the training frames of a 0.2 episode split
        steps = max(1, 30 * math.ceil(n_train / 256))
        cfg = BCConfig(hidden=(32, 32, 32), activation="tanh", steps=steps, batch_size=256, lr=3e-3,
                       lr_final=3e-3 * 0.03, weight_decay=1e-3, val_fraction=0.2,
                       eval_every=max(1, steps // 50), seed=j, threads=None)
        out.append(BCProblem(s, a, cfg, groups))
    return out


def bc_at(rev: str):
    """crazy_safegil/train/bc.py as it was at git revision rev, as a module."""
    src = subprocess.run(["git", "show", f"{rev}:crazy_safegil/train/bc.py"], capture_output=True, text=True,
                         check=True, cwd=os.path.dirname(os.path.abspath(__file__))).stdout
    mod = types.ModuleType(f"bc_at_{rev}")
    sys.modules[mod.__name__] = mod             # dataclasses look their module up
    exec(compile(src, f"{rev}:bc.py", "exec"), mod.__dict__)
    return mod


def one_by_one(train, config_type, probs):
    wall, cpu = [], []
    for p in probs:
        t0, c0 = time.perf_counter(), time.process_time()
        train(p.states, p.actions, config_type(**p.config.__dict__), groups=p.groups)
        wall.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
    return statistics.median(wall), statistics.median(cpu), min(wall), max(wall)


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--models", type=int, default=40)
    ap.add_argument("--alone", type=int, default=10, help="policies also trained one by one")
    ap.add_argument("--threads", default="1,2", help="torch threads to time the batched call with")
    ap.add_argument("--baseline-rev", help="also time train_bc of bc.py at this git revision, one by one")
    a = ap.parse_args()
    probs = problems(a.models)
    steps = [p.config.steps for p in probs]
    print(f"{os.cpu_count()} CPUs, load average {os.getloadavg()[0]:.2f}; torch {torch.__version__}; "
          f"{a.models} policies, {min(steps)}-{max(steps)} steps (mean {statistics.mean(steps):.0f})")
    torch.set_num_threads(1)
    if a.baseline_rev:
        old = bc_at(a.baseline_rev)
        b_med, b_cpu, lo, hi = one_by_one(old.train_bc, old.BCConfig, probs[:a.alone])
        print(f"one by one (train_bc at {a.baseline_rev}, 1 thread): median {b_med:.3f} s per policy over "
              f"{a.alone} (min {lo:.3f}, max {hi:.3f}; CPU {b_cpu:.3f} s)")
    med, med_cpu, lo, hi = one_by_one(train_bc, BCConfig, probs[:a.alone])
    print(f"one by one (train_bc, 1 thread): median {med:.3f} s per policy over {a.alone} "
          f"(min {lo:.3f}, max {hi:.3f}; CPU {med_cpu:.3f} s)")
    for threads in (int(t) for t in a.threads.split(",")):
        torch.set_num_threads(threads)
        t0, c0 = time.perf_counter(), time.process_time()
        out = train_bc_many(probs)
        wall, cpu = time.perf_counter() - t0, time.process_time() - c0
        val = statistics.median(r.val_loss for _, r in out)
        print(f"batched (train_bc_many, {threads} thread(s)): {wall:.2f} s for {a.models}, "
              f"{wall / a.models:.3f} s per policy (CPU {cpu / a.models:.3f} s); one by one / batched = "
              f"{med / (wall / a.models):.1f}"
              + (f", {a.baseline_rev} one by one / batched = {b_med / (wall / a.models):.1f}" if a.baseline_rev else "")
              + f"; median val loss {val:.4f}")
    print(f"load average {os.getloadavg()[0]:.2f} at the end")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
