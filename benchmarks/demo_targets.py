"""The demo's results against issue 31's targets, with the pooled intervals that decide them.

Reads the results.json that `safegil demo --out DIR` writes and recomputes, from its runs, the
tables pooled over pilots at the table's demonstration count (crazy_safegil.demo.pooled: the mean
over pilots of each pilot's mean over seeds, a nested bootstrap over pilots then seeds), then the
targets:

- on the unseen courses, SAFE-GIL's pooled collision rate is at most half of BC's, and the upper
  end of the ratio's interval is below 1;
- SAFE-GIL collides at most 10 % on every course;
- SAFE-GIL's goal rate is within 10 points of BC's on every course;
- BC + filter collides at most 5 % on every course.

    .venv/bin/python benchmarks/demo_targets.py out/demo/results.json
"""
from __future__ import annotations

import argparse
import json
import sys
from types import SimpleNamespace

from crazy_safegil.demo import pooled
from crazy_safegil.demo.config import EVAL_SCENES

METHODS = ("bc", "safegil", "bc+filter")


def targets(summary: dict) -> list[tuple[str, bool]]:
    """(text, holds) of each target, from pooled.summary."""
    col, goal = summary["table"]["collision_rate"], summary["table"]["goal_rate"]
    r = summary["reading"]["unseen_ratio"]
    sg_max = max(col["safegil"][c]["mean"] for c in EVAL_SCENES)
    gap = max(goal["bc"][c]["mean"] - goal["safegil"][c]["mean"] for c in EVAL_SCENES)
    filt = max(col["bc+filter"][c]["mean"] for c in EVAL_SCENES)
    return [
        (f"SAFE-GIL <= 1/2 of BC on the unseen courses, interval below 1: {100 * r['numerator']:.1f} vs "
         f"{100 * r['denominator']:.1f} %, ratio {r['mean']:.2f} [{r['lo']:.2f}, {r['hi']:.2f}]",
         bool(r["mean"] <= 0.5 and r["hi"] < 1)),
        (f"SAFE-GIL <= 10 % on every course: highest {100 * sg_max:.1f} %", sg_max <= 0.10),
        (f"SAFE-GIL goal rate within 10 points of BC's: largest shortfall {100 * gap:.1f} points", gap <= 0.10),
        (f"BC + filter <= 5 %: highest {100 * filt:.1f} %", filt <= 0.05),
    ]


def _cell(c: dict) -> str:
    return f"{100 * c['mean']:.1f} [{100 * max(c['lo'], 0.0):.1f}, {100 * min(c['hi'], 1.0):.1f}]"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("results", help="results.json of `safegil demo`")
    args = ap.parse_args(argv)
    try:
        body = json.loads(open(args.results).read())
        runs, c = body["runs"], body["config"]
        cfg = SimpleNamespace(table_demos=c["table_demos"], demos=tuple(c["demos"]), dmax=c["dmax"],
                              dmax_sweep=tuple(c.get("dmax_sweep") or ()))
        summary = pooled.summary(runs, cfg)
    except (OSError, ValueError, KeyError, TypeError, IndexError) as exc:
        print(f"error: {args.results} is not a demo results.json with pilots ({exc!r}); run `safegil demo` first",
              file=sys.stderr)
        return 2
    n_pilots, n_seeds = len(summary["pilots"]), len({r["seed"] for r in runs})
    print(f"{args.results}: {cfg.table_demos} demonstrations per training scene, {n_pilots} pilots x {n_seeds} seeds")
    print("method     " + "".join(f"{x:>22s}" for x in EVAL_SCENES))
    for m in METHODS:
        for metric, unit in (("collision_rate", "collisions %"), ("goal_rate", "goal %")):
            cells = summary["table"][metric][m]
            name = m if metric == "collision_rate" else ""
            print(f"{name:10s} " + "".join(f"{_cell(cells[x]):>22s}" for x in EVAL_SCENES) + f"  {unit}")
    print(summary["reading"]["sentence"])
    for text, ok in targets(summary):
        print(f"{'holds' if ok else 'FAILS'}: {text}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
