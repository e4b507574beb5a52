"""`safegil demo` (what `make demo` runs)."""
from __future__ import annotations

import argparse
import os
import sys
import time
from contextlib import nullcontext
from dataclasses import replace

from crazy_safegil import validate
from crazy_safegil.demo.config import DemoConfig
from crazy_safegil.errors import UserError


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("demo", help="the end-to-end SAFE-GIL study on the simulated Crazyflie (`make demo`)",
                       description="Guidance, scripted demonstrations with and without SAFE-GIL over cflib, BC "
                                   "training, export to C, on-board evaluation on seen and unseen courses, and a "
                                   "report. Stages are cached in --cache.")
    p.add_argument("--full", action="store_true", help="the paper-sized study (longer)")
    p.add_argument("--tiny", action="store_true", help="a smoke test of the pipeline (about a minute; its numbers "
                                                       "mean nothing)")
    p.add_argument("--out", default="out/demo", metavar="DIR", help="report folder to write (default out/demo)")
    p.add_argument("--cache", default="cache/demo", help="folder of the stage cache (default cache/demo)")
    p.add_argument("--trials", type=validate.arg_int(1, 10_000), default=None,
                   help=f"evaluation flights per cell (default: {DemoConfig().trials}; --tiny "
                        f"{DemoConfig.tiny().trials}, --full {DemoConfig.full().trials})")
    p.add_argument("--seeds", type=validate.arg_int(1, 1000), default=None,
                   help=f"policy training seeds (default: {DemoConfig().seeds}; --tiny "
                        f"{DemoConfig.tiny().seeds}, --full {DemoConfig.full().seeds})")
    p.add_argument("--demos", default=None, metavar="K1,K2,...",
                   help="demonstrations per training scene for the learning curve (default 1,2,3,5,8); the largest "
                        "is collected")
    p.add_argument("--table-demos", type=validate.arg_int(1, MAX_DEMOS), default=None, metavar="K",
                   help="the demonstration count of the tables (default 5, the paper's Table III; one of --demos)")
    p.add_argument("--pilots", type=validate.arg_int(1, MAX_PILOTS), default=None, metavar="K",
                   help="scripted pilots, each with its own style and demonstrations (default 5); the tables pool "
                        "over them")
    p.add_argument("--dmax", type=validate.arg_float(0.0, 1.0), default=None,
                   help="SAFE-GIL's dmax (fraction of 25 deg; default 0.3)")
    p.add_argument("--eval-seed-base", type=validate.arg_seed(), default=None, metavar="N",
                   help="first seed of the evaluation starts (default 10000); another base flies starts never seen")
    p.add_argument("--pilot-seed-base", type=validate.arg_seed(), default=None, metavar="N",
                   help="seed of the first scripted pilot (default 0); pilot p has seed N + 1000 p, which draws its "
                        "style and its demonstrations")
    p.add_argument("--jobs", type=validate.arg_int(1, 1024), default=None, metavar="N",
                   help="worker processes that collect, train and fly (default: one per CPU; with --ray "
                        "ADDRESS the cluster's CPUs), or CPUs of a local Ray cluster; the results do not depend on it")
    p.add_argument("--ray", nargs="?", const="local", default=None, metavar="ADDRESS",
                   help="run the tasks on Ray: alone, a local cluster of --jobs CPUs started for the demo; "
                        "with HOST:PORT (or ray://HOST:PORT, or auto) an existing cluster, every node of which must "
                        "see --cache at the same path (a shared file system: the tasks read and write it)")
    p.add_argument("--firmware", default=None, metavar="CHECKOUT",
                   help="fly crazyflie-firmware's own controller and Kalman core (a checkout, as `safegil sim "
                        "--firmware`) in the demonstrations and the evaluation; default $CRAZY_SAFEGIL_FIRMWARE, "
                        "else the Python models. Cached apart from the default's")
    p.add_argument("--features", default=None, help="policy inputs, as `safegil train --features` (e.g. x,y,vx,vy,tof)")
    p.set_defaults(func=run_demo)


MAX_DEMOS = 100     # per training scene: the scripted pilot flies them all over the simulated radio
MAX_PILOTS = 100    # each flies its own demonstrations


def parse_demos(text: str) -> tuple[int, ...]:
    """The counts of --demos ("2,4,8" gives (2, 4, 8)): distinct, increasing, from 1 to MAX_DEMOS."""
    try:
        ks = tuple(int(v) for v in text.split(","))
    except ValueError:
        raise UserError(f"--demos takes comma-separated whole numbers (e.g. 2,4,8), got {text!r}") from None
    if not ks or any(not 1 <= k <= MAX_DEMOS for k in ks) or list(ks) != sorted(set(ks)):
        raise UserError(f"--demos takes distinct increasing counts from 1 to {MAX_DEMOS} (e.g. 2,4,8), got {text!r}")
    return ks


def run_demo(args) -> int:
    from crazy_safegil.demo.report import table_markdown
    from crazy_safegil.demo.stages import run

    if args.full and args.tiny:
        raise UserError("--full and --tiny exclude each other")
    cfg = DemoConfig.full() if args.full else DemoConfig.tiny() if args.tiny else DemoConfig()
    if args.trials is not None:
        cfg = replace(cfg, trials=args.trials)
    if args.seeds is not None:
        cfg = replace(cfg, seeds=args.seeds)
    demos = parse_demos(args.demos) if args.demos is not None else cfg.demos
    table = args.table_demos
    if table is None:         # the paper's 5 when it is there, else the largest count
        table = cfg.table_demos if cfg.table_demos in demos else max(demos)
    if table not in demos:
        raise UserError(f"--table-demos {table} must be one of the --demos counts ({','.join(map(str, demos))})")
    cfg = replace(cfg, demos=demos, table_demos=table)
    if args.pilots is not None:
        cfg = replace(cfg, pilots=validate.integer(args.pilots, "--pilots", 1, MAX_PILOTS))
    for name in ("eval_seed_base", "pilot_seed_base"):
        value = getattr(args, name)
        if value is not None:
            if value < 0:
                raise UserError(f"--{name.replace('_', '-')} must be >= 0, got {value}")
            cfg = replace(cfg, **{name: value})
    if args.features:
        from crazy_safegil.dataset.observation import parse_features

        cfg = replace(cfg, features=parse_features(args.features))
    if args.firmware:
        from crazy_safegil.demo.stages import sim_loops

        cfg = replace(cfg, firmware=str(args.firmware))
        sim_loops(cfg)                 # a bad checkout: one line before any stage runs
    if args.dmax is not None:
        from crazy_safegil.collect.safegil import check_dmax
        from crazy_safegil.guidance.problem import GuidanceConfig

        # The demo builds its guidance models with the default dbar levels.
        cfg = replace(cfg, dmax=check_dmax(args.dmax, GuidanceConfig().dbar_levels()))
    if cfg.trials < 1 or cfg.seeds < 1:
        raise UserError("--trials and --seeds must be at least 1")
    jobs = len(os.sched_getaffinity(0)) if args.jobs is None else args.jobs
    if jobs < 1:
        raise UserError(f"--jobs must be at least 1, got {jobs}")
    from crazy_safegil.study import backends

    if args.ray is not None:
        if not args.ray.strip():
            raise UserError("--ray ADDRESS is empty; give HOST:PORT, or --ray alone for a local cluster")
        backends.check_ray(args.ray)
    t0 = time.perf_counter()
    from crazy_safegil.files import check_output_place

    # never `.`, home, or inside a dataset (crazy_safegil/files.py), refused before any stage runs
    out, cache = check_output_place(args.out, "--out"), check_output_place(args.cache, "--cache")
    # One cluster for all the stages (each map_tasks would otherwise start its own)
    cluster = nullcontext({}) if args.ray is None else backends.ray_cluster(
        args.ray, jobs, lambda s: print(s, file=sys.stderr))
    with cluster as info:
        if args.ray not in (None, backends.LOCAL):
            backends.check_shared_folder(cache, "--cache")
            if args.jobs is None:       # the training splits into --jobs batched models: one per CPU there
                jobs = max(1, int(info["cluster_cpus"]))
        res = run(cfg, out, cache, jobs=jobs, ray=args.ray)
    print(f"collision rate at {cfg.table_demos} demonstrations, pooled over {cfg.pilots} pilots:")
    print(table_markdown(res))
    print("goal rate:")
    print(table_markdown(res, "goal_rate"))
    print(res.pooled["reading"]["sentence"])
    print("stages: " + ", ".join(f"{k} {v:.0f} s" for k, v in res.stage_times_s.items())
          + f"; total {time.perf_counter() - t0:.0f} s")
    print(f"report: {out / 'report.md'}")
    return 0
