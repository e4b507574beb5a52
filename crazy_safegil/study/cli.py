"""`safegil study dubins|taxi`: the paper's navigation and taxiing studies."""
from __future__ import annotations

import shlex
import sys

from crazy_safegil import validate
from crazy_safegil.errors import UserError
from crazy_safegil.progress import add_verbosity, level

MAX_DEMOS = 10_000           # demonstrations per training
MAX_GRID = 1_000            # value grid points per axis (the solver bounds the product)


def register(sub) -> None:
    p = sub.add_parser("study", help="SAFE-GIL vs baselines on the dubins or taxi task",
                       description="Collect demonstrations with every method, train BC policies, evaluate them "
                                   "from held-out starts; writes results.json, a markdown table and plots next to "
                                   "it. Defaults: dubins dmax 0.6, taxi (camera images) dmax 0.5; 10 seeds, "
                                   "500 held-out starts per seed base.")
    p.add_argument("system", help="the study: dubins (navigation) or taxi (aircraft taxiing)")
    p.add_argument("--methods", default="all", help="M[,M...] from bc, safegil, gaussian, uniform, dart, dagger, "
                                                     "safegil+dagger, bc+filter, safegil+filter (default: all)")
    p.add_argument("--demos", default=None, help="demonstration counts K[,K...] (dubins 5,10,20,40; taxi 2,5,10,20)")
    p.add_argument("--seeds", type=validate.arg_int(1, 1000), default=None,
                   help="training seeds per (method, demos, seed base) (default: 10)")
    p.add_argument("--eval-states", type=validate.arg_int(1, 1_000_000), default=None,
                   help="held-out evaluation starts per seed base (default: 500)")
    bases = p.add_mutually_exclusive_group()
    bases.add_argument("--seed-bases", default=None,
                       help="B[,B...]: repeat the study for each seed base and report the spread (default 0)")
    bases.add_argument("--seed-base", type=validate.arg_seed(), default=None,
                       help="one seed base (same as --seed-bases B)")
    p.add_argument("--observation", default=None, help="what the taxi policy sees: camera (default) or state")
    p.add_argument("--dmax", type=validate.arg_float(0.0, 1.0), default=None,
                   help="SAFE-GIL disturbance bound, a fraction of the control "
                                                             "bound in [0, 1] (dubins 0.6, taxi 0.5)")
    p.add_argument("--ablate-dmax", default=None, help="D[,D...]: also run SAFE-GIL at these bounds (Table I/II)")
    p.add_argument("--jobs", type=validate.arg_int(1, 1024), default=1,
                   help="worker processes (local pool), or CPUs of a local Ray cluster")
    p.add_argument("--ray", nargs="?", const="local", default=None, metavar="ADDRESS",
                   help="run the tasks on Ray: alone, a local cluster of --jobs CPUs started for the study; "
                        "with HOST:PORT (or ray://HOST:PORT, or auto) an existing cluster")
    p.add_argument("--out", default=None, metavar="DIR",
                   help="results folder to write: results.json, results.md and the figures "
                        "(new, or one a study wrote; default out/study-SYSTEM)")
    p.add_argument("--value", default=None, help="use this value-function .npz instead of the cached computation")
    p.add_argument("--grid", default=None, help="value grid N,N,N (default dubins 51,51,36, taxi 81,5,61)")
    p.add_argument("--horizon", type=validate.arg_float(0.0, 1000.0, lo_open=True, unit="s"), default=None,
                   help="value horizon, s (default dubins 10, taxi 8)")
    p.add_argument("--bc-steps", type=validate.arg_int(1, 10_000_000), default=1000,
                   help="BC gradient steps per training")
    p.add_argument("--rounds", type=validate.arg_int(1, 100), default=3, help="DAgger / DART rounds")
    p.add_argument("--cache-dir", default="cache/reach", help="folder where solved value functions are kept")
    p.add_argument("--no-plots", action="store_true", help="write no figures")
    add_verbosity(p, "progress lines")
    p.set_defaults(func=run)


def _seed_bases(args) -> list[int]:
    from crazy_safegil.study.runner import check_seed_bases
    if args.seed_base is not None:
        return check_seed_bases([args.seed_base])
    if args.seed_bases is None:
        return [0]
    return check_seed_bases(validate.numbers(args.seed_bases, "--seed-bases", 0, validate.SEED_MAX, integers=True))


def config_from_args(args):
    from crazy_safegil.study.methods import METHODS, parse_methods
    from crazy_safegil.study.runner import DEFAULTS, StudyConfig
    if args.system not in DEFAULTS:
        raise UserError(f"unknown study {args.system!r}; choose one of: {', '.join(DEFAULTS)}")
    d = DEFAULTS[args.system]
    methods = list(METHODS) if args.methods == "all" else parse_methods(args.methods)
    grid = None
    if args.grid:
        grid = validate.numbers(args.grid, "--grid", 3, MAX_GRID, count=3, integers=True)
    if args.ray is not None and not args.ray.strip():
        raise UserError("--ray ADDRESS is empty; give HOST:PORT, or --ray alone for a local cluster")
    demos = list(d["demos"]) if args.demos is None else validate.numbers(args.demos, "--demos", 1, MAX_DEMOS,
                                                                         integers=True)
    ablate = validate.numbers(args.ablate_dmax, "--ablate-dmax", 0.0, 1.0) if args.ablate_dmax else []
    cfg = StudyConfig(system=args.system, methods=methods, demos=demos,
                      seeds=args.seeds or d["seeds"], eval_states=args.eval_states or d["eval_states"],
                      seed_bases=_seed_bases(args), dmax=d["dmax"] if args.dmax is None else args.dmax,
                      jobs=args.jobs, ablate=ablate,
                      bc_steps=args.bc_steps, rounds=args.rounds, grid=grid, horizon=args.horizon,
                      value_file=args.value, cache_dir=args.cache_dir, observation=args.observation,
                      ray=args.ray)
    cfg.check()
    return cfg


def illustrate(cfg, value_path: str):
    """BC and SAFE-GIL demos and rollouts (first seed base, seed 0, the demo count nearest
    10) for the trajectory and camera figures."""
    from crazy_safegil.study.runner import _value, make_env_expert, run_task
    k = min(cfg.demos, key=lambda v: (abs(v - 10), v))
    res = run_task(value_path, cfg, cfg.seed_bases[0], k, 0, cfg.dmax, ["bc", "safegil"], keep=True)
    env, _ = make_env_expert(cfg.system)
    return {r["method"]: r for r in res["runs"]}, _value(value_path), env


def run(args) -> int:
    from crazy_safegil.study import report
    from crazy_safegil.study.runner import run_study
    cfg = config_from_args(args)
    out = report.check_out(args.out or f"out/study-{cfg.system}")
    result = run_study(cfg, verbosity=level(args))
    command = "safegil " + " ".join(shlex.quote(a) for a in (getattr(args, "argv", None) or sys.argv[1:]))
    result["command"] = command
    # the results first: the illustration reruns one task, which an interrupt must not cost them
    files = report.write(result, out, command)
    if not args.no_plots and {"bc", "safegil"} <= set(cfg.methods):
        files += report.write_illustration(result, out, *illustrate(cfg, result["execution"]["value_path"]))
    if not args.quiet:
        print(open(files[1]).read())
        print("wrote " + ", ".join(str(f) for f in files), file=sys.stderr)
    return 0
