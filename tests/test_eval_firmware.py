"""The batched evaluation with crazyflie-firmware in the loop (sim/batch.py FirmwareBatchSim): the C
policies fly the firmware's controller and Kalman core, and the demo keeps those results apart from
the Python loops'. The flights need a firmware checkout ($CRAZY_SAFEGIL_FIRMWARE_CHECKOUT) and
skip, saying so, without one; the refusal of a Python BatchSim while
$CRAZY_SAFEGIL_FIRMWARE asks for the firmware always runs."""
from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
from test_policy_set import write
from test_sim_firmware_loop import CHECKOUT, firmware_cache, needs_checkout  # noqa: F401 - the fixture

from crazy_safegil.course.scene import load_scene
from crazy_safegil.demo import stages
from crazy_safegil.demo.config import DemoConfig
from crazy_safegil.export.evaluate import fly_batch_many
from crazy_safegil.export.host import CPolicy
from crazy_safegil.export.onboard import OnboardPolicyApp
from crazy_safegil.sim import dynamics, fwloop
from crazy_safegil.sim.batch import BatchSim, FirmwareBatchSim, open_batch
from crazy_safegil.sim.errors import SimError
from crazy_safegil.sim.firmware import Firmware, FirmwareConfig
from crazy_safegil.sim.fwloop import FIRMWARE_ENV
from crazy_safegil.sim.onboard import AppCommand, OnboardApp
from crazy_safegil.teleop.scripted import PilotStyle


def test_a_python_batch_is_refused_while_the_firmware_is_asked_for(monkeypatch):
    monkeypatch.setenv(FIRMWARE_ENV, "/nowhere")
    with pytest.raises(SimError, match="open_batch"):
        BatchSim(load_scene("w11"), 2)


@needs_checkout
def test_the_c_policies_fly_the_firmware_loops(tmp_path, monkeypatch, firmware_cache):  # noqa: F811
    """Two exported C policies side by side (one PolicySet call per step), two flights each, with the
    firmware's controller and Kalman: finite results that say which loops flew, and flights of their
    own (the Python loops fly the same starts otherwise)."""
    monkeypatch.delenv(FIRMWARE_ENV, raising=False)
    scene = load_scene("w11")
    apps = [OnboardPolicyApp(CPolicy(write(tmp_path, s)), scene.flight_height_m) for s in (1, 2)]
    fw = fly_batch_many(apps, scene, 2, seed_base=7, max_time_s=3.0, firmware=CHECKOUT)
    py = fly_batch_many(apps, scene, 2, seed_base=7, max_time_s=3.0, firmware=None)
    for f, p in zip(fw, py):
        s = f.summary()
        assert s["loops"].startswith("firmware ") and p.loops == "python"
        assert len(s["outcome"]) == 2 and all(o in ("goal", "crash", "timeout") for o in s["outcome"])
        assert all(math.isfinite(t) and 0 < t <= 3.0 for t in s["time_s"])
        assert np.isfinite(f.closest_m).all() and f.fallbacks == 0
        assert not np.array_equal(f.closest_m, p.closest_m)


@needs_checkout
def test_a_firmware_batch_starts_hovering_and_holds_its_height(firmware_cache):  # noqa: F811
    """The airborne start has settled the firmware's vz integrator (thrustBase is the 27 g drone's):
    level hover stays within 3 cm of the flight height from the first step on."""
    scene = load_scene("w11")
    sim = open_batch(scene, 2, firmware=CHECKOUT, seed=3)
    assert isinstance(sim, FirmwareBatchSim)
    sim.reset(np.array([[0.5, 1.0], [0.5, 1.4]]), airborne=True)
    low = np.inf
    for _ in range(100):
        sim.step(0.0, 0.0, scene.flight_height_m)
        low = min(low, float(sim.state[:, 2].min()))
    assert abs(low - scene.flight_height_m) < 0.03 and not sim.crashed.any()


@needs_checkout
def test_the_demo_keys_the_firmware_apart_from_the_python_loops(tmp_path, monkeypatch, firmware_cache):  # noqa: F811
    monkeypatch.delenv(FIRMWARE_ENV, raising=False)
    cfg = DemoConfig.tiny()
    fw = replace(cfg, firmware=CHECKOUT)
    assert stages.sim_loops(cfg) == "python" and stages.sim_loops(fw).startswith("firmware ")
    c, g = tmp_path / "c-policy", tmp_path / "guidance-x"
    paths = {stages._eval_path(c, "w11", k, tmp_path, g, False) for k in (cfg, fw)}
    style = PilotStyle.drawn(0)
    keys = {stages._collect_key("w11", 2, 0.3, 0, "b", style, k) for k in (cfg, fw)}
    assert len(paths) == 2 and len(keys) == 2
    monkeypatch.setenv(FIRMWARE_ENV, CHECKOUT)          # the variable alone flies (and keys) the firmware
    assert stages._eval_path(c, "w11", cfg, tmp_path, g, False) == stages._eval_path(c, "w11", fw, tmp_path, g,
                                                                                       False)


class _HoverApp(OnboardApp):
    def step(self, inputs):
        return AppCommand(0.0, 0.0, 0.5)


@needs_checkout
def test_a_drone_rebooted_mid_session_keeps_its_kalman(firmware_cache):  # noqa: F811
    """sim.reset between the episodes of a session keeps the time: the firmware's Kalman restarts at
    that time, so the take-off after a reboot flies as the first one (it started at 0, its first
    predict spanned the session so far, and the drone tumbled on take-off)."""
    fw = Firmware(load_scene("empty"), 2, FirmwareConfig(loop_factory=fwloop.make_factory(CHECKOUT)))
    fw.advance(20.0)                    # an episode on the ground
    fw.reset(keep_time=True)
    fw.set_app(_HoverApp())
    fw.advance(2.5)
    s, e = fw.state_values, fw.estimate_values
    assert s[dynamics.Z] == pytest.approx(0.5, abs=0.06) and abs(s[dynamics.ROLL]) < 0.1 and not fw.crashed
    assert abs(e[dynamics.Z] - s[dynamics.Z]) < 0.05


@needs_checkout
def test_a_drone_waiting_on_the_floor_keeps_its_estimate(firmware_cache):  # noqa: F811
    """The Flow deck reports no motion on the floor and the firmware's Kalman fuses it: after 30 s on
    the floor (a client connecting, cfclient's TOCs) the estimate is where the drone is, and a
    take-off from there flies (it drifted metres on the IMU alone and the take-off crashed)."""
    fw = Firmware(load_scene("empty"), 0, FirmwareConfig(loop_factory=fwloop.make_factory(CHECKOUT)))
    fw.advance(30.0)
    s, e = fw.state_values, fw.estimate_values
    assert math.hypot(e[dynamics.X] - s[dynamics.X], e[dynamics.Y] - s[dynamics.Y]) < 0.1     # was 16 m
    assert math.hypot(e[dynamics.VX], e[dynamics.VY]) < 0.03                                   # was 1.6 m/s
