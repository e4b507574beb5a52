import os
import shutil
import sys
from pathlib import Path

import pytest

os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
os.environ.setdefault("SDL_AUDIODRIVER", "dummy")
os.environ.setdefault("MPLBACKEND", "Agg")
sys.path.insert(0, os.path.dirname(__file__))


@pytest.fixture
def sim_link():
    """The sim:// driver registered with cflib; every simulated drone powered off afterwards."""
    import cflib.crtp

    from crazy_safegil.sim import link

    cflib.crtp.init_drivers()
    link.register()
    yield link
    link.forget_all()


@pytest.fixture
def udp_sim():
    """A real-time simulated drone served over UDP on loopback; yields (server, uri)."""
    import cflib.crtp
    from cfutil import free_udp_port

    from crazy_safegil.course.scene import load_scene
    from crazy_safegil.sim.drone import SimulatedCrazyflie
    from crazy_safegil.sim.udp import UdpServer

    cflib.crtp.init_drivers()
    drone = SimulatedCrazyflie(load_scene("w22"), seed=1, noise_scale=0.0)
    server = UdpServer(drone, "127.0.0.1", free_udp_port()).start()
    try:
        yield server
    finally:
        server.stop()


@pytest.fixture
def pads():
    """make(kind) -> a virtual SDL pad (tests/sdl_pad.py, not yet plugged); all are unplugged after
    the test, and no event is left over for the next."""
    import pygame
    from sdl_pad import VirtualPad

    from crazy_safegil.teleop.pilots import init_pygame

    init_pygame()
    pygame.event.get()
    made = []

    def make(kind):
        made.append(VirtualPad(kind))
        return made[-1]

    yield make
    for pad in made:
        pad.unplug()
    pygame.event.get()


@pytest.fixture(scope="session")
def coarse_guidance(tmp_path_factory):
    """A coarse guidance model of w22 (seconds to build), shared by the guidance and teleop tests."""
    from dataclasses import replace

    from crazy_safegil.course.scene import load_scene
    from crazy_safegil.guidance import build, distill, problem

    out = tmp_path_factory.mktemp("guidance") / "w22"
    build.build(load_scene("w22"), out, problem.GuidanceConfig(cell_m=0.25, v_points=9, levels=3),
                distill.DistillConfig(samples=20_000, epochs=10, batch=1024, eval_samples=10_000),
                # a 3 s horizon: the tests need a plausible V of this course, not a converged one
                replace(build.SOLVER, compile=False, max_horizon=3.0))
    return out


@pytest.fixture(scope="session")
def arm_gcc():
    """arm-none-eabi-gcc with the newlib headers. Skipped where `make install` cannot install it
    (not root, no apt-get); a failure on a root Debian machine, where make install installs it."""
    from crazy_safegil.export.cross import ARM_CC, ARM_PACKAGES, INSTALL_HINT, arm_toolchain

    cc = arm_toolchain()
    if cc is not None:
        return cc
    what = f"{ARM_CC} with the newlib headers (Debian: {ARM_PACKAGES})"
    if os.geteuid() == 0 and Path("/etc/debian_version").is_file() and shutil.which("apt-get"):
        pytest.fail(f"{what} is missing although `make install` installs it on this root Debian machine; "
                    "run `sh tools/install_system_deps.sh` and read cache/install_system_deps.log")
    pytest.skip(f"{what} not installed and `make install` cannot install it here (not root or no apt-get): "
                f"Cortex-M4F build not checked; {INSTALL_HINT}")
