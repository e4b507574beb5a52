"""How the demo's flights end on one course: where the collisions and the time-outs are.

For every pilot, BC and SAFE-GIL at the table's demonstration count fly the course again from the
demo's cache (the same exported C policies, the same starts: the flights of the demo, with their
trajectories kept), and each flight's ending is put in one class:

- goal: stopped in the goal box (course.geometry.reached_goal);
- crash on a cylinder before / after x = 2.3 m (the first or the second row of the w22-like
  courses), crash on a wall (the far wall behind the goal or a side wall);
- time-out in the goal box without holding still, time-out short of the box (x < its near edge),
  time-out beside or past it.

It tells a task-definition loss (flights that reach the box but do not stop) from a perception or
data one (collisions on the rows).

    .venv/bin/python benchmarks/demo_endings.py --cache cache/demo [--course w22c]
        [--pilot-seed-base 0 --eval-seed-base 10000] [--json OUT]
"""
from __future__ import annotations

import argparse
import json
import sys
from collections import Counter
from dataclasses import replace
from pathlib import Path

import numpy as np

from crazy_safegil.course.geometry import in_goal_at
from crazy_safegil.course.scene import load_scene
from crazy_safegil.demo import stages
from crazy_safegil.demo.config import TRAIN_SCENES, DemoConfig
from crazy_safegil.export.evaluate import fly_batch_many
from crazy_safegil.export.onboard import OnboardPolicyApp

ROW_SPLIT_M = 2.3


def classify(outcome: str, kind, xy_end, scene) -> str:
    x, y = float(xy_end[0]), float(xy_end[1])
    if outcome == "goal":
        return "goal"
    if outcome == "crash":
        if kind == "cylinder":
            return "crash: first row" if x < ROW_SPLIT_M else "crash: second row"
        return f"crash: {kind}"
    if in_goal_at(x, y, scene):
        return "time-out: in the box, not stopped"
    return "time-out: short of the box" if x < scene.goal_lo_m[0] else "time-out: beside or past the box"


def endings(cfg: DemoConfig, cache: Path, course: str) -> dict:
    """{pilot: {method: Counter of classes}} for the course, flown as the demo flies it."""
    scene = load_scene(course)
    guidance = {s: stages.guidance_for(s, cfg, cache, stages.Progress(None)) for s in TRAIN_SCENES}
    out: dict = {}
    for p in cfg.pilot_seeds():
        out[p] = {}
        for method, dmax in (("bc", 0.0), ("safegil", cfg.dmax)):
            data = [stages.collect(s, dmax, p, guidance[s], cfg, cache) for s in TRAIN_SCENES]
            runs = stages.train_many([(data, cfg.table_demos, s) for s in range(cfg.seeds)], cfg, cache, 1)
            apps = [OnboardPolicyApp(stages.export(r, cache), scene.flight_height_m) for r in runs]
            res = fly_batch_many(apps, scene, cfg.trials, cfg.eval_seed_base, cfg.max_time_s, keep_xy=True)
            c: Counter = Counter()
            short = []
            for r in res:
                for i, (o, k) in enumerate(zip(r.outcome, r.crash_kind)):
                    what = classify(o, k, r.xy[-1, i], scene)
                    c[what] += 1
                    if what == "time-out: short of the box":
                        short.append(r.xy[-1, i])
            out[p][method] = dict(c)
            if short:       # where the flights that never arrived hover at the end (m)
                q = np.percentile(np.array(short), [25, 50, 75], axis=0)
                out[p][method]["short_end_xy_quartiles_m"] = np.round(q, 2).tolist()
            print(f"pilot {p} {method}: " + ", ".join(f"{k} {v}" for k, v in sorted(out[p][method].items())),
                  file=sys.stderr, flush=True)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--cache", default="cache/demo", help="the demo's cache (default: make demo's)")
    ap.add_argument("--course", default="w22c", help="the course to fly (default w22c)")
    d = DemoConfig()
    ap.add_argument("--pilot-seed-base", type=int, default=d.pilot_seed_base, help="as `safegil demo`'s")
    ap.add_argument("--eval-seed-base", type=int, default=d.eval_seed_base, help="as `safegil demo`'s")
    ap.add_argument("--json", default=None, help="also write the counts here")
    a = ap.parse_args()
    cfg = replace(d, pilot_seed_base=a.pilot_seed_base, eval_seed_base=a.eval_seed_base)
    res = endings(cfg, Path(a.cache), a.course)
    classes = sorted({k for by in res.values() for c in by.values() for k in c if not k.startswith("short_")})
    print(f"{a.course}, {cfg.table_demos} demonstrations, {cfg.seeds} seeds x {cfg.trials} flights per pilot; "
          f"flights per ending")
    print("| pilot | method | " + " | ".join(classes) + " |")
    print("|---|---|" + "---|" * len(classes))
    for p, by in res.items():
        for m, c in by.items():
            print(f"| {p} | {m} | " + " | ".join(str(c.get(k, 0)) for k in classes) + " |")
    for m in ("bc", "safegil"):
        tot = Counter()
        for by in res.values():
            tot.update({k: v for k, v in by[m].items() if k in classes})
        print(f"| all | {m} | " + " | ".join(str(tot.get(k, 0)) for k in classes) + " |")
    if a.json:
        Path(a.json).write_text(json.dumps({str(p): by for p, by in res.items()}, indent=1))


if __name__ == "__main__":
    main()
