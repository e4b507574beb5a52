"""Guidance model figures: single-query latency (goal p50 <= 50 us, p99 <= 200 us), batched
throughput, model size and FLOPs, and the grid solve of each scene: time and convergence (issue 17's
goal: converged within 60 s on 2 cores).

Run: .venv/bin/python benchmarks/guidance_runtime.py [--scenes w11,w22,w23,w22c] [--no-solve]
The models are the default `safegil guidance build` ones, cached in cache/guidance/ (built when
missing; the build's own solve time is reported from its metadata, and --resolve times it again).
"""
from __future__ import annotations

import argparse
import json
import os
import statistics
import time
from pathlib import Path

import numpy as np

from crazy_safegil.course.scene import load_scene
from crazy_safegil.guidance import build
from crazy_safegil.guidance.runtime import GuidanceRuntime


def latency_us(rt: GuidanceRuntime, n: int = 20_000) -> tuple[float, float]:
    rng = np.random.default_rng(0)
    states = rng.uniform(rt.lo, rt.hi, (n, 4)).astype(np.float32)
    dbar = rng.uniform(0, rt.dbar_max, n)
    times = np.empty(n)
    for i in range(n):
        t = time.perf_counter_ns()
        rt.query(states[i], dbar[i])
        times[i] = (time.perf_counter_ns() - t) / 1000.0
    return float(np.percentile(times, 50)), float(np.percentile(times, 99))


def throughput(rt: GuidanceRuntime, batch: int = 4096, reps: int = 20) -> float:
    rng = np.random.default_rng(1)
    states = rng.uniform(rt.lo, rt.hi, (batch, 4)).astype(np.float32)
    dbar = rng.uniform(0, rt.dbar_max, batch).astype(np.float32)
    rt.disturbance_batch(states, dbar)
    runs = []
    for _ in range(reps):
        t = time.perf_counter()
        rt.disturbance_batch(states, dbar)
        runs.append(time.perf_counter() - t)
    return batch / statistics.median(runs)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--scenes", default="w11,w22,w23,w22c")
    ap.add_argument("--resolve", action="store_true", help="time the grid solve again (not only the build's)")
    ap.add_argument("--root", default=None,
                    help="use the builds found under this folder (e.g. cache/demo/guidance) instead of cache/guidance")
    args = ap.parse_args()
    print(f"machine: {os.cpu_count()} cores, onnxruntime CPU, 1 intra-op thread per query")
    for name in args.scenes.split(","):
        scene = load_scene(name)
        found = sorted(Path(args.root).glob(f"{name}-*/guidance.json")) if args.root else []
        directory = found[-1].parent if found else build.cached(scene)
        meta = json.loads((directory / "guidance.json").read_text())
        rt = GuidanceRuntime(directory, scene)
        hidden = meta["hidden"]
        sizes = [5, *hidden, 1]
        params = sum(a * b + b for a, b in zip(sizes[:-1], sizes[1:]))
        macs = sum(a * b for a, b in zip(sizes[:-1], sizes[1:]))
        p50, p99 = latency_us(rt)
        rt_search = GuidanceRuntime(directory, scene, mode="search")
        s50, s99 = latency_us(rt_search, 5000)
        g = meta["grid"]
        line = (f"{name}: grid {meta['grid_shape']} x {len(meta['dbar_levels'])} dbar levels, solve "
                f"{meta['timings_s']['grid_solve']:.0f} s at build (converged {g['converged']}, max|dV| "
                f"{1000 * g['max_change']:.1f} mm at T = {g['horizon_s']:.1f} s), distil "
                f"{meta['timings_s']['distill']:.0f} s; "
                f"net {'x'.join(map(str, hidden))} tanh: {params} parameters ({4 * params / 1024:.1f} KiB float32), "
                f"{2 * macs} FLOPs per V (x2 with the gradient), ONNX file "
                f"{(directory / 'value_net.onnx').stat().st_size / 1024:.1f} KiB; "
                f"query p50 {p50:.1f} us / p99 {p99:.1f} us (gradient mode), {s50:.1f} / {s99:.1f} us (search); "
                f"batched {throughput(rt) / 1e6:.2f} M states/s")
        if args.resolve:
            t = time.perf_counter()
            vf = build.solve_grid(scene, build.problem.GuidanceConfig())
            line += (f"; solve again (`guidance build` defaults, grid {list(vf.grid.shape)}) "
                     f"{time.perf_counter() - t:.0f} s, converged {vf.meta['converged']}, max|dV| "
                     f"{1000 * vf.meta['max_change']:.1f} mm")
        print(line, flush=True)


if __name__ == "__main__":
    main()
