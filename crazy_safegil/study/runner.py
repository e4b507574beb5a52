"""The study runner: methods x demonstration counts x seeds, evaluated on held-out
initial states, in a local process pool.

Seeds (all from --seed-base B, numpy SeedSequence streams, so nothing collides):
    evaluation initial states  [B, 0]                 (one fixed set for every run)
    demonstration initial      [B, 1, demos, seed]    (shared by all methods: common random numbers)
    collection noise           [B, 2, demos, seed, method]
    BC training seed           1000 * B + seed
The evaluation states are drawn from the same distribution as the demonstrations
but from their own stream, so they are held out from everything that is trained.
"""
from __future__ import annotations

import os
import sys
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import asdict, dataclass, field

import numpy as np

from crazy_safegil.collect.safegil import check_dmax, to_numpy
from crazy_safegil.errors import UserError
from crazy_safegil.study import values as values_mod
from crazy_safegil.study.evaluate import evaluate
from crazy_safegil.study.methods import BASE, METHODS, Context, test_filter, train_method
from crazy_safegil.train.bc import BCConfig

DEFAULTS = {
    "dubins": {"demos": [5, 10, 20, 40], "seeds": 10, "eval_states": 100, "dmax": 0.6, "filter_eps": 0.3,
               "ablate": [0.2, 0.4, 0.6], "hist": (-1.0, 4.0, 50)},
    "taxi": {"demos": [2, 5, 10, 20], "seeds": 5, "eval_states": 16, "dmax": 0.5, "filter_eps": 2.0,
             "ablate": [0.1, 0.3, 0.5], "hist": (-1.0, 11.0, 48)},
}


@dataclass
class StudyConfig:
    system: str
    methods: list
    demos: list
    seeds: int
    eval_states: int
    seed_base: int = 0
    dmax: float = 0.6
    jobs: int = 1
    ablate: list = field(default_factory=list)
    bc_steps: int = 1000
    rounds: int = 3
    grid: list | None = None
    horizon: float | None = None
    value_file: str | None = None
    cache_dir: str = "cache/reach"

    def check(self) -> None:
        if self.system not in DEFAULTS:
            raise UserError(f"unknown system {self.system!r}; a study runs on: {', '.join(DEFAULTS)}")
        if not self.demos:
            raise UserError("--demos is empty; give demonstration counts like --demos 5,10,20")
        if any(int(k) < 1 for k in self.demos):
            raise UserError(f"--demos must be positive integers, got {self.demos}")
        if self.seeds < 1 or self.eval_states < 1 or self.jobs < 1:
            raise UserError("--seeds, --eval-states and --jobs must be >= 1")
        check_dmax(self.dmax)
        for d in self.ablate:
            check_dmax(d)
        bad = [m for m in self.methods if m not in METHODS]
        if bad or not self.methods:
            raise UserError(f"unknown method {bad[0] if bad else ''!r}; choose from: {', '.join(METHODS)}")


def make_env_expert(system: str):
    from crazy_safegil.study.envs import make_env
    env = make_env(system)
    if system == "dubins":
        from crazy_safegil.experts.dubins_mpc import DubinsMPC
        return env, DubinsMPC(env)
    from crazy_safegil.experts.taxi_pid import TaxiPID
    return env, TaxiPID(v=env.v, h=env.h, omega_max=float(env.u_max[0]), dt=env.dt)


def make_context(cfg: StudyConfig, value, dmax: float) -> Context:
    env, expert = make_env_expert(cfg.system)
    bc = BCConfig(steps=cfg.bc_steps)
    return Context(env, expert, value, dmax, bc=bc, rounds=cfg.rounds,
                   filter_eps=DEFAULTS[cfg.system]["filter_eps"])


def eval_states(cfg: StudyConfig, env) -> np.ndarray:
    return env.sample_initial(cfg.eval_states, np.random.default_rng([cfg.seed_base, 0]))


def demo_states(cfg: StudyConfig, env, demos: int, seed: int) -> np.ndarray:
    return env.sample_initial(demos, np.random.default_rng([cfg.seed_base, 1, demos, seed]))


# ------------------------------------------------------------------ one task in a worker

_WORKER: dict = {}


def _init_worker(threads: int = 1) -> None:
    import torch
    torch.set_num_threads(threads)


def _value(path: str):
    if path not in _WORKER:
        from crazy_safegil.reach import io
        _WORKER[path] = io.load(path)
    return _WORKER[path]


def run_task(cfg: StudyConfig, value_path: str, demos: int, seed: int, dmax: float, methods: list,
             keep: bool = False) -> list[dict]:
    """All `methods` for one (demos, seed, dmax); filter variants reuse their base policy."""
    vf = _value(value_path)
    ctx = make_context(cfg, vf, dmax)
    env = ctx.env
    x_eval = eval_states(cfg, env)
    x0 = demo_states(cfg, env, demos, seed)
    lo, hi, nb = DEFAULTS[cfg.system]["hist"]
    edges = np.linspace(lo, hi, nb + 1)
    trained, out = {}, []
    for m in methods:
        t0 = time.perf_counter()
        base = BASE.get(m, m)
        if base not in trained:
            rng = np.random.default_rng([cfg.seed_base, 2, demos, seed, METHODS.index(base)])
            trained[base] = train_method(base, ctx, x0, rng, 1000 * cfg.seed_base + seed)
        tr = trained[base]
        met, ro = evaluate(env, tr.policy.act, x_eval, test_filter(m, ctx))
        # where the training data sits in V (the paper's Fig. 5 right): V*(x; 0)
        v = to_numpy(vf.value(tr.states.astype(np.float32), 0.0))
        run = {"method": m, "demos": int(demos), "seed": int(seed), "dmax": float(dmax), **met,
               "samples": int(tr.info["samples"]), "val_loss": tr.info.get("val_loss"),
               "data_value_mean": float(v.mean()), "data_value_q10": float(np.quantile(v, 0.1)),
               "data_value_hist": np.histogram(np.clip(v, lo, hi), edges)[0].tolist(),
               "wall_s": time.perf_counter() - t0,
               **{k: tr.info[k] for k in ("dart_sigma", "betas") if k in tr.info}}
        if keep:
            run["_rollouts"] = ro
            run["_demos"] = tr.data
        out.append(run)
    return out


# ------------------------------------------------------------------ the whole study

class Progress:
    """A plain-text progress bar on stderr."""

    def __init__(self, total: int, label: str, quiet: bool = False, width: int = 30):
        self.total, self.label, self.quiet, self.width = total, label, quiet, width
        self.done, self.t0 = 0, time.perf_counter()

    def note(self, text: str) -> None:
        if not self.quiet:
            print(f"{self.label}: {text}", file=sys.stderr, flush=True)

    def step(self, n: int = 1) -> None:
        self.done += n
        if self.quiet:
            return
        el = time.perf_counter() - self.t0
        eta = el / self.done * (self.total - self.done) if self.done else float("nan")
        k = int(self.width * self.done / max(1, self.total))
        print(f"{self.label}: [{'#' * k}{'.' * (self.width - k)}] {self.done}/{self.total} tasks, "
              f"{el:.0f} s elapsed, ETA {eta:.0f} s", file=sys.stderr, flush=True)


def summarise(runs: list[dict], key=("method", "demos")) -> list[dict]:
    groups: dict = {}
    for r in runs:
        groups.setdefault(tuple(r[k] for k in key), []).append(r)
    out = []
    for k, rs in sorted(groups.items(), key=lambda kv: tuple(str(v) if isinstance(v, str) else v for v in kv[0])):
        row = dict(zip(key, k))
        row["n"] = len(rs)
        for f in ("collision_rate", "goal_rate", "timeout_rate", "oob_rate", "cost", "filter_rate",
                  "data_value_mean"):
            vals = [r[f] for r in rs if r.get(f) is not None]
            row[f"{f}_mean"] = float(np.mean(vals)) if vals else None
            row[f"{f}_std"] = float(np.std(vals)) if vals else None
        out.append(row)
    return out


def run_study(cfg: StudyConfig, quiet: bool = False) -> dict:
    cfg.check()
    t_start = time.perf_counter()
    dmax_all = [cfg.dmax] + list(cfg.ablate)
    prog = Progress(1, f"study {cfg.system}", quiet)
    if cfg.value_file:
        values_mod.check_value_file(cfg.value_file, cfg.system, dmax_all)
        value_path, vspec = str(cfg.value_file), {"file": str(cfg.value_file)}
    else:
        vspec = values_mod.spec(cfg.system, dmax_all, cfg.grid, cfg.horizon)
        t0 = time.perf_counter()
        value_path = str(values_mod.ensure_value(vspec, cfg.cache_dir, prog.note))
        prog.note(f"value function {value_path} ready ({time.perf_counter() - t0:.1f} s)")
    value_s = time.perf_counter() - t_start
    tasks = [(k, s, cfg.dmax, list(cfg.methods)) for k in cfg.demos for s in range(cfg.seeds)]
    if cfg.ablate:
        extra = [d for d in cfg.ablate if not ("safegil" in cfg.methods and abs(d - cfg.dmax) < 1e-12)]
        tasks += [(k, s, d, ["safegil"]) for d in extra for k in cfg.demos for s in range(cfg.seeds)]
    # longest first (DAgger/DART rounds and many demos), so the pool ends together
    tasks.sort(key=lambda t: -(t[0] * len(t[3])))
    prog.total = len(tasks)
    runs: list[dict] = []
    if cfg.jobs == 1:
        _init_worker(1)  # one thread: small tensors, and the machine may be shared
        for t in tasks:
            runs += run_task(cfg, value_path, *t)
            prog.step()
    else:
        import multiprocessing as mp
        # spawn, not fork: a forked child of a process that already ran OpenMP
        # (torch) can deadlock in its thread pool
        with ProcessPoolExecutor(cfg.jobs, mp_context=mp.get_context("spawn"), initializer=_init_worker,
                                 initargs=(1,)) as pool:
            futs = [pool.submit(run_task, cfg, value_path, *t) for t in tasks]
            for f in as_completed(futs):
                runs += f.result()
                prog.step()
    runs.sort(key=lambda r: (r["dmax"], METHODS.index(r["method"]), r["demos"], r["seed"]))
    main = [r for r in runs if abs(r["dmax"] - cfg.dmax) < 1e-12]
    ablation = [r for r in runs if r["method"] == "safegil" and any(abs(r["dmax"] - d) < 1e-12 for d in cfg.ablate)]
    ctx = make_context(cfg, None, cfg.dmax)
    result = {
        "config": {**asdict(cfg), "value": vspec, "value_path": value_path, "env": ctx.env.config(),
                   "expert": ctx.expert.config(), "bc": asdict(ctx.bc), "filter_eps": ctx.filter_eps,
                   "noise": _magnitudes(cfg), "machine": machine()},
        "runs": main,
        "summary": summarise(main),
        "ablation": summarise(ablation, ("dmax", "demos")) + summarise(ablation, ("dmax",)) if cfg.ablate else [],
        "ablation_runs": ablation if cfg.ablate else [],
        "timing": {"value_s": value_s, "total_s": time.perf_counter() - t_start, "tasks": len(tasks)},
    }
    return result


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
            "platform": platform.platform()}
