"""The study runner: methods x demonstration counts x seeds x seed bases, evaluated on
held-out starts, in this process, a local process pool or on Ray (`backends`).

Seeds (all from a seed base B, numpy SeedSequence streams, so nothing collides):
    evaluation starts          [B, 0]                 (one fixed set per base, for every run)
    evaluation camera looks    [B, 0, 1]; sensor noise at evaluation [B, 0, 2]
    demonstration starts       [B, 1, demos, seed]    (shared by all methods: common random numbers)
    demonstration looks        [B, 1, demos, seed, 1]
    collection noise           [B, 2, demos, seed, method]  (also the training images' sensor noise)
    BC training seed           1000 * B + seed
The evaluation starts come from the demonstrations' distribution but from their own
stream, so they are held out from everything that is trained. Develop on some bases,
report on others (`--seed-bases`).
"""
from __future__ import annotations

import os
import time
from dataclasses import asdict, dataclass, field

import numpy as np

from crazy_safegil.collect.safegil import check_dmax, to_numpy
from crazy_safegil.errors import UserError
from crazy_safegil.progress import NORMAL, QUIET, Lines
from crazy_safegil.study import backends
from crazy_safegil.study import values as values_mod
from crazy_safegil.study.evaluate import evaluate
from crazy_safegil.study.methods import BASE, METHODS, Context, test_filter, train_method
from crazy_safegil.study.observe import OBSERVATIONS
from crazy_safegil.study.stats import paired, summarise
from crazy_safegil.train.bc import BCConfig

DEFAULTS = {
    "dubins": {"demos": [5, 10, 20, 40], "seeds": 10, "eval_states": 500, "dmax": 0.6, "filter_eps": 0.3,
               "ablate": [0.2, 0.4, 0.6], "hist": (-1.0, 4.0, 50), "observations": ("state",)},
    "taxi": {"demos": [2, 5, 10, 20], "seeds": 10, "eval_states": 500, "dmax": 0.5, "filter_eps": 2.0,
             "ablate": [0.1, 0.3, 0.5], "hist": (-1.0, 11.0, 48), "observations": ("camera", "state")},
}
# the result keys of one run that depend on the seeds only (results.json's "runs")
RUN_KEYS = ("method", "task", "observation", "seed_base", "demos", "seed", "dmax", "trials", "collision_rate",
            "goal_rate", "timeout_rate", "left_area_rate", "cost", "n_safe", "filter_rate", "samples", "val_loss",
            "data_value_mean", "data_value_q10", "data_value_hist", "dart_sigma", "betas")


@dataclass
class StudyConfig:
    system: str
    methods: list
    demos: list
    seeds: int
    eval_states: int
    seed_bases: list = field(default_factory=lambda: [0])
    dmax: float = 0.6
    jobs: int = 1
    ablate: list = field(default_factory=list)
    bc_steps: int = 1000
    # Every demonstration is trained on: a held-out one would be 1 of 2-5 here (bc._split keeps at
    # least one), and which one decided a seed's result (one-sided taxi episodes, at K = 2 the only
    # guided one trained on). The paper's BC fits all its demonstrations.
    bc_val_fraction: float = 0.0
    rounds: int = 3
    grid: list | None = None
    horizon: float | None = None
    value_file: str | None = None
    cache_dir: str = "cache/reach"
    observation: str | None = None    # None: the system's first (dubins state, taxi camera)
    ray: str | None = None            # None: no Ray; backends.LOCAL: a local cluster; else an address

    def __post_init__(self):
        if self.observation is None and self.system in DEFAULTS:
            self.observation = DEFAULTS[self.system]["observations"][0]

    def check(self) -> None:
        if self.system not in DEFAULTS:
            raise UserError(f"unknown study {self.system!r}; choose one of: {', '.join(DEFAULTS)}")
        if not self.demos:
            raise UserError("--demos is empty; give demonstration counts like --demos 5,10,20")
        if any(int(k) < 1 for k in self.demos):
            raise UserError(f"--demos must be positive integers, got {self.demos}")
        if self.seeds < 1 or self.eval_states < 1 or self.jobs < 1:
            raise UserError("--seeds, --eval-states and --jobs must be >= 1")
        check_seed_bases(self.seed_bases)
        check_dmax(self.dmax)
        for d in self.ablate:
            check_dmax(d)
        bad = [m for m in self.methods if m not in METHODS]
        if bad or not self.methods:
            raise UserError(f"unknown method {bad[0] if bad else ''!r}; choose from: {', '.join(METHODS)}")
        if self.ray is not None:
            backends.check_ray(self.ray)
        allowed = DEFAULTS[self.system]["observations"]
        if self.observation not in allowed:
            raise UserError(f"the {self.system} study has no observation {self.observation!r}; "
                            f"choose one of: {', '.join(allowed)}")


def check_seed_bases(bases) -> list[int]:
    if not bases:
        raise UserError("--seed-bases is empty; give comma-separated integers >= 0, e.g. 101,102,103")
    if any(not isinstance(b, (int, np.integer)) or b < 0 for b in bases):
        raise UserError(f"--seed-bases {bases}: seed bases are integers >= 0")
    if len(set(bases)) != len(bases):
        raise UserError(f"--seed-bases {bases} repeats a base; each base is one independent repetition")
    return list(bases)


def make_env_expert(system: str):
    from crazy_safegil.study.envs import make_env
    env = make_env(system)
    if system == "dubins":
        from crazy_safegil.study.experts.dubins_mpc import DubinsMPC
        return env, DubinsMPC(env)
    from crazy_safegil.study.experts.taxi_pid import TaxiPID
    return env, TaxiPID(v=env.v, h=env.h, omega_max=float(env.u_max[0]), dt=env.dt)


def make_context(cfg: StudyConfig, value, dmax: float) -> Context:
    env, expert = make_env_expert(cfg.system)
    return Context(env, expert, value, dmax, bc=BCConfig(steps=cfg.bc_steps, val_fraction=cfg.bc_val_fraction),
                   rounds=cfg.rounds,
                   filter_eps=DEFAULTS[cfg.system]["filter_eps"], obs=OBSERVATIONS[cfg.observation]())


def eval_set(cfg: StudyConfig, ctx: Context, base: int):
    """Held-out starts [N, n] of seed base `base`, their observation conditions, and the
    generator of the sensor noise during evaluation."""
    x = ctx.env.sample_initial(cfg.eval_states, np.random.default_rng([base, 0]))
    cond = ctx.obs.conditions(cfg.eval_states, np.random.default_rng([base, 0, 1]))
    return x, cond, [base, 0, 2]


def demo_set(cfg: StudyConfig, ctx: Context, base: int, demos: int, seed: int):
    x0 = ctx.env.sample_initial(demos, np.random.default_rng([base, 1, demos, seed]))
    return x0, ctx.obs.conditions(demos, np.random.default_rng([base, 1, demos, seed, 1]))


# ------------------------------------------------------------------ one task in a worker

_VALUES: dict = {}


def _value(path: str):
    if path not in _VALUES:
        from crazy_safegil.reach import io
        _VALUES[path] = io.load(path)
    return _VALUES[path]


def run_task(value_path: str, cfg: StudyConfig, base: int, demos: int, seed: int, dmax: float, methods: list,
             keep: bool = False) -> dict:
    """All `methods` for one (seed base, demos, seed, dmax); filter variants reuse their
    base policy. Returns {"runs": [...], "wall_s": {method: s}}."""
    vf = _value(value_path)
    ctx = make_context(cfg, vf, dmax)
    env = ctx.env
    x_eval, cond_eval, noise_stream = eval_set(cfg, ctx, base)
    x0, cond0 = demo_set(cfg, ctx, base, demos, seed)
    lo, hi, nb = DEFAULTS[cfg.system]["hist"]
    edges = np.linspace(lo, hi, nb + 1)
    trained, out, wall = {}, [], {}
    for m in methods:
        t0 = time.perf_counter()
        base_m = BASE.get(m, m)
        if base_m not in trained:
            rng = np.random.default_rng([base, 2, demos, seed, METHODS.index(base_m)])
            trained[base_m] = train_method(base_m, ctx, x0, rng, 1000 * base + seed, cond0)
        tr = trained[base_m]
        # the same sensor noise sequence for every evaluated policy (common random numbers)
        actor = ctx.obs.actor(tr.policy, cond_eval, np.random.default_rng(noise_stream))
        met, ro = evaluate(env, actor, x_eval, test_filter(m, ctx))
        # where the training data sits in V (the paper's Fig. 4/5 right): V*(x; 0)
        v = to_numpy(vf.value(tr.states.astype(np.float32), 0.0))
        run = {"method": m, "task": cfg.system, "observation": cfg.observation, "seed_base": int(base),
               "demos": int(demos), "seed": int(seed), "dmax": float(dmax), "trials": int(len(x_eval)), **met,
               "samples": int(tr.info["samples"]), "val_loss": tr.info.get("val_loss"),
               "data_value_mean": float(v.mean()), "data_value_q10": float(np.quantile(v, 0.1)),
               "data_value_hist": np.histogram(np.clip(v, lo, hi), edges)[0].tolist(),
               **{k: tr.info[k] for k in ("dart_sigma", "betas") if k in tr.info}}
        if keep:
            run["_rollouts"], run["_demos"], run["_cond_eval"], run["_cond_demo"] = ro, tr.data, cond_eval, cond0
        out.append(run)
        wall[m] = time.perf_counter() - t0
    return {"runs": out, "wall_s": wall, "task": [int(base), int(demos), int(seed), float(dmax)]}


# ------------------------------------------------------------------ the whole study

class Progress:
    """The study's progress lines on stderr (crazy_safegil.progress.Lines: -q none, -v a line per
    finished task, by default a line per tenth of the tasks)."""

    def __init__(self, total: int, label: str, verbosity: int = NORMAL):
        self.total, self.label = total, label
        self.lines = Lines(verbosity, indent=f"{label}: ")
        self.done, self.t0 = 0, time.perf_counter()

    def note(self, text: str) -> None:
        self.lines(text)

    def step(self, n: int = 1) -> None:
        self.done += n
        if not self.lines.due(self.done, self.total):
            return
        el = time.perf_counter() - self.t0
        eta = el / self.done * (self.total - self.done) if self.done else float("nan")
        self.lines(f"{self.done}/{self.total} tasks, {el:.0f} s elapsed, ETA {eta:.0f} s")


def tasks_of(cfg: StudyConfig) -> list[tuple]:
    """(seed base, demos, seed, dmax, methods) of every task, longest first (DAgger/DART
    rounds and many demos), so a pool ends together."""
    tasks = [(b, k, s, cfg.dmax, list(cfg.methods)) for b in cfg.seed_bases for k in cfg.demos
             for s in range(cfg.seeds)]
    extra = [d for d in cfg.ablate if not ("safegil" in cfg.methods and abs(d - cfg.dmax) < 1e-12)]
    tasks += [(b, k, s, d, ["safegil"]) for d in extra for b in cfg.seed_bases for k in cfg.demos
              for s in range(cfg.seeds)]
    tasks.sort(key=lambda t: -(t[1] * len(t[4])))
    return tasks


def _task(value_path, cfg, *args):
    return run_task(value_path, cfg, *args)


def run_study(cfg: StudyConfig, quiet: bool = False, verbosity: int | None = None) -> dict:
    cfg.check()
    t_start = time.perf_counter()
    dmax_all = [cfg.dmax] + list(cfg.ablate)
    prog = Progress(1, f"study {cfg.system}", verbosity if verbosity is not None else QUIET if quiet else NORMAL)
    if cfg.value_file:
        values_mod.check_value_file(cfg.value_file, cfg.system, dmax_all)
        value_path, vspec = str(cfg.value_file), {"file": str(cfg.value_file)}
    else:
        vspec = values_mod.spec(cfg.system, dmax_all, cfg.grid, cfg.horizon)
        t0 = time.perf_counter()
        value_path = str(values_mod.ensure_value(vspec, cfg.cache_dir, prog.note))
        prog.note(f"value function {value_path} ready ({time.perf_counter() - t0:.1f} s)")
    value_s = time.perf_counter() - t_start
    tasks = [(cfg, *t) for t in tasks_of(cfg)]
    prog.total = len(tasks)
    results: list[dict] = []

    def done(res):
        results.append(res)
        prog.step()

    execution = {"backend": "serial", "jobs": cfg.jobs}
    if cfg.ray:
        execution = {"backend": "ray", "jobs": cfg.jobs,
                     **backends.run_ray(_task, value_path, tasks, done, cfg.ray, cfg.jobs, prog.note)}
    elif cfg.jobs > 1:
        execution["backend"] = "process pool"
        backends.run_pool(_task, value_path, tasks, done, cfg.jobs)
    else:
        backends.run_serial(_task, value_path, tasks, done)
    runs = [r for res in results for r in res["runs"]]
    runs.sort(key=lambda r: (r["dmax"], METHODS.index(r["method"]), r["demos"], r["seed_base"], r["seed"]))
    runs = [{k: r[k] for k in RUN_KEYS if k in r} for r in runs]
    main = [r for r in runs if abs(r["dmax"] - cfg.dmax) < 1e-12]
    ablation = [r for r in runs if r["method"] == "safegil" and any(abs(r["dmax"] - d) < 1e-12 for d in cfg.ablate)]
    ctx = make_context(cfg, None, cfg.dmax)
    methods = set(cfg.methods)
    comparisons = [(a, b) for a, b in (("safegil", "bc"), ("safegil", "gaussian"), ("safegil", "uniform"),
                                       ("safegil", "dart"), ("safegil+dagger", "dagger"),
                                       ("safegil+filter", "bc+filter")) if {a, b} <= methods]
    cfg_d = asdict(cfg)
    for k in ("jobs", "ray"):
        cfg_d.pop(k)
    result = {
        "config": {**cfg_d, "value": vspec, "env": ctx.env.config(), "expert": ctx.expert.config(),
                   "observation": ctx.obs.config(), "bc": asdict(ctx.bc), "filter_eps": ctx.filter_eps,
                   "noise": _magnitudes(cfg)},
        "runs": main,
        "summary": summarise(main),
        "paired": [p for a, b in comparisons for metric in ("collision_rate", "goal_rate", "cost")
                   for p in paired(main, a, b, metric)],
        "ablation": summarise(ablation, ("dmax", "demos")) + summarise(ablation, ("dmax",)) if cfg.ablate else [],
        "ablation_runs": ablation if cfg.ablate else [],
        # what differs from run to run of the same study (not part of the result)
        "execution": {**execution, "value_path": value_path, "machine": machine()},
        "timing": {"value_s": value_s, "total_s": time.perf_counter() - t_start, "tasks": len(tasks),
                   "task_wall_s": sorted(([*res["task"], res["wall_s"]] for res in results),
                                         key=lambda t: t[:4])},
    }
    return result


def comparable(result: dict) -> dict:
    """A result without what may differ between two runs of the same study on different
    backends or machines (execution, timing, the command line): equal for equal seeds."""
    return {k: v for k, v in result.items() if k not in ("execution", "timing", "command")}


def _magnitudes(cfg: StudyConfig) -> dict:
    from crazy_safegil.collect.noise import matched_sigma
    s = matched_sigma(cfg.dmax)
    return {"units": "control units (rad/s dubins, rad taxi); d_scale 1",
            "safegil": f"|d*| = dbar, dbar ~ U(0, {cfg.dmax:g}); RMS {s:.4f}",
            "gaussian": f"N(0, {s:.4f}^2)", "uniform": f"U(-{cfg.dmax:g}, {cfg.dmax:g}); RMS {s:.4f}",
            "dart": f"N(0, Sigma), Sigma_0 = {s:.4f}^2, re-estimated each of {cfg.rounds} rounds",
            "dagger": f"{cfg.rounds} rounds, beta linear 1 -> 0",
            "filter": f"V(x; 0) <= {DEFAULTS[cfg.system]['filter_eps']:g}: safe control"}


def machine() -> dict:
    import platform

    import torch
    cpu = platform.processor() or platform.machine()
    try:
        for line in open("/proc/cpuinfo"):
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return {"cpu": cpu, "cores": os.cpu_count(), "python": platform.python_version(), "torch": torch.__version__,
            "platform": platform.platform(), "load_avg_1min": os.getloadavg()[0]}
