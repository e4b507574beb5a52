"""`safegil guidance build|check|plot` (`guidance export` lives with the exporter, in export/cli.py)."""
from __future__ import annotations

import argparse
import json
import os
import time

from crazy_safegil import validate
from crazy_safegil.progress import Lines, add_verbosity, level


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("guidance", help="build, check and plot the Crazyflie guidance model",
                       description="The value function of an obstacle course for the planar Crazyflie model, "
                                   "solved on a grid, distilled into a tiny network and exported to ONNX.")
    gsub = p.add_subparsers(dest="guidance_command", metavar="ACTION", required=True)
    p.actions = gsub      # `export` is added by crazy_safegil.export.cli (crazy_safegil.cli NESTED)
    b = gsub.add_parser("build", help="solve, distil and export the guidance model of a scene",
                        description="Solve the value function of a scene on a grid (dbar-conditioned), distil it "
                                    "into a small network and write guidance.json, value_net.onnx, value_net.pt "
                                    "and grid.npz into --out. A folder already built with the same settings "
                                    "is kept (--force rebuilds).")
    b.add_argument("--scene", required=True, help="built-in scene (w11, w22, w23, w22c, empty) or a .json path")
    b.add_argument("--out", required=True, metavar="DIR",
                   help="guidance model folder to write (new, or one this command made)")
    b.add_argument("--cell", type=validate.arg_float(0.02, 1.0, unit="m"), default=None, metavar="M",
                   help="grid position resolution (m) (default: 0.15)")
    b.add_argument("--v-points", type=validate.arg_int(3, 201), default=None,
                   help="grid points per velocity axis (default: 17)")
    b.add_argument("--levels", type=validate.arg_int(2, 101), default=None,
                   help="dbar levels solved on the grid (default: 6)")
    b.add_argument("--samples", type=validate.arg_int(1000, 100_000_000), default=None,
                   help="distillation samples (default: 200000)")
    b.add_argument("--epochs", type=validate.arg_int(1, 100_000), default=None,
                   help="distillation epochs (default: 40)")
    b.add_argument("--device", default="cpu", help="grid solver device (cpu, cuda)")
    b.add_argument("--no-compile", action="store_true", help="run the solver eagerly (no torch.compile)")
    b.add_argument("--force", action="store_true", help="rebuild even if the directory matches")
    add_verbosity(b, "solver and distillation lines")
    b.set_defaults(func=run_build)
    c = gsub.add_parser("check", help="re-run the agreement figures of a built model",
                        description="Recompute the value, sign and d* agreement of the network of DIR against its "
                                    "grid and print them as `build` does (--json: as JSON).")
    c.add_argument("dir", metavar="DIR", help="a folder written by `safegil guidance build`")
    c.add_argument("--json", action="store_true", help="print the raw figures as JSON instead of the summary")
    c.set_defaults(func=run_check)
    pl = gsub.add_parser("plot", help="draw V and d* slices over the scene",
                         description="Draw the grid's and the network's V = 0 contours and d* arrows on "
                                     "position slices at one velocity and dbar, over the scene.")
    pl.add_argument("dir", metavar="DIR", help="a folder written by `safegil guidance build`")
    pl.add_argument("--out", default=None, metavar="FILE.png",
                    help="figure file to write (.png, .pdf or .svg; default DIR/slices.png)")
    pl.add_argument("--dbar", type=validate.arg_float(0.0, 1.0), default=0.3, help="disturbance level of the slices")
    pl.add_argument("--v", type=validate.arg_float(-10.0, 10.0, unit="m/s"), nargs=2, default=(0.5, 0.0),
                    metavar=("VX", "VY"),
                    help="velocity of the slice (m/s)")
    pl.set_defaults(func=run_plot)


def run_build(args) -> int:
    from dataclasses import replace

    from crazy_safegil.course.scene import load_scene
    from crazy_safegil.guidance import build, distill, problem

    scene = load_scene(args.scene)
    cfg = problem.GuidanceConfig()
    for field, value in (("cell_m", args.cell), ("v_points", args.v_points), ("levels", args.levels)):
        if value is not None:
            cfg = replace(cfg, **{field: value})
    dcfg = distill.DistillConfig()
    for field, value in (("samples", args.samples), ("epochs", args.epochs)):
        if value is not None:
            dcfg = replace(dcfg, **{field: value})
    settings = replace(build.SOLVER, compile=not args.no_compile)
    before = _identity(args.out)
    meta = build.build(scene, args.out, cfg, dcfg, settings, args.device,
                       Lines(level(args)), force=args.force)
    if before is not None and before == _identity(args.out):
        # build() left a folder of the same scene and settings as it was: nothing was solved.
        built = time.strftime("%Y-%m-%d %H:%M", time.localtime(before[-1] / 1e9))
        print(f"up to date: kept {args.out} (built {built} for scene {meta['scene']['name']} with these "
              f"settings; nothing solved, --force rebuilds)")
        _print_metrics(meta["metrics"])
        return 0
    t = meta["timings_s"]
    print(f"guidance for scene {meta['scene']['name']} in {args.out}: grid {meta['grid_shape']} "
          f"(converged {meta['grid']['converged']}, horizon {meta['grid']['horizon_s']:.2f} s), "
          f"solve {t['grid_solve']:.1f} s, distil {t['distill']:.1f} s")
    _print_metrics(meta["metrics"])
    return 0


def _identity(directory) -> tuple | None:
    """The folder and its guidance.json as they are on disk (a rebuild publishes a new folder);
    the last item is the file's mtime in ns."""
    from crazy_safegil.guidance.runtime import META_FILE

    try:
        d, f = os.stat(directory), os.stat(os.path.join(directory, META_FILE))
    except OSError:
        return None
    return d.st_dev, d.st_ino, f.st_ino, f.st_size, f.st_mtime_ns


def _print_metrics(m: dict) -> None:
    print(f"  value MAE {m['value_mae_m']:.4f} m (|V| < 0.5 m: {m['value_mae_near_m']:.4f} m), "
          f"sign agreement {m['sign_agreement']:.4f} ({m['sign_agreement_where_abs_v_gt_5cm']:.4f} where |V| > 5 cm)")
    print(f"  d* where |V| < 0.5 m: both axes {m['dstar_agreement_near']:.4f}, per axis "
          f"{m['dstar_agreement_near_per_axis'][0]:.4f} / {m['dstar_agreement_near_per_axis'][1]:.4f}; "
          f"where |dV/dv| > 5 cm per m/s {m['dstar_agreement_determined_per_axis'][0]:.4f} / "
          f"{m['dstar_agreement_determined_per_axis'][1]:.4f}; effect ratio {m['dstar_effect_ratio_near']:.4f}; "
          f"gradient/search mode agreement {m.get('mode_agreement', float('nan')):.4f} (how often the d* "
          f"`fly --guidance` injects equals the on-board search's: two rules by design, not a pass mark)")


def run_check(args) -> int:
    from crazy_safegil.guidance import build
    from crazy_safegil.guidance.runtime import GuidanceError, load_meta

    metrics = build.check(args.dir)
    try:
        text = json.dumps(metrics, indent=2, allow_nan=False)      # the output is JSON, NaN is not
    except ValueError:
        bad = sorted(k for k, v in metrics.items() if isinstance(v, float) and v != v)
        raise GuidanceError(f"{args.dir}: the model's agreement figures are not finite ({', '.join(bad)}); "
                            f"rebuild it with `safegil guidance build --force`") from None
    if args.json:
        print(text)
        return 0
    meta = load_meta(args.dir)
    print(f"guidance for scene {meta['scene']['name']} in {args.dir}: figures measured again from its grid, "
          f"weights and ONNX model")
    _print_metrics(metrics)
    print(f"  ONNX vs torch max |diff| {metrics['onnx_vs_torch_max_abs_m']:.2g} m")
    return 0


def run_plot(args) -> int:
    from crazy_safegil.guidance import plot

    out = plot.plot_slices(args.dir, args.out, dbar=args.dbar, v=tuple(args.v))
    print(f"wrote {out}")
    return 0
