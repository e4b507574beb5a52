"""Time of one BC training (the study's default BCConfig: 2 x 64 tanh, 1000 steps of
batch 512) on SAFE-GIL demonstrations of the Dubins course, median of repeats, 1
and 2 torch threads. Goal: <= 20 s on 2 cores.
Usage: .venv/bin/python benchmarks/study_bc.py [--demos K] [--reps R]
Needs the cached study value function (run `safegil study dubins` once, or it is computed).
"""
from __future__ import annotations

import argparse
import os
import statistics
import time

import numpy as np
import torch

from crazy_safegil.collect import SafeGILSource
from crazy_safegil.collect.rollout import rollout
from crazy_safegil.reach import io
from crazy_safegil.study import values
from crazy_safegil.study.runner import make_env_expert
from crazy_safegil.train.bc import BCConfig, train_bc


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--demos", type=int, default=40)
    ap.add_argument("--reps", type=int, default=3)
    a = ap.parse_args()
    torch.set_num_threads(1)
    vf = io.load(values.ensure_value(values.spec("dubins", [0.6, 0.2, 0.4]), "cache/reach", print))
    env, ex = make_env_expert("dubins")
    x0 = env.sample_initial(a.demos, np.random.default_rng(0))
    r = rollout(env, x0, np.random.default_rng(0), expert=ex, source=SafeGILSource(vf, 0.6))
    S, U, g, *_ = r.pairs()
    print(f"load average {os.getloadavg()[0]:.2f} (2 cores); {a.demos} demos, {len(S)} samples")
    for threads in (1, 2):
        times, rep = [], None
        for i in range(a.reps):
            t0 = time.perf_counter()
            _, rep = train_bc(S, U, BCConfig(seed=i, threads=threads), groups=g, u_max=env.u_max)
            times.append(time.perf_counter() - t0)
        print(f"BC training, {threads} thread(s): median {statistics.median(times):.2f} s "
              f"(runs {', '.join(f'{t:.2f}' for t in times)}), val loss {rep.val_loss:.4f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
