"""`safegil reach` as a fresh process vs hj-reachability 0.7.0 on Dubins `circle`, 101^3, dbar 0.5.

Both solve the avoid HJI-VI (V = min(V, l) after each RK step, ours after each stage) to convergence:
max |dV| over 0.5 s of horizon below 1e-3. hj-reachability runs "medium" accuracy (ENO2 + TVD-RK2,
global Lax-Friedrichs, CFL 0.75), with its JIT compilation counted in its wall time. Ours is the
user's command, `safegil reach dubins --scene circle --grid 101 --dbar 0.5 --out F` (default WENO3,
or --scheme eno2 for like for like), each run a fresh process timed from its start to its exit
(imports, kernel build, solve, saving the file):
    first run  empty kernel caches (what the first run on a machine pays: building stencil.c)
    cached     the same with the caches from the first run (every later run)
    compile    --fused off --compile on (the torch.compile stage), cold and warm inductor cache
Prints wall times, speed-ups against hj measured in the same run, and the IoU of {V <= 0}.

Usage: .venv/bin/python benchmarks/reach_vs_hj.py [--grid 101] [--dbar 0.5] [--schemes weno3,eno2] [--skip-compile]
Needs the `bench` extra: .venv/bin/python -m pip install hj-reachability==0.7.0 'jax[cpu]'
"""
from __future__ import annotations

import argparse
import os
import platform
import re
import resource
import subprocess
import sys
import tempfile
import time

import numpy as np


def run_ours(grid: int, dbar: float, scheme: str, cache: str, out: str, extra=()) -> dict:
    """One `safegil reach` in a fresh process with the kernel caches under `cache`; its figures."""
    env = dict(os.environ, TORCHINDUCTOR_CACHE_DIR=os.path.join(cache, "inductor"),
               SAFEGIL_KERNEL_CACHE=os.path.join(cache, "kernels"))
    cmd = [sys.executable, "-m", "crazy_safegil.cli", "reach", "dubins", "--scene", "circle", "--grid", str(grid),
           "--dbar", str(dbar), "--scheme", scheme, "--out", out, "--overwrite", *extra]
    t0, cpu0 = time.perf_counter(), resource.getrusage(resource.RUSAGE_CHILDREN)
    res = subprocess.run(cmd, env=env, capture_output=True, text=True)
    total, cpu1 = time.perf_counter() - t0, resource.getrusage(resource.RUSAGE_CHILDREN)
    if res.returncode != 0:
        sys.exit(f"our solver failed:\n{res.stdout}\n{res.stderr}")
    last = res.stdout.strip().splitlines()[-1]
    m = re.search(r"at T=([\d.]+) s \(max\|dV\|=([\d.e+-]+).*?(\d+) steps, ([\d.]+) s wall \(first step ([\d.]+) s\)",
                  last)
    from crazy_safegil.reach import io
    cpu = cpu1.ru_utime + cpu1.ru_stime - cpu0.ru_utime - cpu0.ru_stime
    return {"wall": total, "cpu": cpu, "horizon": float(m[1]), "max_change": float(m[2]), "steps": int(m[3]),
            "solve": float(m[4]), "first_step": float(m[5]), "converged": "NOT" not in last,
            "values": io.load(out).values[0].cpu().numpy()}


def run_hj(grid: int, dbar: float) -> tuple[np.ndarray, dict]:
    import hj_reachability as hj
    import jax
    import jax.numpy as jnp

    class Dubins(hj.ControlAndDisturbanceAffineDynamics):
        def __init__(self, v=1.0, umax=1.0, dmax=0.5):
            self.v = v
            super().__init__(control_mode="max", disturbance_mode="min",
                             control_space=hj.sets.Box(jnp.array([-umax]), jnp.array([umax])),
                             disturbance_space=hj.sets.Box(jnp.array([-dmax]), jnp.array([dmax])))

        def open_loop_dynamics(self, state, time):
            return jnp.array([self.v * jnp.cos(state[2]), self.v * jnp.sin(state[2]), 0.0])

        def control_jacobian(self, state, time):
            return jnp.array([[0.0], [0.0], [1.0]])

        def disturbance_jacobian(self, state, time):
            return jnp.array([[0.0], [0.0], [1.0]])

    t0, cpu0 = time.perf_counter(), time.process_time()
    g = hj.Grid.from_lattice_parameters_and_boundary_conditions(
        hj.sets.Box(np.array([-5.0, -5.0, -np.pi]), np.array([5.0, 5.0, np.pi])), (grid,) * 3, periodic_dims=2)
    target = jnp.linalg.norm(g.states[..., :2], axis=-1) - 1.0
    settings = hj.SolverSettings.with_accuracy("medium", value_postprocessor=lambda t, v: jnp.minimum(v, target))
    dyn = Dubins(dmax=dbar)
    v, t, window, tol = target, 0.0, 0.5, 1e-3
    while True:
        nv = hj.step(settings, dyn, g, t, v, t - window, progress_bar=False)
        change = float(jnp.max(jnp.abs(nv - v)))
        v, t = nv, t - window
        if change < tol or -t > 60:
            break
    jax.block_until_ready(v)
    wall = time.perf_counter() - t0
    return np.asarray(v), {"wall": wall, "cpu": time.process_time() - cpu0, "horizon": -t, "converged": change < tol,
                           "max_change": change,
                           "jax": jax.__version__}


def iou(a: np.ndarray, b: np.ndarray) -> float:
    ia, ib = a <= 0, b <= 0
    return float((ia & ib).sum() / max(1, (ia | ib).sum()))


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--grid", type=int, default=101)
    ap.add_argument("--dbar", type=float, default=0.5)
    ap.add_argument("--schemes", default="weno3,eno2", help="our upwind schemes (eno2 = like for like with hj)")
    ap.add_argument("--skip-compile", action="store_true", help="skip the torch.compile stage runs")
    args = ap.parse_args()
    try:
        import hj_reachability  # noqa: F401
    except ImportError:
        print("SKIPPED: hj_reachability is not importable. Install the benchmark extra: "
              ".venv/bin/python -m pip install hj-reachability==0.7.0 'jax[cpu]'")
        return

    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, load average "
          f"{os.getloadavg()[0]:.1f}; Dubins circle {args.grid}^3, dbar {args.dbar}, tol 1e-3 over 0.5 s")
    runs = []
    with tempfile.TemporaryDirectory() as tmp:
        for scheme in args.schemes.split(","):
            cache = os.path.join(tmp, f"cache-{scheme}")
            out = os.path.join(tmp, f"{scheme}.npz")
            runs.append((f"{scheme} first run", run_ours(args.grid, args.dbar, scheme, cache, out)))
            runs.append((f"{scheme} cached", run_ours(args.grid, args.dbar, scheme, cache, out)))
        if not args.skip_compile:
            cache = os.path.join(tmp, "cache-compile")
            out = os.path.join(tmp, "compile.npz")
            extra = ("--fused", "off", "--compile", "on")
            runs.append(("eno2 torch.compile cold", run_ours(args.grid, args.dbar, "eno2", cache, out, extra)))
            runs.append(("eno2 torch.compile warm", run_ours(args.grid, args.dbar, "eno2", cache, out, extra)))
    # jax sees every core and XLA CPU has no thread setting: it runs as it ships.
    hj_values, hjf = run_hj(args.grid, args.dbar)
    print(f"load average after: {os.getloadavg()[0]:.1f}")
    print(f"{'hj-reachability medium':<26} wall {hjf['wall']:6.2f} s (jit included, CPU {hjf['cpu']:5.1f} s), "
          f"T={hjf['horizon']:.2f} s, converged={hjf['converged']}, max|dV|={hjf['max_change']:.1e}, "
          f"jax {hjf['jax']}")
    for name, f in runs:
        print(f"ours {name:<21} wall {f['wall']:6.2f} s (CPU {f['cpu']:5.1f} s, {hjf['cpu'] / f['cpu']:4.1f}x less "
              f"than hj; solve {f['solve']:5.2f} s, first step "
              f"{f['first_step']:5.2f} s, {f['steps']:4d} steps), T={f['horizon']:.2f} s, converged={f['converged']}, "
              f"max|dV|={f['max_change']:.1e}; {hjf['wall'] / f['wall']:4.1f}x hj; "
              f"IoU {iou(f['values'], hj_values):.4f}, max |V - V_hj| {np.abs(f['values'] - hj_values).max():.3f}")


if __name__ == "__main__":
    main()
