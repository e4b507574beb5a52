"""`guidance build`: grid value function -> distilled network -> ONNX, with its agreement figures.

A build directory holds:
    values.npz      the grid solution (crazy_safegil.reach.io format)
    value_net.onnx  ValueAndGradient of the distilled net: inputs [B, 5] -> value [B], grad [B, 5]
    value_net.pt    its state dict (torch.save of tensors only)
    guidance.json   config, normalisation box, dbar range, the scene and its hash, metrics, timings

The directory is written under a temporary name and renamed into place, so it is
complete or absent. A build whose problem hash (scene geometry + every setting)
matches the existing directory is reused, not recomputed.
"""
from __future__ import annotations

import hashlib
import json
import shutil
import time
from dataclasses import asdict
from pathlib import Path

import numpy as np
import torch

from crazy_safegil import __version__
from crazy_safegil.course.scene import Scene
from crazy_safegil.files import check_output_place, check_replaceable, make_temp_dir, publish_dir
from crazy_safegil.guidance import distill, problem
from crazy_safegil.guidance.network import ValueAndGradient, ValueNet
from crazy_safegil.guidance.runtime import (
    GRID_FILE,
    META_FILE,
    MODEL_FILE,
    GuidanceError,
    GuidanceRuntime,
    load_meta,
)
from crazy_safegil.reach import io as reach_io
from crazy_safegil.reach.query import ValueFunction
from crazy_safegil.reach.solver import SolverSettings, solve

WEIGHTS_FILE = "value_net.pt"
# V is in metres here: converged when it moves less than 2 mm over the window. Godunov's flux adds
# no numerical dissipation, so V stays at l where the drone can hover (Lax-Friedrichs eroded it
# ~0.2 m per second of horizon at these velocity spacings); WENO3 because ENO2's stencil switch
# keeps ~1 cm oscillations alive in the narrow cylinder-wall gaps; "constant" makes the velocity
# edge a state constraint (see problem.py); monotone: WENO3 still keeps a limit cycle of ~3 mm at a few
# kink cells of w23 at dbar 0.4-0.5, which the running minimum of a settled level ends (solver.py),
# within 3.2 mm of the plain solve at 8 s. Compiled: the 4D solve is the slow part of a build.
SOLVER = SolverSettings(scheme="weno3", dissipation="godunov", boundary="constant", tolerance=2e-3,
                        max_horizon=20.0, compile=True, monotone=True)


def solve_grid(scene: Scene, cfg: problem.GuidanceConfig, settings: SolverSettings = SOLVER,
               device: str = "cpu", progress=None) -> ValueFunction:
    system = cfg.system()
    g = problem.grid(scene, cfg)
    t0 = time.perf_counter()
    sol = solve(system, g, problem.failure(scene, cfg), cfg.dbar_levels(), settings, device, progress)
    meta = {"system": system.name, "parameters": system.params(), "scene": scene.name,
            "scene_hash": scene.content_hash(), "horizon": sol.horizon, "converged": sol.all_converged,
            "max_change": sol.max_change, "steps": sol.steps, "wall_time": time.perf_counter() - t0,
            "scheme": {"upwind": settings.scheme, "integrator": settings.integrator,
                       "hamiltonian": settings.dissipation, "boundary": settings.boundary,
                       "compile": settings.compile},
            "version": __version__}
    return ValueFunction(sol.values, g, cfg.dbar_levels(), system, meta)


def export_onnx(net: ValueNet, path: Path) -> None:
    model = ValueAndGradient(net).eval()
    example = torch.zeros(1, 5)
    torch.onnx.export(model, (example,), str(path), input_names=["inputs"], output_names=["value", "grad"],
                      dynamic_axes={"inputs": {0: "batch"}, "value": {0: "batch"}, "grad": {0: "batch"}},
                      opset_version=17, dynamo=False)


def mode_agreement(runtime_dir: Path, vf: ValueFunction, dbar_max: float, n: int = 2000, seed: int = 7,
                   v_trust: float | None = None) -> float:
    """Share of states where the gradient and the 4-corner search modes pick the same d*."""
    rng = np.random.default_rng(seed)
    x, b = distill.sample_states(vf, n, dbar_max, rng, near_fraction=0.5, v_trust=v_trust)
    b = np.maximum(b, 0.05 * dbar_max)     # at dbar = 0 both give 0: not informative
    grad_rt = GuidanceRuntime(runtime_dir, mode="gradient")
    search_rt = GuidanceRuntime(runtime_dir, mode="search")
    same = 0
    for xi, bi in zip(x, b):
        a, s = grad_rt.query(xi, bi), search_rt.query(xi, bi)
        same += (a.d_roll_deg, a.d_pitch_deg) == (s.d_roll_deg, s.d_pitch_deg)
    return same / n


BUILD_KIND = "guidance model"     # the output marker's kind (crazy_safegil/files.py)


def _solved_grid(scene, cfg, settings, device, progress, grid_cache, numerics) -> ValueFunction:
    if grid_cache is None:
        return solve_grid(scene, cfg, settings, device, progress)
    key = hashlib.sha256((problem.problem_hash(scene, cfg) + json.dumps(numerics, sort_keys=True)).encode())
    path = Path(grid_cache) / f"{scene.name}-{key.hexdigest()[:16]}.npz"
    if path.is_file():
        try:
            return reach_io.load(path)
        except Exception:  # noqa: BLE001 - an unreadable cache entry is solved again
            path.unlink()
    vf = solve_grid(scene, cfg, settings, device, progress)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = reach_io.save(path.with_name(path.stem + ".partial.npz"), vf)
    tmp.replace(path)
    return vf


def build(scene: Scene, out: str | Path, cfg: problem.GuidanceConfig = problem.GuidanceConfig(),
          dcfg: distill.DistillConfig = distill.DistillConfig(), settings: SolverSettings = SOLVER,
          device: str = "cpu", progress=None, force: bool = False, grid_cache: str | Path | None = None) -> dict:
    """Solve, distil and export the guidance model of `scene` into `out` (nothing is left half-built).
    grid_cache: a folder where solved grids are kept by content (problem and solver numerics), so
    that a changed distillation does not solve again."""
    out = Path(out)
    numerics = {k: v for k, v in asdict(settings).items() if k != "compile"}
    key = problem.problem_hash(scene, cfg) + ":" + json.dumps([dcfg.to_dict(), numerics], sort_keys=True)
    out = check_output_place(out)
    if out.exists() and not force:
        try:
            meta = load_meta(out)
            if meta.get("build_key") == key:
                return meta               # up to date: nothing is written
        except Exception:  # noqa: BLE001 - anything unreadable is rebuilt
            pass
    # A rebuild replaces a guidance model this command made, never anything else at --out.
    check_replaceable(out, BUILD_KIND)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = make_temp_dir(out.parent, f".{out.name}.")
    try:
        t0 = time.perf_counter()
        vf = _solved_grid(scene, cfg, settings, device, progress, grid_cache, numerics)
        t_grid = time.perf_counter() - t0
        reach_io.save(tmp / GRID_FILE, vf)
        net, info = distill.train(vf.to("cpu"), cfg.dbar_max, dcfg, progress, v_trust=cfg.v_trust_m_s)
        torch.save(net.state_dict(), tmp / WEIGHTS_FILE)
        export_onnx(net, tmp / MODEL_FILE)
        metrics = distill.agreement(vf.to("cpu"), net, cfg.dbar_max, n=dcfg.eval_samples, v_trust=cfg.v_trust_m_s)
        box_lo, box_hi = distill.state_box(vf, cfg.v_trust_m_s)
        meta = {
            "build_key": key, "scene": scene.to_dict(), "scene_hash": scene.content_hash(),
            "config": cfg.to_dict(), "distill": dcfg.to_dict(), "dbar_max": cfg.dbar_max,
            "dbar_levels": cfg.dbar_levels(), "lo": list(box_lo) + [0.0], "hi": list(box_hi) + [cfg.dbar_max],
            "inputs": ["x_m", "y_m", "vx_m_s", "vy_m_s", "dbar"], "outputs": {"value": "m", "grad": "per input"},
            "hidden": list(dcfg.hidden), "grid_shape": list(vf.grid.shape),
            "grid": {"converged": vf.meta["converged"], "horizon_s": vf.meta["horizon"],
                     "max_change": vf.meta["max_change"], "steps": vf.meta["steps"]},
            "timings_s": {"grid_solve": t_grid, "distill": info["train_time_s"]},
            "metrics": metrics, "version": __version__,
        }
        (tmp / META_FILE).write_text(json.dumps(meta, indent=2) + "\n")
        meta["metrics"]["mode_agreement"] = mode_agreement(tmp, vf.to("cpu"), cfg.dbar_max,
                                                           n=max(200, dcfg.eval_samples // 25), v_trust=cfg.v_trust_m_s)
        (tmp / META_FILE).write_text(json.dumps(meta, indent=2) + "\n")
        publish_dir(tmp, out, BUILD_KIND)
        return meta
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


def check(directory: str | Path) -> dict:
    """Re-run the agreement figures of a build from its files (grid file and ONNX model)."""
    d = Path(directory)
    meta = load_meta(d)
    vf = reach_io.load(d / GRID_FILE)
    net = ValueNet(meta["lo"], meta["hi"], tuple(meta["hidden"]))
    try:
        net.load_state_dict(torch.load(d / WEIGHTS_FILE, weights_only=True))
    except Exception as exc:  # noqa: BLE001 - pickle refusals, torn files, wrong shapes
        raise GuidanceError(f"{d / WEIGHTS_FILE} is not this model's weights ({str(exc).splitlines()[0][:120]}); "
                            f"rebuild it with `safegil guidance build --force`") from None
    v_trust = meta["config"]["v_trust_m_s"]
    metrics = distill.agreement(vf, net.eval(), meta["dbar_max"], v_trust=v_trust)
    metrics["mode_agreement"] = mode_agreement(d, vf, meta["dbar_max"], v_trust=v_trust)
    # And the ONNX graph is the torch model, to float precision.
    rng = np.random.default_rng(3)
    probe = np.concatenate([np.array(meta["lo"][:4]) + (np.array(meta["hi"][:4]) - np.array(meta["lo"][:4]))
                            * rng.random((256, 4)), meta["dbar_max"] * rng.random((256, 1))], 1).astype(np.float32)
    v_onnx, _ = GuidanceRuntime(d).evaluate(probe)
    with torch.no_grad():
        v_torch = net(torch.as_tensor(probe)).numpy()
    metrics["onnx_vs_torch_max_abs_m"] = float(np.abs(v_onnx - v_torch).max())
    return metrics


def cached(scene: Scene, cache_root: str | Path = "cache/guidance",
           cfg: problem.GuidanceConfig = problem.GuidanceConfig(),
           dcfg: distill.DistillConfig = distill.DistillConfig(), settings: SolverSettings = SOLVER,
           device: str = "cpu", progress=None) -> Path:
    """The build of this scene and settings under `cache_root`, made if missing (content-keyed)."""
    key = problem.problem_hash(scene, cfg)[:12]
    out = Path(cache_root) / f"{scene.name}-{key}"
    build(scene, out, cfg, dcfg, settings, device, progress)
    return out
