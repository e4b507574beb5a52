"""Landings over a real-time, lossy link: the touchdown speed of every landing of N episodes.

Flies the scripted pilot in real time over the UDP simulator (in this process, so the simulator's
truth is read tick by tick, tests/cfutil.Truth) behind an impaired downlink (sim/impair.py: by
default 20 % of the log samples lost, 50 ms outages every 2 s on average, up to 8 ms of jitter;
tests/rtflight.RADIO). Every episode is cut short by --timeout, so most of the session's time is
spent taking off and landing. Prints the touchdown speeds (median, p90, max; the goal is every one
below landing.TOUCHDOWN_MAX_M_S, 0.3 m/s), the motor stops above 3 cm, the episodes' outcomes and
the wall time.

Run: .venv/bin/python benchmarks/landing_realtime.py [--episodes 100] [--timeout 1] [--drop 0.2]
"""
from __future__ import annotations

import argparse
import collections
import logging
import math
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

from rtflight import RADIO, fly, udp_drone  # noqa: E402 - the tests' real-time harness

from crazy_safegil.course.frames import VZ, Z  # noqa: E402
from crazy_safegil.course.scene import load_scene  # noqa: E402
from crazy_safegil.sim.impair import ImpairmentConfig  # noqa: E402
from crazy_safegil.teleop import landing  # noqa: E402
from crazy_safegil.teleop.app import FlyConfig  # noqa: E402
from crazy_safegil.teleop.pilots import ScriptedPilotDevice  # noqa: E402

STOP_ABOVE_M = 0.03
G_M_S2 = 9.81


class Landings:
    """Every motor stop of the session as one landing: its impact speed (m/s) is the touchdown the
    simulator saw while the motors ran (cfutil.Truth), or, for a stop in the air, the free fall's
    sqrt(vz^2 + 2 g h) (the app resets the drone between episodes, often before the fall ends)."""

    def __init__(self, truth):
        self.truth, self.fw = truth, truth.fw
        self.impacts_m_s: list[float] = []
        self.stop_heights_m: list[float] = []
        self._seen_touchdowns = 0
        inner = self.fw._tick

        def tick():
            flying0 = self.fw.is_flying
            inner()
            if flying0 and not self.fw.is_flying:
                z, vz = float(self.fw.state[0, Z]), float(self.fw.state[0, VZ])
                touched = self.truth.touchdowns_m_s[self._seen_touchdowns:]
                if z > STOP_ABOVE_M or not touched:     # a drop, or a stop that never touched down
                    self.stop_heights_m.append(z)
                    self.impacts_m_s.append(math.sqrt(min(vz, 0.0) ** 2 + 2 * G_M_S2 * max(z, 0.0)))
                else:
                    self.impacts_m_s.append(max(touched))
            if not self.fw.is_flying:
                self._seen_touchdowns = len(self.truth.touchdowns_m_s)

        self.fw._tick = tick


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--episodes", type=int, default=100)
    ap.add_argument("--timeout", type=float, default=1.0, help="episode timeout (s of recorded frames)")
    ap.add_argument("--drop", type=float, default=RADIO.drop, help="probability of losing a log sample")
    ap.add_argument("--burst", type=float, default=RADIO.burst_s, help="outage length (s)")
    ap.add_argument("--bursts-per-s", type=float, default=RADIO.bursts_per_s)
    ap.add_argument("--jitter", type=float, default=RADIO.jitter_s, help="max delay of a packet (s)")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    logging.basicConfig(level=logging.ERROR)
    radio = ImpairmentConfig(args.drop, args.burst, args.bursts_per_s, args.jitter, args.seed)
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp, udp_drone("w22", args.seed, radio) as (server, truth):
        landings = Landings(truth)
        app, raised = fly(server.uri, ScriptedPilotDevice(load_scene("w22"), seed=args.seed), Path(tmp) / "ds",
                          FlyConfig(scene=load_scene("w22"), episodes=args.episodes, episode_timeout_s=args.timeout,
                                    seed=args.seed), cache_dir=Path(tmp) / "toc")
    wall = time.perf_counter() - t0
    td = np.array(landings.impacts_m_s)
    stops = [z for z in landings.stop_heights_m if z > STOP_ABOVE_M]
    outcomes = collections.Counter(e.outcome for e in app.episodes)
    print(f"landing over a real-time UDP link ({radio}), {len(app.episodes)} episodes, timeout {args.timeout} s, "
          f"wall {wall:.0f} s{'' if raised is None else f', the session raised {raised!r}'}")
    print(f"outcomes: {dict(outcomes)}; crashed: {truth.fw.crashed}")
    if td.size:
        print(f"landings: {td.size}, touchdown speed median {np.median(td):.3f} m/s, p90 {np.percentile(td, 90):.3f}, "
              f"max {td.max():.3f}; at or above {landing.TOUCHDOWN_MAX_M_S} m/s: "
              f"{int((td >= landing.TOUCHDOWN_MAX_M_S).sum())}")
    print(f"motor stops above {100 * STOP_ABOVE_M:.0f} cm: {len(stops)}"
          + (f" (heights m: median {np.median(stops):.3f}, max {max(stops):.3f})" if stops else ""))

if __name__ == "__main__":
    main()
