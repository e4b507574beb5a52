"""The app flown in real time over the UDP simulator, its downlink impaired (sim/impair.py), the
simulator's truth watched tick by tick (cfutil.Truth): how a pilot's flights meet a radio.

Used by tests/test_fly_realtime.py and benchmarks/landing_realtime.py.
"""
from __future__ import annotations

import contextlib

from cfutil import Truth, fly_app, free_udp_port

from crazy_safegil.course.scene import load_scene
from crazy_safegil.sim.drone import SimulatedCrazyflie
from crazy_safegil.sim.impair import Impairment, ImpairmentConfig
from crazy_safegil.sim.udp import UdpServer
from crazy_safegil.teleop.app import FlyConfig

# 20 % of the log samples lost, a 50 ms outage every 2 s on average, each packet up to 8 ms late.
# The outages stay well under the app's 100 ms link timeout (a lost sample next to one adds 10 ms,
# the jitter up to 8): a longer silence ends the episode as a lost link, an ending of its own.
RADIO = ImpairmentConfig(drop=0.2, burst_s=0.05, bursts_per_s=0.5, jitter_s=0.008)


@contextlib.contextmanager
def udp_drone(scene: str = "w22", seed: int = 0, impairment: ImpairmentConfig = RADIO, noise: float = 1.0):
    """A real-time simulated drone on loopback UDP behind the impaired downlink: yields
    (server, Truth); everything stopped on exit."""
    import cflib.crtp

    cflib.crtp.init_drivers()
    drone = SimulatedCrazyflie(load_scene(scene), seed=seed, noise_scale=noise)
    truth = Truth(drone)
    server = UdpServer(drone, "127.0.0.1", free_udp_port())
    imp = Impairment(impairment)
    drone.sink = imp.wrap(drone.sink)
    imp.start()
    server.start()
    try:
        yield server, truth
    finally:
        server.stop()
        imp.stop()


def fly(uri: str, pilot, out, cfg: FlyConfig, cache_dir=None):
    """The app over cflib in real time; returns (app, the exception run() raised or None)."""
    return fly_app(uri, pilot, out, cfg, lockstep=False, cache_dir=cache_dir)
