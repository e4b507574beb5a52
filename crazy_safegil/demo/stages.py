"""The demo's stages, each cached under `cache/demo/` by a hash of everything it depends on, so a
rerun after a change recomputes only what changed (order and what each does: demo/__init__.py).
"""
from __future__ import annotations

import functools
import hashlib
import json
import shutil
import sys
import time
from collections import Counter
from dataclasses import asdict, replace
from pathlib import Path

import numpy as np

from crazy_safegil import __version__
from crazy_safegil.demo import report
from crazy_safegil.demo.config import EVAL_SCENES, TRAIN_SCENES, UNSEEN, DemoConfig, DemoResult
from crazy_safegil.files import atomic_write_bytes
from crazy_safegil.study.backends import execution, map_tasks

# Policies flown side by side in one evaluation batch: one simulator step for all their drones
# pays numpy's per-call overhead once instead of once per policy. More per batch would only
# lengthen the tasks the pool shares out (a course's cells would no longer split over 2 cores).
BATCH_POLICIES = 40


def firmware_checkout(cfg: DemoConfig) -> str | None:
    """The checkout whose loops fly: cfg.firmware, else $CRAZY_SAFEGIL_FIRMWARE (which sim:// and the
    batched evaluator would read anyway), else None (the Python models)."""
    from crazy_safegil.sim.fwloop import checkout_or_env

    return checkout_or_env(cfg.firmware)


def sim_loops(cfg: DemoConfig) -> str:
    """Which flight code the demo flies: "python", or "firmware <commit>[-dirty-<hash>]" (in the collect
    and evaluate cache keys, so results of the two never mix, and in results.json's config.sim)."""
    checkout = firmware_checkout(cfg)
    return "python" if checkout is None else _firmware_loops(checkout)


@functools.lru_cache(maxsize=None)
def _firmware_loops(checkout: str) -> str:
    from crazy_safegil.errors import UserError
    from crazy_safegil.sim import fwbindings
    from crazy_safegil.sim.errors import SimError

    try:
        folder = fwbindings.check_checkout(checkout)
        fwbindings.build(folder)       # once, here, rather than by each worker
        return f"firmware {fwbindings.checkout_key(folder)}"
    except SimError as exc:
        raise UserError(str(exc)) from None


def _key(*parts) -> str:
    return hashlib.sha256(json.dumps(parts, sort_keys=True, default=str).encode()).hexdigest()[:16]


class Progress:
    """One line per stage on stderr, with the time each took (also kept for the benchmark)."""

    def __init__(self, stream=sys.stderr):
        self.stream, self.times, self._t = stream, {}, None

    def stage(self, name: str):
        self._finish()
        self._name, self._t = name, time.perf_counter()
        if self.stream:
            print(f"[{name}] ...", file=self.stream, flush=True)

    def note(self, text: str):
        if self.stream:
            print(f"  {text}", file=self.stream, flush=True)

    def _finish(self):
        if self._t is not None:
            self.times[self._name] = self.times.get(self._name, 0.0) + time.perf_counter() - self._t
            self._t = None

    def done(self):
        self._finish()


def _cached_json(path: Path):
    """A cache entry's JSON, or None when it is missing or damaged (then the stage runs again)."""
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return None


# ---------------------------------------------------------------------------- stages
def guidance_for(scene_name: str, cfg: DemoConfig, cache: Path, progress: Progress) -> Path:
    from crazy_safegil.course.scene import load_scene
    from crazy_safegil.guidance import build, distill, problem

    gcfg = problem.GuidanceConfig(cell_m=cfg.guidance_cell_m, v_points=cfg.guidance_v_points)
    dcfg = distill.DistillConfig(samples=cfg.guidance_samples, epochs=cfg.guidance_epochs, batch=cfg.guidance_batch,
                                 eval_samples=cfg.guidance_eval_samples)
    scene = load_scene(scene_name)
    out = cache / "guidance" / f"{scene_name}-{_key(problem.problem_hash(scene, gcfg), dcfg.to_dict())}"
    if not (out / "guidance.json").is_file():
        progress.note(f"building guidance for {scene_name} (grid {problem.grid(scene, gcfg).shape})")
    build.build(scene, out, gcfg, dcfg, replace(build.SOLVER, compile=cfg.guidance_compile,
                                                horizon=cfg.guidance_horizon_s), grid_cache=cache / "grids")
    return out


def _collect_key(scene_name: str, k: int, dmax: float, pilot: int, build_key: str, style, cfg: DemoConfig) -> str:
    loops = sim_loops(cfg)
    return _key("collect", __version__, scene_name, k, dmax, pilot, build_key, asdict(style), "goal-stop",
                *([] if loops == "python" else [loops]))


def collect(scene_name: str, dmax: float, pilot: int, guidance_dir: Path, cfg: DemoConfig, cache: Path,
            progress: Progress | None = None) -> Path:
    """K scripted demonstrations of one scene by one pilot (its seed: PilotStyle.drawn and the first
    episode seed) over sim:// (cflib, lockstep), guided with this dmax (SAFE-GIL) or not (0: BC's
    data), recorded by `safegil fly`'s own function (teleop.session.fly)."""
    from crazy_safegil.course.scene import load_scene
    from crazy_safegil.dataset.store import DatasetError, is_dataset, read_info
    from crazy_safegil.teleop.app import FlyConfig
    from crazy_safegil.teleop.pilots import make_pilot
    from crazy_safegil.teleop.scripted import PilotStyle
    from crazy_safegil.teleop.session import fly

    k = max(cfg.demos)
    guided = dmax > 0
    style = PilotStyle.drawn(pilot)
    meta = json.loads((guidance_dir / "guidance.json").read_text())
    # The pilot's style is part of what it flies (a changed route is a new dataset).
    key = _collect_key(scene_name, k, dmax, pilot, meta["build_key"], style, cfg)
    tag = f"safegil{dmax:g}" if guided else "bc"
    out = cache / "collect" / f"{scene_name}-p{pilot}-{tag}-{key}"
    try:
        if is_dataset(out) and read_info(out)["total_episodes"] >= k:
            return out
    except DatasetError:
        pass                     # a damaged cache entry: collected again below
    shutil.rmtree(out, ignore_errors=True)
    tmp = out.with_name(out.name + ".partial")
    shutil.rmtree(tmp, ignore_errors=True)
    scene = load_scene(scene_name)
    # Unguided flights still carry the model with dmax = 0: V is recorded, nothing is injected.
    fly_cfg = FlyConfig(scene=scene, dmax=dmax, episodes=k, seed=pilot)
    checkout = firmware_checkout(cfg)
    firmware = "" if checkout is None else f"&firmware={checkout}"
    session = fly(f"sim://{scene_name}?seed={pilot}&lockstep=1&id=demo-{key}{firmware}", fly_cfg,
                  make_pilot("scripted", scene, pilot, None, style=style), tmp, guidance=guidance_dir,
                  rrd_path=tmp / "rerun" / "collection.rrd", toc_cache=cache / "toc", forget_sim=True)
    outcomes = [e.outcome for e in session.episodes]
    if progress:
        progress.note(f"collected {scene_name}, pilot {pilot}, {'SAFE-GIL dmax %g' % dmax if guided else 'BC'}: "
                      + ", ".join(f"{o} {outcomes.count(o)}" for o in sorted(set(outcomes))))
    tmp.rename(out)
    return out


def train_config(cfg: DemoConfig, seed: int):
    """The TrainConfig the demo trains each policy with (also benchmarks/demo_inputs.py's)."""
    from crazy_safegil.train.policy import TrainConfig

    tcfg = TrainConfig(hidden=cfg.hidden, epochs=cfg.epochs, seed=seed, val_frac=cfg.val_frac,
                       weight_decay=cfg.weight_decay)
    return replace(tcfg, features=tuple(cfg.features)) if cfg.features else tcfg


def _train_path(datasets: list[Path], demos: int, seed: int, cfg: DemoConfig, cache: Path) -> Path:
    from crazy_safegil.dataset import tofmemory

    # the ToF memory is replayed from the datasets at training: its definition is part of the model
    key = _key("train", __version__, [d.name for d in datasets], demos, asdict(train_config(cfg, seed)),
               tofmemory.definition())
    return cache / "train" / f"k{demos}-s{seed}-{key}"


def _train_batch(jobs_: list[tuple], cfg: DemoConfig, cache: Path) -> None:
    """Train the (datasets, demos, seed) policies together (train.policy.train_runs: one batched model)."""
    from crazy_safegil.train.policy import train_runs

    todo = []
    for ds, k, s in jobs_:
        out = _train_path(ds, k, s, cfg, cache)
        shutil.rmtree(out, ignore_errors=True)       # a damaged cache entry is the demo's own: retrained
        todo.append(([str(d) for d in ds], out, train_config(cfg, s), k))
    train_runs(todo, overwrite=True, progress=None, plot=False)


def train_many(jobs_: list[tuple], cfg: DemoConfig, cache: Path, jobs: int, ray: str | None = None) -> list[Path]:
    """One policy per (datasets, demos, seed): the first `demos` demonstrations of each dataset,
    cached by what it depends on. Those not cached train as `jobs` batched models, one per worker,
    each with a share of the gradient steps (a policy's steps grow with its demonstrations)."""
    paths = [_train_path(ds, k, s, cfg, cache) for ds, k, s in jobs_]
    todo = [j for j, p in zip(jobs_, paths) if _cached_json(p / "config.json") is None]
    if todo:
        shares: list[list] = [[] for _ in range(max(1, min(jobs, len(todo))))]
        load = [0] * len(shares)
        for j in sorted(todo, key=lambda j: -j[1]):       # largest first, to the lightest share
            w = load.index(min(load))
            shares[w].append(j)
            load[w] += j[1]
        map_tasks(_train_batch, [(sh, cfg, cache) for sh in shares], jobs, ray)
    return paths


def export(run: Path, cache: Path) -> Path:
    from crazy_safegil.export.writer import export_run

    out = cache / "export" / run.name
    if not (out / "policy.c").is_file():
        export_run(run, None, out)
    return out


class FilteredApp:
    """BC + the safety filter on board: the policy app's command, unless the attitude-aware filter
    (collect.filter.AttitudeLagFilter on the scene's V(x; 0)) takes over with its backup."""

    def __init__(self, base, safety_filter):
        self.base, self.filter = base, safety_filter
        self.engaged = 0

    def step(self, inputs):
        from crazy_safegil.course import frames
        from crazy_safegil.sim.onboard import AppCommand

        roll, wire_pitch, z, valid = self.base.step(inputs)
        s = np.asarray(inputs.state, dtype=np.float64)      # the stateEstimate log: deg, wire pitch
        state6 = np.stack([s[:, frames.X], s[:, frames.Y], s[:, frames.VX], s[:, frames.VY],
                           s[:, frames.ROLL], frames.user_pitch(s[:, frames.PITCH])], 1)
        u, engaged = self.filter(state6, np.stack([roll, frames.user_pitch(wire_pitch)], 1))
        self.engaged += int(engaged.sum())
        return AppCommand(u[:, 0], frames.wire_pitch(u[:, 1]), z, valid)


def _eval_path(c_dir: Path, scene_name: str, cfg: DemoConfig, cache: Path, filter_guidance: Path | None,
               keep_xy: bool) -> Path:
    loops = sim_loops(cfg)
    key = _key("eval", __version__, c_dir.name, scene_name, cfg.trials, cfg.eval_seed_base, cfg.max_time_s,
               filter_guidance.name if filter_guidance else None, cfg.filter_margin_m, cfg.filter_angle_deg, keep_xy,
               "lag-filter", *([] if loops == "python" else [loops]))
    return cache / "eval" / f"{key}.json"


def _attitude_filter(filter_guidance: Path, scene, cfg: DemoConfig):
    from crazy_safegil.collect.filter import AttitudeLagFilter
    from crazy_safegil.guidance import problem
    from crazy_safegil.guidance.runtime import load_meta
    from crazy_safegil.teleop.session import guidance_model

    model = guidance_model(filter_guidance, scene, cfg.filter_angle_deg)
    gcfg = problem.GuidanceConfig(**load_meta(filter_guidance)["config"])
    return AttitudeLagFilter(model, problem.clearance_fn(scene, gcfg), cfg.filter_margin_m)


def evaluate(scene_name: str, policies: list, cfg: DemoConfig, cache: Path) -> list[dict]:
    """The on-board evaluation of each policy (c_dir, filter_guidance or None, keep_xy) on one course:
    cfg.trials flights from the same starts. Those not cached fly side by side in one batch
    (export.evaluate.fly_batch_many: each gets the flights it would get alone); the filtered ones
    under one filter, which decides for each drone on its own state and command."""
    from crazy_safegil.course.scene import load_scene
    from crazy_safegil.export.evaluate import SideBySide, fly_batch_many
    from crazy_safegil.export.onboard import OnboardPolicyApp

    paths = [_eval_path(c, scene_name, cfg, cache, f, keep) for c, f, keep in policies]
    found = [_cached_json(p) for p in paths]
    todo = [i for i, r in enumerate(found) if r is None]
    if not todo:
        return found
    scene = load_scene(scene_name)
    hover_z = scene.flight_height_m
    plain = [i for i in todo if policies[i][1] is None]
    apps, widths, order = [OnboardPolicyApp(policies[i][0], hover_z) for i in plain], [1] * len(plain), plain
    for g in sorted({policies[i][1] for i in todo} - {None}):
        under = [i for i in todo if policies[i][1] == g]
        bases = SideBySide([OnboardPolicyApp(policies[i][0], hover_z) for i in under], cfg.trials, hover_z)
        apps.append(FilteredApp(bases, _attitude_filter(g, scene, cfg)))
        widths.append(len(under))
        order = order + under
    keep = any(policies[i][2] for i in todo)
    flown = fly_batch_many(apps, scene, cfg.trials, cfg.eval_seed_base, cfg.max_time_s, keep_xy=keep, widths=widths,
                           firmware=firmware_checkout(cfg))
    for i, res in zip(order, flown):
        out = res.summary()
        if policies[i][2]:
            out["xy"] = np.round(res.xy[::5], 3).tolist()
        atomic_write_bytes(paths[i], json.dumps(out).encode())
        found[i] = out
    return found


def diagnose(dataset: Path) -> dict:
    """What the collected data holds (the issue-13 checks): where the recorded d* pushes against the
    nearest failure (guidance.diagnostics.aim_summary), V of the recorded states, and how the stored
    label (the pilot's own command) differs from the stick it moved (label - (applied - d) on
    frames the filter left alone): its mean and its regression slope on d per axis (deg per deg).
    A stored stick would carry that slope into the policy as compensation of the disturbance."""
    from crazy_safegil.course import frames
    from crazy_safegil.course.scene import load_scene
    from crazy_safegil.dataset import store
    from crazy_safegil.guidance import problem
    from crazy_safegil.guidance.diagnostics import aim_summary

    eps = store.read_episodes(dataset)
    scene = load_scene(eps[0]["scene"])
    t = store.read_frames(dataset)
    st, act = store.column(t, "observation.state"), store.column(t, "action")
    d, applied = store.column(t, "guidance.d"), store.column(t, "command.applied")
    v = store.known_value(t)
    free = ~store.column(t, "flag.filter").astype(bool)
    stick = applied - d
    diff = (act - stick)[free]

    def slope(y, x):
        x = x - x.mean()
        return float((x * (y - y.mean())).sum() / max(float((x * x).sum()), 1e-12))

    fin = v[np.isfinite(v)]
    clear = problem.clearance_fn(scene, problem.GuidanceConfig())(st[:, [frames.X, frames.Y]])
    mean, rms = diff.mean(0), np.sqrt((diff ** 2).mean(0))
    return {
        "frames": int(len(t)),
        "aim": aim_summary(st[:, [frames.X, frames.Y]], d, v, scene),
        "value_m": {"max": float(fin.max()), "median": float(np.median(fin)),
                    "share_above_0.5": float((fin > 0.5).mean()),
                    # V is the closest approach to come, so only the clearance l(x) bounds it (0.03 m:
                    # the network's error).
                    "share_at_most_clearance": float((fin <= clear[np.isfinite(v)] + 0.03).mean()),
                    "clearance_max_m": float(clear.max())},
        "label_minus_stick_deg": {"mean": mean.round(3).tolist(), "rms": rms.round(3).tolist(),
                                  "slope_on_d": [round(slope(diff[:, k], d[free][:, k]), 4) for k in range(2)]},
    }


# ---------------------------------------------------------------------------- the study
def cells(cfg: DemoConfig) -> list[tuple]:
    """Every (pilot, label, course, demos, seed, dmax) the demo flies: the table (three methods,
    every course, cfg.table_demos), the curve (BC and SAFE-GIL on the unseen courses at the other
    counts) and the dmax sweep (SAFE-GIL at the table's count, every course), for every pilot."""
    out = []
    for p in cfg.pilot_seeds():
        for s in range(cfg.seeds):
            for label in ("BC", "SAFE-GIL", "BC + filter"):
                dm = cfg.dmax if label == "SAFE-GIL" else 0.0
                out += [(p, label, c, cfg.table_demos, s, dm) for c in EVAL_SCENES]
            for label in ("BC", "SAFE-GIL"):
                dm = cfg.dmax if label == "SAFE-GIL" else 0.0
                out += [(p, label, c, k, s, dm) for k in cfg.demos if k != cfg.table_demos for c in UNSEEN]
            out += [(p, "SAFE-GIL", c, cfg.table_demos, s, d) for d in cfg.dmax_sweep if d != cfg.dmax
                    for c in EVAL_SCENES]
    return out


def run(cfg: DemoConfig, out: Path, cache: Path, progress: Progress | None = None, jobs: int = 1,
        ray: str | None = None) -> DemoResult:
    """The demo; `jobs` worker processes collect, train and fly, or Ray at address `ray` (backends.map_tasks;
    the results do not depend on it)."""
    from crazy_safegil.dataset import store
    from crazy_safegil.demo import pooled
    from crazy_safegil.teleop.scripted import PilotStyle

    progress = progress or Progress()
    checkout = firmware_checkout(cfg)
    if checkout is not None:             # the workers fly what the keys say, environment or not
        cfg = replace(cfg, firmware=checkout)
    res = DemoResult(config={**asdict(cfg), "version": __version__, "execution": execution(jobs, ray),
                             "sim": sim_loops(cfg)})
    pilots = cfg.pilot_seeds()
    res.pilots = [{"pilot": p, "style": asdict(PilotStyle.drawn(p))} for p in pilots]
    progress.stage("guidance")
    guidance = {s: guidance_for(s, cfg, cache, progress) for s in EVAL_SCENES}
    progress.stage("collect")
    # One data source per pilot and dmax (0: BC's unguided flights); the sweep's dmax are SAFE-GIL's too.
    dmaxes = sorted({0.0, cfg.dmax, *cfg.dmax_sweep})
    sources = [(p, d) for p in pilots for d in dmaxes]
    jobs_c = [(sc, d, p, guidance[sc], cfg, cache) for p, d in sources for sc in TRAIN_SCENES]
    dirs = map_tasks(collect, jobs_c, jobs, ray)
    data = {src: dirs[i * len(TRAIN_SCENES):(i + 1) * len(TRAIN_SCENES)] for i, src in enumerate(sources)}
    for (p, d), ds in data.items():
        m = "safegil" if d > 0 else "bc"
        main = d in (0.0, cfg.dmax)         # a method's own data, not the dmax sweep's
        res.collected.setdefault(m if main else f"safegil dmax {d:g}", {}).update(
            {dd.name: [e["outcome"] for e in store.read_episodes(dd)] for dd in ds})
        if main:
            v = np.concatenate([store.known_value(store.read_frames(dd)) for dd in ds])
            res.data_values.setdefault(m, []).extend(v[np.isfinite(v)].tolist())
            if p == pilots[0]:
                res.diagnostics[m] = {sc: diagnose(dd) for sc, dd in zip(TRAIN_SCENES, ds)}
    endings = Counter(o for by in res.collected.values() for outs in by.values() for o in outs)
    progress.note(f"{len(jobs_c)} datasets of {max(cfg.demos)} demonstrations ({len(pilots)} pilots): "
                  + ", ".join(f"{o} {n}" for o, n in sorted(endings.items())))
    for sc, g in guidance.items():
        meta = json.loads((g / "guidance.json").read_text())
        res.guidance[sc] = {"grid": meta["grid"], "metrics": meta["metrics"]}
    flights = cells(cfg)
    progress.stage("train")
    policies = sorted({(p, d, k, s) for p, _, _, k, s, d in flights})    # BC + filter flies BC's (dmax 0)
    runs = dict(zip(policies, train_many([(data[(p, d)], k, s) for p, d, k, s in policies], cfg, cache, jobs, ray)))
    progress.stage("export")
    cdirs = {key: export(r, cache) for key, r in runs.items()}
    progress.stage("evaluate")
    kept = (pilots[0], cfg.table_demos, 0)     # whose trajectories the report draws (each method at its own dmax)
    # One batch per course and at most BATCH_POLICIES policies: the batches are the pool's tasks.
    groups = [[c for c in flights if c[2] == sc] for sc in EVAL_SCENES]
    groups = [g[i:i + BATCH_POLICIES] for g in groups for i in range(0, len(g), BATCH_POLICIES)]
    calls = [(g[0][2], [(cdirs[(p, d, k, s)],
                         guidance[sc] if label == "BC + filter" else None,
                         (p, k, s) == kept and d in (0.0, cfg.dmax)) for p, label, sc, k, s, d in g], cfg, cache)
             for g in groups]
    progress.note(f"{len(flights)} policies x courses of {cfg.trials} flights, in {len(groups)} batches on "
                  f"{jobs} worker(s)")
    flown = {c: r for g, rs in zip(groups, map_tasks(evaluate, calls, jobs, ray)) for c, r in zip(g, rs)}
    for (p, label, sc, k, s, d), r in flown.items():
        res.runs.append(_run_entry(p, label, sc, k, s, d, r))
        if "xy" in r:
            res.trajectories.setdefault(sc, {})[label] = {"xy": r["xy"], "outcome": r["outcome"]}   # crashes marked
    res.pooled = pooled.summary(res.runs, cfg)
    progress.stage("report")
    report.write_report(res, cfg, out, guidance)
    progress.done()
    res.stage_times_s = dict(progress.times)
    body = {k: v for k, v in asdict(res).items() if k not in ("trajectories", "data_values")}
    atomic_write_bytes(out / "results.json", json.dumps(body, indent=1, default=float).encode())
    return res


def _run_entry(pilot: int, label: str, course: str, demos: int, seed: int, dmax: float, r: dict) -> dict:
    from crazy_safegil.demo.config import METHOD_IDS, RUN_KEYS

    t = [v for v in (r.get("time_to_goal_s") or []) if v is not None]
    entry = {"pilot": int(pilot), "method": METHOD_IDS[label], "course": course, "demos": int(demos),
             "seed": int(seed), "dmax": float(dmax), "trials": int(r["trials"]), "collision_rate": r["collision_rate"],
             "goal_rate": r["goal_rate"], "timeout_rate": r["timeout_rate"],
             "time_to_goal_s": float(np.median(t)) if t else None}
    assert tuple(entry) == RUN_KEYS
    return entry
