"""The demo's results against issue 13's targets, with the intervals that decide them.

Reads the results.json that `safegil demo --out DIR` writes and, at the table's demonstration
count (the largest), prints per method and course the collision rate [95 % t-interval over the
training seeds, clipped to [0, 100] %] and the goal rate, then the four targets:

- SAFE-GIL collides at most 10 % on every course;
- on the unseen courses, SAFE-GIL's mean collision rate is at most 1/3 of BC's: the ratio of the
  means over seeds, with a bootstrap interval (the seeds of each method resampled apart, seeded);
- SAFE-GIL's goal rate is at least BC's minus 10 points on every course;
- BC + filter collides at most 5 % on every course.

Why a script: with 10 seeds the unseen ratio at the defaults reads anywhere in [0.14, 1.7], so it
takes more seeds to decide it (`safegil demo --seeds 100 --demos 8`, about 16 min on 2 cores).

    .venv/bin/python benchmarks/demo_targets.py out/demo/results.json [--draws 10000]
"""
from __future__ import annotations

import argparse
import json
import sys

import numpy as np

from crazy_safegil.demo.config import EVAL_SCENES, UNSEEN
from crazy_safegil.study.stats import mean_ci

METHODS = ("bc", "safegil", "bc+filter")


def per_seed(runs: list[dict], demos: int, key: str = "collision_rate") -> dict:
    """method -> course -> [rate per seed, in seed order]."""
    out: dict = {}
    for r in runs:
        if r["demos"] == demos:
            out.setdefault(r["method"], {}).setdefault(r["course"], {})[r["seed"]] = r[key]
    return {m: {c: [v[s] for s in sorted(v)] for c, v in cs.items()} for m, cs in out.items()}


def ratio_interval(a, b, draws: int, seed: int = 0) -> tuple[float, float, float]:
    """mean(a) / mean(b) and its 95 % bootstrap interval, a and b resampled apart."""
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    rng = np.random.default_rng(seed)
    boot = []
    for _ in range(draws):
        j, i = rng.integers(0, len(b), len(b)), rng.integers(0, len(a), len(a))
        boot.append(a[i].mean() / max(b[j].mean(), 1e-12))
    lo, hi = np.percentile(boot, [2.5, 97.5])
    return float(a.mean() / max(b.mean(), 1e-12)), float(lo), float(hi)


def _pct(values) -> str:
    m, lo, hi = mean_ci(values)
    return f"{100 * m:.1f} [{100 * max(lo, 0.0):.1f}, {100 * min(hi, 1.0):.1f}]"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("results", help="results.json of `safegil demo`")
    ap.add_argument("--draws", type=int, default=10_000, help="bootstrap draws for the ratio")
    args = ap.parse_args(argv)
    try:
        runs = json.loads(open(args.results).read())["runs"]
        demos = max(r["demos"] for r in runs)
    except (OSError, ValueError, KeyError, TypeError) as exc:
        print(f"error: {args.results} is not a demo results.json ({exc}); run `safegil demo` first", file=sys.stderr)
        return 2
    col, goal = per_seed(runs, demos), per_seed(runs, demos, "goal_rate")
    seeds = len(col["safegil"][EVAL_SCENES[0]])
    print(f"{args.results}: {demos} demonstrations per training scene, {seeds} seeds")
    print("method     " + "".join(f"{c:>24s}" for c in EVAL_SCENES))
    for m in METHODS:
        print(f"{m:10s} " + "".join(f"{_pct(col[m][c]):>24s}" for c in EVAL_SCENES) + "  collisions %")
        print(f"{'':10s} " + "".join(f"{100 * np.mean(goal[m][c]):>24.1f}" for c in EVAL_SCENES) + "  goal %")

    def unseen(m):
        return np.mean([col[m][c] for c in UNSEEN], axis=0)

    r, lo, hi = ratio_interval(unseen("safegil"), unseen("bc"), args.draws)
    sg_max = max(np.mean(col["safegil"][c]) for c in EVAL_SCENES)
    gap = max(np.mean(goal["bc"][c]) - np.mean(goal["safegil"][c]) for c in EVAL_SCENES)
    filt = max(np.mean(col["bc+filter"][c]) for c in EVAL_SCENES)
    checks = [
        (f"SAFE-GIL <= 10 % on every course: highest {100 * sg_max:.1f} %", sg_max <= 0.10),
        (f"SAFE-GIL <= 1/3 of BC on the unseen courses: {100 * unseen('safegil').mean():.1f} vs "
         f"{100 * unseen('bc').mean():.1f} %, ratio {r:.2f} [{lo:.2f}, {hi:.2f}]", r <= 1 / 3),
        (f"SAFE-GIL goal rate >= BC's - 10 points: largest gap {100 * gap:.1f} points", gap <= 0.10),
        (f"BC + filter <= 5 %: highest {100 * filt:.1f} %", filt <= 0.05),
    ]
    for text, ok in checks:
        print(f"{'holds' if ok else 'FAILS'}: {text}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
