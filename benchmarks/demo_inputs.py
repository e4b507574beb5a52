"""What holds the demo's policies back on the unseen courses: their inputs or their data.

The demo's policies see y, vx, vy, the 8-zone ToF row and its 4 s memory (dataset.tofmemory). The
row looks 45 deg ahead, so a cylinder the drone passes is known only through the memory of where
the row saw it. This benchmark trains each method on the demo's own demonstrations (the demo's
stages and cache: the same pilot, guidance, collections, training settings and evaluation starts)
twice, and flies both:

- `memory`: the default inputs, as `safegil demo` trains them (torch; the demo flies the same
  networks as generated C, which gives the same flights);
- `privileged`: the memory's three inputs replaced by what a perfect map would give: the
  clearance (m) from the state estimate's (x, y) to the nearest cylinder's surface, and the unit
  vector (world frame) towards that cylinder's centre. No drone has this input; it exists here
  only to tell perception from data;
- `position`: the default inputs and the state estimate's x (m): the policy knows how far along
  the course it is, so it can tell the goal box (where the pilot stops) from a cylinder ahead.

Nothing else differs, so if a method's collisions fall with the privileged input, its data held the
recoveries and its inputs could not tell it when to use them; if they stay, the data lacks them.

    .venv/bin/python benchmarks/demo_inputs.py [--cache DIR] [--pilot-seed-base N] [--eval-seed-base N]
                                               [--seeds 10] [--json OUT]

One pilot: --pilot-seed-base N is that pilot's seed (the demo's pilot p of base B is B + 1000 p),
trained at the demo's table count (5 demonstrations per training scene). A cache from `make demo`
(cache/demo) skips the guidance and collection stages; a cold one builds them first (about 2 min).
With make demo's cache, 3-4 min on 2 cores.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from crazy_safegil.course.geometry import cylinder_arrays
from crazy_safegil.course.scene import Scene, load_scene
from crazy_safegil.dataset.observation import SOURCES
from crazy_safegil.dataset.tofmemory import FEATURES as MEMORY_NAMES
from crazy_safegil.demo import stages
from crazy_safegil.demo.config import EVAL_SCENES, TRAIN_SCENES, DemoConfig
from crazy_safegil.export.evaluate import fly_batch_many
from crazy_safegil.export.onboard import TorchPolicyApp
from crazy_safegil.study.stats import mean_ci
from crazy_safegil.train.policy import fit_many, load_demonstrations

MEMORY_COLUMNS = [SOURCES.index(f) for f in MEMORY_NAMES]
_X, _Y = SOURCES.index("x"), SOURCES.index("y")
INPUTS = ("memory", "privileged", "position")


def privileged_memory(x_m: np.ndarray, y_m: np.ndarray, scene: Scene) -> np.ndarray:
    """[N, 3] in the memory's layout (seen_m, seen_ux, seen_uy): clearance to the nearest cylinder's
    surface (m, at most the memory's 4 m) and the unit vector towards its centre."""
    c, r = cylinder_arrays(scene)
    dx = c[None, :, 0] - np.asarray(x_m, np.float64)[:, None]
    dy = c[None, :, 1] - np.asarray(y_m, np.float64)[:, None]
    dist = np.hypot(dx, dy)
    j = dist.argmin(1)
    k = np.arange(len(j))
    d = np.maximum(dist[k, j], 1e-6)
    return np.stack([np.minimum(d - r[j], 4.0), dx[k, j] / d, dy[k, j] / d], 1).astype(np.float32)


class PrivilegedPolicyApp(TorchPolicyApp):
    """A trained torch policy whose memory inputs are privileged_memory of the course it flies."""
    name = "torch-privileged"

    def __init__(self, model, features, scene: Scene):
        super().__init__(model, features, scene.flight_height_m)
        self.scene = scene

    def sources(self, inputs):
        raw = super().sources(inputs)
        raw[:, MEMORY_COLUMNS] = privileged_memory(raw[:, _X], raw[:, _Y], self.scene)
        return raw


def demonstrations(method: str, cfg: DemoConfig, cache: Path, progress: stages.Progress, privileged: bool):
    """The demo's training data of one method and pilot (the table's demonstration count), as training sees it."""
    guided = method == "safegil"
    dirs = [stages.collect(s, cfg.dmax if guided else 0.0, cfg.pilot_seed_base,
                           stages.guidance_for(s, cfg, cache, progress), cfg, cache, progress) for s in TRAIN_SCENES]
    demos = load_demonstrations([str(d) for d in dirs], max_episodes=cfg.table_demos)
    if privileged:
        scenes = {s: load_scene(s) for s in TRAIN_SCENES}
        for gid, ep in enumerate(demos.episodes):
            m = demos.episode == gid
            demos.raw[np.ix_(m, MEMORY_COLUMNS)] = privileged_memory(demos.raw[m, _X], demos.raw[m, _Y],
                                                                     scenes[ep["scene"]])
    return demos


def run(cfg: DemoConfig, cache: Path, methods=("bc", "safegil"), inputs=INPUTS, courses=EVAL_SCENES) -> dict:
    """{method: {input: {course: {"collision": [per seed], "goal": [per seed]}}}}"""
    progress = stages.Progress()
    out: dict = {}
    for method in methods:
        for inp in inputs:
            demos = demonstrations(method, cfg, cache, progress, inp == "privileged")
            tcfgs = [stages.train_config(cfg, s) for s in range(cfg.seeds)]
            if inp == "position":           # the default inputs and x: where along the course the drone is
                tcfgs = [replace(t, features=("x", *t.features)) for t in tcfgs]
            tcfg = tcfgs[0]
            models = [m.eval() for m, _ in fit_many([demos] * len(tcfgs), tcfgs, progress=None)]
            cell = out.setdefault(method, {}).setdefault(inp, {})
            for course in courses:
                scene = load_scene(course)
                apps = [PrivilegedPolicyApp(m, tcfg.features, scene) if inp == "privileged"
                        else TorchPolicyApp(m, tcfg.features, scene.flight_height_m) for m in models]
                res = fly_batch_many(apps, scene, cfg.trials, cfg.eval_seed_base, cfg.max_time_s)
                cell[course] = {"collision": [r.rate("crash") for r in res], "goal": [r.rate("goal") for r in res]}
            print(f"{method} {inp}: " + "  ".join(f"{c} {100 * np.mean(v['collision']):.0f}%"
                                                  for c, v in cell.items()), file=sys.stderr, flush=True)
    return out


def table(res: dict) -> str:
    """Markdown: collision and goal rate (mean over seeds, 95 % t-interval) per method, input, course."""
    def pct(v):
        m, lo, hi = mean_ci(v)
        return f"{100 * m:.0f} [{100 * max(lo, 0.0):.0f}, {100 * min(hi, 1.0):.0f}]"   # a rate's bounds
    courses = [c for c in EVAL_SCENES if c in next(iter(next(iter(res.values())).values()))]
    cols = " | ".join(f"{c} collision | {c} goal" for c in courses)
    head = f"| method | input | {cols} |"
    rows = [head, "|" + "---|" * (2 + 2 * len(courses))]
    for method, by_input in res.items():
        for inp, cell in by_input.items():
            rows.append(f"| {method} | {inp} | " + " | ".join(f"{pct(cell[c]['collision'])} | {pct(cell[c]['goal'])}"
                                                             for c in courses) + " |")
    return "\n".join(rows)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--cache", default="cache/demo", help="the demo's cache (default: make demo's)")
    d = DemoConfig()
    ap.add_argument("--pilot-seed-base", type=int, default=d.pilot_seed_base)
    ap.add_argument("--eval-seed-base", type=int, default=d.eval_seed_base)
    ap.add_argument("--seeds", type=int, default=d.seeds)
    ap.add_argument("--json", default=None, help="also write the per-seed rates here")
    ap.add_argument("--inputs", default=",".join(INPUTS), help=f"which inputs (default {','.join(INPUTS)})")
    ap.add_argument("--courses", default=",".join(EVAL_SCENES), help="which courses to fly (default all)")
    a = ap.parse_args()
    cfg = replace(d, pilot_seed_base=a.pilot_seed_base, eval_seed_base=a.eval_seed_base, seeds=a.seeds)
    t0 = time.perf_counter()
    res = run(cfg, Path(a.cache), inputs=tuple(a.inputs.split(",")), courses=tuple(a.courses.split(",")))
    print(f"pilot {cfg.pilot_seed_base}, eval seed base {cfg.eval_seed_base}, {cfg.seeds} seeds x {cfg.trials} "
          f"flights, {cfg.table_demos} demonstrations per training scene; {time.perf_counter() - t0:.0f} s")
    print(table(res))
    if a.json:
        Path(a.json).parent.mkdir(parents=True, exist_ok=True)
        Path(a.json).write_text(json.dumps({"config": {"pilot_seed_base": cfg.pilot_seed_base,
                                                       "eval_seed_base": cfg.eval_seed_base, "seeds": cfg.seeds,
                                                       "trials": cfg.trials}, "rates": res}, indent=1))


if __name__ == "__main__":
    main()
