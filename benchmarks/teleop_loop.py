"""The teleop loop's timing in real time against the UDP simulator, episode changes included (goals:
no period above 15 ms, period jitter p99 <= 2 ms, loop-thread CPU per step median < 0.5 ms).

Starts `safegil sim --udp PORT` as its own process, flies the scripted pilot with the guidance
network for --seconds of real time through cflib's own udp:// driver, and prints the loop period
p50, |period - 10 ms| p50/p99/max, the periods above 15 ms, the loop thread's CPU time per step (median, p99) and the
whole process's CPU per step (cflib's threads and the recorder thread included).

With --view the flight is also written to a rerun recording, as `safegil fly` always does (the
view's episode sends then run beside the loop, as the dataset's commits do).

Run: .venv/bin/python benchmarks/teleop_loop.py [--seconds 600] [--guidance DIR] [--view]
"""
from __future__ import annotations

import argparse
import os
import socket
import subprocess
import sys
import tempfile
import time

import cflib.crtp
import numpy as np

from crazy_safegil.course.scene import load_scene
from crazy_safegil.dataset.store import DatasetWriter
from crazy_safegil.guidance import build
from crazy_safegil.guidance.runtime import GuidanceRuntime
from crazy_safegil.teleop.app import FlyConfig, TeleopApp
from crazy_safegil.teleop.flight import connect
from crazy_safegil.teleop.guidance_model import RuntimeValueModel
from crazy_safegil.teleop.pilots import ScriptedPilotDevice
from crazy_safegil.teleop.rerun_view import FlightView


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seconds", type=float, default=60.0)
    ap.add_argument("--guidance", default=None, help="guidance dir (default: the cached default build of w22)")
    ap.add_argument("--view", action="store_true", help="record the rerun view too, as safegil fly does")
    args = ap.parse_args()
    scene = load_scene("w22")
    gdir = args.guidance or build.cached(scene)
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    server = subprocess.Popen([sys.executable, "-m", "crazy_safegil.cli", "sim", "--scene", "w22", "--udp", str(port),
                               "--auto-reset", "1"], stdout=subprocess.PIPE, text=True)
    try:
        server.stdout.readline()
        cflib.crtp.init_drivers()
        scf = connect(f"udp://127.0.0.1:{port}", cache_dir=tempfile.mkdtemp())
        out = tempfile.mkdtemp()
        writer = DatasetWriter(f"{out}/ds")
        episodes = max(1, int(args.seconds // 10))
        cfg = FlyConfig(scene=scene, dmax=0.3, episodes=episodes, episode_timeout_s=20.0)
        model = RuntimeValueModel(GuidanceRuntime(gdir, scene))
        view = FlightView(scene, f"{out}/flight.rrd") if args.view else None
        app = TeleopApp(scf.cf, cfg, ScriptedPilotDevice(scene), writer, model, view)
        # The state of every step, to report CPU per phase: flying steps are the guided ones, and
        # a median over all steps mixes them with the cheaper take-off and landing steps.
        states, step_fn = [], app._step

        def step(events):
            step_fn(events)
            states.append(app.state)
        app._step = step
        cpu0, wall0 = time.process_time(), time.perf_counter()
        app.run()
        process_cpu, wall = time.process_time() - cpu0, time.perf_counter() - wall0
        writer.close()
        if view is not None:
            view.close()
        scf.close_link()
        p = np.array(app.stats.periods_s[10:]) * 1000
        cpu = np.array(app.stats.cpu_s[10:]) * 1e6
        jit = np.abs(p - 10.0)
        print(f"teleop loop over UDP, {len(p)} steps ({len(p) / 100:.0f} s), {episodes} episodes, "
              f"{os.cpu_count()} cores:")
        print(f"  period p50 {np.median(p):.3f} ms; |period - 10 ms| p50 {np.median(jit):.3f} ms, "
              f"p99 {np.percentile(jit, 99):.3f} ms, max {jit.max():.2f} ms (goal p99 <= 2 ms); "
              f"overruns {app.stats.overruns}")
        print(f"  period max {p.max():.2f} ms, {int((p > 15).sum())} periods above 15 ms (goal 0); "
              f"episodes recorded {len(app.episodes)}")
        print(f"  loop-thread CPU per step: median {np.median(cpu):.0f} us, p99 {np.percentile(cpu, 99):.0f} us; "
              f"process CPU {1e6 * process_cpu / max(1, len(app.stats.cpu_s)):.0f} us per step "
              f"({100 * process_cpu / wall:.0f} % of one core)")
        cpu_all, phase = np.array(app.stats.cpu_s) * 1e6, np.array(states[:len(app.stats.cpu_s)])
        for name in ("flying", "takeoff", "landing", "idle"):
            m = phase == name
            if m.any():
                print(f"  phase {name:8s}: {m.sum():6d} steps ({100 * m.mean():.0f} %), loop-thread CPU median "
                      f"{np.median(cpu_all[m]):.0f} us, p99 {np.percentile(cpu_all[m], 99):.0f} us")
    finally:
        server.terminate()
        server.wait(5)


if __name__ == "__main__":
    main()
