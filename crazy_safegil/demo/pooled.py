"""Statistics pooled over pilots: the demo's headline treats the pilot as a random factor.

A run is one policy (pilot, method, demonstrations, training seed) flown on one course; its rate
is a fraction of the cell's evaluation flights. Pilots and the seeds within a pilot are nested
random factors: a pilot's demonstrations are one draw of the people who could have flown them,
and each seed is one draw of the training runs on that pilot's data. So every interval here is a
nested bootstrap: resample the pilots with replacement, then the seeds within each drawn pilot,
and recompute the statistic (the pilots' seeds are paired across methods and courses: seed s of
pilot p is resampled together everywhere, so a difference keeps its pairing by pilot and seed).

The pooled value of a cell is the mean over pilots of each pilot's mean over its seeds (every
pilot counts the same); with the same seeds per pilot that is the mean of all its runs.

The reading (`verdict`) was fixed before any result was seen (docs/results.md): SAFE-GIL is
"ahead" on a course when the 95 % interval of its paired collision-rate difference to BC lies
below 0, "behind" when it lies above 0, and otherwise the data "cannot tell"; for the unseen
ratio, below 1, above 1, or containing 1.
"""
from __future__ import annotations

import math

import numpy as np

LEVEL = 0.95
REPLICATES = 4000
BOOTSTRAP_SEED = 0          # the resampling is seeded: the same runs give the same intervals


def rate_array(runs: list[dict], method: str, course: str, demos: int, metric: str = "collision_rate",
               pilots: list | None = None, seeds: list | None = None, dmax: float | None = None) -> np.ndarray:
    """[pilots, seeds] of one cell's metric, pilots and seeds in sorted order (or the given ones).
    KeyError when a (pilot, seed) of the grid has no run: the design is crossed, so a gap is a bug."""
    rows = [r for r in runs if r["method"] == method and r["course"] == course and r["demos"] == demos
            and (dmax is None or r.get("dmax") == dmax)]
    pilots = sorted({r["pilot"] for r in rows}) if pilots is None else pilots
    seeds = sorted({r["seed"] for r in rows}) if seeds is None else seeds
    by = {(r["pilot"], r["seed"]): r[metric] for r in rows}
    return np.array([[by[(p, s)] for s in seeds] for p in pilots], dtype=np.float64)


def pooled_mean(a: np.ndarray) -> float:
    """The mean over pilots (rows) of each pilot's mean over its seeds (columns)."""
    return float(np.nanmean(np.nanmean(a, axis=1)))


def resample_indices(n_pilots: int, n_seeds: int, replicates: int = REPLICATES,
                     seed: int = BOOTSTRAP_SEED) -> tuple[np.ndarray, np.ndarray]:
    """(pilot index [R, P], seed index [R, P, S]) of a nested bootstrap: pilots drawn with
    replacement, then seeds with replacement within each drawn pilot."""
    rng = np.random.default_rng(seed)
    ip = rng.integers(0, n_pilots, (replicates, n_pilots))
    js = rng.integers(0, n_seeds, (replicates, n_pilots, n_seeds))
    return ip, js


def resampled_means(a: np.ndarray, idx) -> np.ndarray:
    """The pooled mean of `a` [P, S] in each bootstrap replicate of `idx` (resample_indices): [R]."""
    ip, js = idx
    return a[ip[:, :, None], js].mean(axis=(1, 2))


def interval(samples: np.ndarray, level: float = LEVEL) -> tuple[float, float]:
    """The percentile interval of bootstrap replicates (NaN replicates left out; NaN, NaN if all are)."""
    s = np.asarray(samples, np.float64)
    s = s[~np.isnan(s)]
    if not s.size:
        return float("nan"), float("nan")
    q = (1 - level) / 2
    return float(np.quantile(s, q)), float(np.quantile(s, 1 - q))


def cell(a: np.ndarray, idx=None) -> dict:
    """One cell pooled over pilots: its mean, the nested-bootstrap interval and each pilot's mean."""
    idx = idx if idx is not None else resample_indices(*a.shape)
    lo, hi = interval(resampled_means(a, idx))
    return {"mean": pooled_mean(a), "lo": lo, "hi": hi, "per_pilot": [float(v) for v in a.mean(axis=1)]}


def paired_difference(a: np.ndarray, b: np.ndarray, idx=None) -> dict:
    """a - b pooled (a and b [P, S], paired by pilot and seed), with its nested-bootstrap interval."""
    if a.shape != b.shape:
        raise ValueError(f"paired cells need the same pilots and seeds, got {a.shape} and {b.shape}")
    idx = idx if idx is not None else resample_indices(*a.shape)
    lo, hi = interval(resampled_means(a - b, idx))
    return {"mean": pooled_mean(a) - pooled_mean(b), "lo": lo, "hi": hi,
            "per_pilot": [float(v) for v in (a - b).mean(axis=1)]}


def ratio_of_means(num: list[np.ndarray], den: list[np.ndarray], idx=None) -> dict:
    """(mean of the num cells) / (mean of the den cells), e.g. SAFE-GIL's unseen collision rate over
    BC's, every cell [P, S] resampled with the same indices. A replicate whose denominator is 0 is
    inf when its numerator is not (NaN when both are 0, left out of the interval)."""
    idx = idx if idx is not None else resample_indices(*num[0].shape)
    n = np.mean([resampled_means(a, idx) for a in num], axis=0)
    d = np.mean([resampled_means(a, idx) for a in den], axis=0)
    nm, dm = np.mean([pooled_mean(a) for a in num]), np.mean([pooled_mean(a) for a in den])
    with np.errstate(divide="ignore", invalid="ignore"):
        lo, hi = interval(n / d)
        point = float(nm / dm)
    return {"mean": point, "lo": lo, "hi": hi, "numerator": float(nm), "denominator": float(dm)}


def verdict(lo: float, hi: float, null: float = 0.0) -> str:
    """'ahead' (SAFE-GIL fewer collisions: the interval is below `null`), 'behind' (above it), or
    'cannot tell' (it contains `null`, or there is no interval: NaN, or infinite at both ends, as a
    ratio whose denominator was 0 in every replicate)."""
    if math.isnan(lo) or math.isnan(hi) or (math.isinf(lo) and math.isinf(hi)):
        return "cannot tell"
    if hi < null:
        return "ahead"
    if lo > null:
        return "behind"
    return "cannot tell"


def reading(runs: list[dict], courses: tuple[str, ...], unseen: tuple[str, ...], demos: int,
            a: str = "safegil", b: str = "bc") -> dict:
    """The headline in numbers: per course the paired a - b collision-rate difference with its
    interval and verdict, and the unseen ratio a / b with its interval and verdict."""
    first = rate_array(runs, a, courses[0], demos)
    idx = resample_indices(*first.shape)
    out = {"demos": demos, "courses": {}, "level": LEVEL, "replicates": REPLICATES}
    for c in courses:
        d = paired_difference(rate_array(runs, a, c, demos), rate_array(runs, b, c, demos), idx)
        out["courses"][c] = {**d, "verdict": verdict(d["lo"], d["hi"])}
    r = ratio_of_means([rate_array(runs, a, c, demos) for c in unseen], [rate_array(runs, b, c, demos) for c in unseen],
                       idx)
    out["unseen_ratio"] = {**r, "verdict": verdict(r["lo"], r["hi"], 1.0)}
    return out


def sentence(read: dict, a_label: str = "SAFE-GIL", b_label: str = "BC") -> str:
    """The reading in words, one clause per course and one for the unseen ratio."""
    words = {"ahead": f"{a_label} is ahead of {b_label}", "behind": f"{a_label} is behind {b_label}",
             "cannot tell": "the data cannot tell them apart"}
    parts = []
    for c, d in read["courses"].items():
        parts.append(f"on {c}, {words[d['verdict']]} ({100 * d['mean']:+.1f} points, "
                     f"[{100 * d['lo']:+.1f}, {100 * d['hi']:+.1f}])")
    r = read["unseen_ratio"]
    rtxt = "undefined (no collisions)" if math.isnan(r["mean"]) else f"{r['mean']:.2f} [{r['lo']:.2f}, {r['hi']:.2f}]"
    parts.append(f"on the unseen courses together, {words[r['verdict']]} (collision-rate ratio {rtxt})")
    return (f"At {read['demos']} demonstrations per training scene, pooled over pilots and seeds "
            f"(95 % nested bootstrap): " + "; ".join(parts) + ".")


def _time_to_goal(runs: list[dict], method: str, course: str, demos: int):
    """The median over the cell's runs of each run's median time to the goal (s); None if none got there."""
    t = [r["time_to_goal_s"] for r in runs if r["method"] == method and r["course"] == course
         and r["demos"] == demos and r["time_to_goal_s"] is not None]
    return float(np.median(t)) if t else None


def summary(runs: list[dict], cfg) -> dict:
    """Everything the report states, from the runs (a DemoConfig gives the design): the table at
    cfg.table_demos (collision and goal rate per method and course, pooled, with each pilot's mean,
    and the time to goal), the reading, the curve (the unseen mean at every count), the dmax sweep."""
    from crazy_safegil.demo.config import EVAL_SCENES, METHOD_IDS, UNSEEN

    k = cfg.table_demos
    methods = [m for m in METHOD_IDS.values() if any(r["method"] == m for r in runs)]
    main = {"bc": 0.0, "safegil": cfg.dmax, "bc+filter": 0.0}
    # Each method at its own dmax (SAFE-GIL at the demo's); the other dmax are the sweep's.
    main_runs = [r for r in runs if r.get("dmax") == main[r["method"]]]
    idx = resample_indices(*rate_array(main_runs, methods[0], EVAL_SCENES[0], k).shape)
    out: dict = {"demos": k, "pilots": sorted({r["pilot"] for r in runs}), "table": {}}
    for metric in ("collision_rate", "goal_rate"):
        out["table"][metric] = {m: {c: cell(rate_array(main_runs, m, c, k, metric), idx) for c in EVAL_SCENES}
                                for m in methods}
    out["time_to_goal_s"] = {m: {c: _time_to_goal(main_runs, m, c, k) for c in EVAL_SCENES} for m in methods}
    out["reading"] = reading(main_runs, EVAL_SCENES, UNSEEN, k)
    out["reading"]["sentence"] = sentence(out["reading"])
    out["goal_difference"] = {c: paired_difference(rate_array(main_runs, "safegil", c, k, "goal_rate"),
                                                   rate_array(main_runs, "bc", c, k, "goal_rate"), idx)
                              for c in EVAL_SCENES}
    out["curve"] = {}
    for m in ("bc", "safegil"):
        out["curve"][m] = {}
        for kk in cfg.demos:
            unseen = np.mean([rate_array(main_runs, m, c, kk) for c in UNSEEN], axis=0)
            out["curve"][m][kk] = cell(unseen, idx)
    out["sweep"] = {}
    for d in sorted(set(cfg.dmax_sweep)):
        out["sweep"][d] = {c: cell(rate_array(runs, "safegil", c, k, dmax=d), idx) for c in EVAL_SCENES}
        out["sweep"][d]["goal"] = {c: cell(rate_array(runs, "safegil", c, k, "goal_rate", dmax=d), idx)
                                   for c in EVAL_SCENES}
    return out
