"""A long session's memory: RSS of `safegil fly`'s own path (session.fly: recorder, rerun view)
over many short scripted episodes against the lockstep simulator (sim://, in this process).

Prints RSS (MB) every --every episodes and the growth per episode and per loop step over the
second half of the session (the first half warms up allocators, caches and the dataset's files).
With --trace, tracemalloc's top growing allocation sites between the two halves (slow).

Run: .venv/bin/python benchmarks/session_memory.py [--episodes 1000] [--timeout 0.1] [--trace]
"""
from __future__ import annotations

import argparse
import logging
import tempfile
import time
import tracemalloc
from pathlib import Path

from crazy_safegil.course.scene import load_scene
from crazy_safegil.teleop.app import FlyConfig, TeleopApp
from crazy_safegil.teleop.pilots import ScriptedPilotDevice
from crazy_safegil.teleop.session import fly


def rss_mb() -> float:
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    raise RuntimeError("no VmRSS in /proc/self/status")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--episodes", type=int, default=1000)
    ap.add_argument("--timeout", type=float, default=0.1, help="episode timeout (s of recorded frames)")
    ap.add_argument("--every", type=int, default=50, help="print RSS every this many episodes")
    ap.add_argument("--trace", action="store_true", help="tracemalloc's growing sites (slow)")
    args = ap.parse_args()
    logging.basicConfig(level=logging.ERROR)
    scene = load_scene("w22")
    marks: list[tuple[int, int, float]] = []         # (episodes, loop steps, RSS MB)
    snaps = {}
    close = TeleopApp._close_episode

    def close_and_measure(self, outcome):
        close(self, outcome)
        n = len(self.episodes)
        if n % args.every == 0 or n == args.episodes // 2:
            steps = len(self.stats.cpu_s) if isinstance(self.stats.cpu_s, list) else self.stats.cpu_s.count
            marks.append((n, steps, rss_mb()))
            print(f"episode {n}: RSS {marks[-1][2]:.1f} MB", flush=True)
        if args.trace and n in (args.episodes // 2, args.episodes):
            snaps[n] = tracemalloc.take_snapshot()

    TeleopApp._close_episode = close_and_measure
    if args.trace:
        tracemalloc.start(8)
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        cfg = FlyConfig(scene=scene, episodes=args.episodes, episode_timeout_s=args.timeout)
        fly("sim://w22?lockstep=1&noise=0", cfg, ScriptedPilotDevice(scene), Path(tmp) / "ds", toc_cache=None,
            forget_sim=True)
    wall = time.perf_counter() - t0
    half = next(m for m in marks if m[0] >= args.episodes // 2)
    last = marks[-1]
    d_ep, d_steps, d_mb = last[0] - half[0], last[1] - half[1], last[2] - half[2]
    print(f"{args.episodes} episodes, {last[1]} loop steps, {wall:.0f} s: RSS {marks[0][2]:.1f} -> {last[2]:.1f} MB; "
          f"episodes {half[0]}-{last[0]}: {1000 * d_mb / max(1, d_ep):.1f} KB per episode, "
          f"{1024 * d_mb / max(1, d_steps):.3f} KB per loop step")
    if args.trace and len(snaps) == 2:
        a, b = snaps[args.episodes // 2], snaps[args.episodes]
        for stat in b.compare_to(a, "traceback")[:8]:
            print(f"{stat.size_diff / 1024:+.1f} KB in {stat.count_diff:+d} blocks")
            for line in stat.traceback.format()[-8:]:
                print("   ", line)


if __name__ == "__main__":
    main()
