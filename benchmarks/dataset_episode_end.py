"""How long `DatasetWriter.end_episode` holds the 100 Hz loop: writing a 30 s episode (3000
frames) with its statistics, the episode table and the metadata, as the dataset grows. Wall
time includes the fsyncs; CPU time is the steadier figure on a shared machine.

    .venv/bin/python benchmarks/dataset_episode_end.py [--episodes 200] [--frames 3000]
"""
from __future__ import annotations

import argparse
import tempfile
import time

import numpy as np

from crazy_safegil.dataset.store import DatasetWriter


def frame(rng, k):
    return {"time.firmware": k * 0.01, "observation.state": rng.normal(size=9),
            "observation.environment_state": rng.uniform(0, 4, 8),
            "action": rng.normal(size=2), "guidance.d": rng.normal(size=2), "guidance.dbar": 0.2,
            "guidance.value": 0.3, "command.applied": rng.normal(size=2), "command.z": 0.5, "loop.dt": 0.01,
            "flag.crashed": False, "flag.filter": False, "flag.link_lost": False}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--episodes", type=int, default=200)
    ap.add_argument("--frames", type=int, default=3000)
    args = ap.parse_args()
    rng = np.random.default_rng(0)
    frames = [frame(rng, k) for k in range(args.frames)]
    with tempfile.TemporaryDirectory() as tmp:
        w = DatasetWriter(f"{tmp}/ds")
        times, cpu = [], []
        for e in range(args.episodes):
            w.begin_episode("w22", "scripted", e, True, 0.3)
            for f in frames:
                w.add_frame(**f)
            t0, c0 = time.perf_counter(), time.process_time()
            w.end_episode("goal")
            times.append(time.perf_counter() - t0)
            cpu.append(time.process_time() - c0)
        w.close()
    ms, cpu_ms = np.array(times) * 1000, np.array(cpu) * 1000
    for lo in (0, args.episodes // 2, args.episodes - 10):
        part, part_cpu = ms[lo:lo + 10], cpu_ms[lo:lo + 10]
        print(f"end_episode, episodes {lo}..{lo + len(part) - 1} already recorded: "
              f"wall median {np.median(part):.1f} ms, "
              f"max {part.max():.1f} ms; CPU median {np.median(part_cpu):.1f} ms ({args.frames} frames each)")


if __name__ == "__main__":
    main()
