"""`safegil reach` and `safegil reach-plot`."""
from __future__ import annotations

import argparse
import json
import math
import sys

from crazy_safegil import validate
from crazy_safegil.errors import UserError
from crazy_safegil.progress import Lines, add_verbosity, level

# Below this many cells an eager solve takes less than a cold compile.
AUTO_COMPILE_CELLS = 500_000


def _floats(text: str, what: str) -> list[float]:
    try:
        out = [float(v) for v in str(text).split(",") if v.strip()]
    except ValueError:
        raise UserError(f"bad {what} {text!r}: give numbers separated by commas, e.g. 0,0.3,0.6") from None
    if not out or any(not math.isfinite(v) for v in out):
        raise UserError(f"bad {what} {text!r}: give finite numbers separated by commas")
    return out


def _params(items: list[str] | None) -> dict:
    out = {}
    for item in items or []:
        key, eq, val = item.partition("=")
        if not eq or not key.strip():
            raise UserError(f"bad --param {item!r}: use NAME=VALUE, e.g. --param v=1.0")
        try:
            out[key.strip()] = json.loads(val)
        except json.JSONDecodeError:
            raise UserError(f"bad --param {item!r}: {val!r} is not a number") from None
    return out


def _run_reach(args) -> int:
    from crazy_safegil.course.domains import get_domain
    from crazy_safegil.files import check_new_file
    from crazy_safegil.reach import io
    from crazy_safegil.reach.compute import compute, levels
    from crazy_safegil.reach.grid import parse_grid_spec
    from crazy_safegil.reach.solver import SolverSettings
    from crazy_safegil.reach.systems import make_system

    check_new_file(io.npz_path(args.out), args.overwrite)
    params = _params(args.param)
    sysm = make_system(args.system, **params)
    get_domain(args.system, args.scene)  # fail fast on a bad scene, before parsing the rest
    grid = parse_grid_spec(args.grid, sysm.state_dim) if args.grid else None
    if args.dbar is not None:
        if args.dmax is not None or args.levels is not None:
            raise UserError("give either --dbar D[,D...] or --dmax X --levels K, not both")
        lv = _floats(args.dbar, "--dbar")
    elif args.dmax is not None and args.levels is not None:
        lv = levels(args.dmax, args.levels)
    else:
        raise UserError("give the disturbance levels: --dbar D[,D...] or --dmax X --levels K")
    sc = get_domain(args.system, args.scene)
    cells = len(lv) * math.prod(grid or sc.default_grid)
    use_compile = args.compile == "on" or (args.compile == "auto" and cells >= AUTO_COMPILE_CELLS)
    settings = SolverSettings(scheme=args.scheme, integrator=args.integrator, dissipation=args.dissipation,
                              boundary=args.boundary, cfl=args.cfl, tolerance=args.tol, window=args.window,
                              max_horizon=args.max_horizon, horizon=args.horizon, compile=use_compile,
                              fused=args.fused == "on", dtype=args.dtype)
    if args.threads is not None:
        import torch

        torch.set_num_threads(args.threads)
    say = Lines(level(args), sys.stdout)
    vf = compute(args.system, args.scene, grid, lv, settings, args.device, params, progress=say)
    path = io.save(args.out, vf)
    m = vf.meta
    state = "converged" if m["converged"] else ("fixed horizon" if args.horizon else "NOT converged")
    print(f"{m['system']}/{m['scene']} grid {'x'.join(map(str, vf.grid.shape))}, {len(lv)} dbar level(s) "
          f"{lv[0]:g}..{lv[-1]:g}: {state} at T={m['horizon']:.2f} s "
          f"(max|dV|={m['max_change']:.2e} over {settings.window:g} s), {m['steps']} steps, "
          f"{m['wall_time']:.1f} s wall (first step {m['first_step_time']:.1f} s) -> {path}")
    return 0 if (m["converged"] or args.horizon) else 1


def _run_plot(args) -> int:
    from crazy_safegil.reach import io
    from crazy_safegil.reach.plot import parse_slices, plot_slice

    vf = io.load(args.file)
    slices = parse_slices(args.slice, vf.system.state_names)
    dbar = args.dbar if args.dbar is not None else float(vf.dbar[-1])
    out = plot_slice(vf, slices, dbar, args.out, arrows=args.arrows, lookahead=args.lookahead)
    print(f"wrote {out}")
    return 0


def register(subparsers) -> None:
    from crazy_safegil.reach.options import BOUNDARIES, DISSIPATIONS, INTEGRATORS, SCHEMES

    p = subparsers.add_parser(
        "reach", help="solve a parameter-conditioned HJI avoid problem on a grid",
        description="Solve the avoid HJI-VI to convergence for each dbar level and save V*(x; dbar) as .npz. "
                    "Systems: dubins, taxi, crazyflie, double-integrator, drift. "
                    "Scenes: dubins circle|paper, taxi runway, double-integrator wall, or a scene JSON file.")
    p.add_argument("system", help="dubins, taxi, crazyflie, double-integrator or drift")
    p.add_argument("--scene", required=True, help="built-in scene name or a scene .json file")
    p.add_argument("--grid", help="points per axis: N or N,N,... (default: the scene's)")
    p.add_argument("--dbar", help="disturbance levels D[,D...] (fractions of each input's disturbance scale)")
    p.add_argument("--dmax", type=validate.arg_float(0.0, 1.0), help="with --levels: K levels evenly from 0 to X")
    p.add_argument("--levels", type=validate.arg_int(1, 101), help="with --dmax: how many dbar levels")
    p.add_argument("--out", required=True, metavar="FILE.npz",
                   help="value file to write (.npz; the suffix is added if missing)")
    p.add_argument("--overwrite", action="store_true", help="replace an existing --out")
    p.add_argument("--param", action="append", metavar="NAME=VALUE", help="system parameter, e.g. v=1.0")
    p.add_argument("--scheme", default="weno3", choices=SCHEMES,
                   help="upwind derivatives (default weno3: eno2 matches hj-reachability \"medium\" but its "
                        "stencil switching can keep a solve from converging)")
    p.add_argument("--integrator", default="rk2", choices=list(INTEGRATORS), help="TVD Runge-Kutta order")
    p.add_argument("--dissipation", default="global", choices=DISSIPATIONS,
                   help="numerical Hamiltonian: Lax-Friedrichs with a global or per-point coefficient, or "
                        "Godunov's exact upwind flux (systems whose H splits per axis)")
    p.add_argument("--boundary", default="extrapolate", choices=BOUNDARIES,
                   help="values beyond the grid's non-periodic edges")
    p.add_argument("--cfl", type=validate.arg_float(0.0, 1.0, lo_open=True), default=0.75,
                   help="time step as a fraction of the stable one (0, 1]; a solve needing over "
                        "reach.solver.MAX_STEPS steps is refused")
    p.add_argument("--tol", type=validate.arg_float(0.0, 10.0, lo_open=True), default=1e-3,
                   help="convergence: max |dV| over --window below this")
    p.add_argument("--window", type=validate.arg_float(0.0, 1e4, lo_open=True, unit="s"), default=0.5,
                   help="s over which --tol is measured")
    p.add_argument("--max-horizon", type=validate.arg_float(0.0, 1e5, lo_open=True, unit="s"), default=60.0,
                   help="s; stop unconverged past this")
    p.add_argument("--horizon", type=validate.arg_float(0.0, 1e5, lo_open=True, unit="s"),
                   help="s; solve to exactly this horizon instead of to convergence")
    p.add_argument("--device", default="cpu", help="cpu, cuda, cuda:N")
    p.add_argument("--compile", default="auto", choices=("auto", "on", "off"),
                   help="where the fused stage does not apply (--fused off, CUDA, coupled Hamiltonians): fuse each "
                        "RK stage with torch.compile; kernels are cached on disk after the first "
                        "(cold) compile. auto: on from %d cells (levels x grid points)" % AUTO_COMPILE_CELLS)
    p.add_argument("--fused", default="on", choices=("on", "off"),
                   help="on CPU, run each RK stage as one C loop where the Hamiltonian splits per axis "
                        "(built with the system C compiler once per machine); off: torch ops")
    p.add_argument("--dtype", default="float32", choices=("float32", "float64"), help="floating-point precision of V")
    p.add_argument("--threads", type=validate.arg_int(1, 1024), help="torch CPU threads")
    add_verbosity(p, "solver lines")
    p.set_defaults(func=_run_reach)

    q = subparsers.add_parser("reach-plot", help="plot a BRT slice with optimal-disturbance arrows",
                              description="Plot {V <= 0} on a 2-D slice with d* arrows (paper Fig. 2, top).")
    q.add_argument("file", help="a .npz from `safegil reach`")
    q.add_argument("--slice", action="append", metavar="NAME=VALUE",
                   help="fix an axis, e.g. theta=0 (repeat, or comma-separate, for more)")
    q.add_argument("--dbar", type=validate.arg_float(0.0, 1.0),
                   help="disturbance level (default: the largest in the file)")
    q.add_argument("--out", required=True, metavar="FILE.png",
                   help="figure file to write (.png, .pdf or .svg; .png if no suffix)")
    q.add_argument("--arrows", type=validate.arg_int(0, 100), default=15, help="arrows per side (0: none)")
    q.add_argument("--lookahead", type=validate.arg_float(0.0, 60.0, lo_open=True, unit="s"), default=1.0,
                   help="s, for the arrow directions")
    q.set_defaults(func=_run_plot)


def main(argv=None) -> int:  # for `python -m crazy_safegil.reach.cli`
    import sys
    parser = argparse.ArgumentParser(prog="safegil")
    register(parser.add_subparsers(dest="command"))
    args = parser.parse_args(argv)
    try:
        return args.func(args)
    except UserError as exc:
        print(f"safegil {args.command}: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    raise SystemExit(main())
