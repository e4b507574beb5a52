"""Firmware in the loop (sim/fwbindings.py, sim/fwloop.py): crazyflie-firmware's own controller, power
distribution and Kalman core in the simulated drone. The flights need a firmware checkout
($CRAZY_SAFEGIL_FIRMWARE_CHECKOUT) and skip, saying so, without one;
the bad-checkout errors always run."""
from __future__ import annotations

import os
import time
from pathlib import Path

import pytest
from cfutil import LogRecorder, open_link

from crazy_safegil.course.scene import load_scene
from crazy_safegil.sim import dynamics, fwbindings, fwloop
from crazy_safegil.sim.errors import SimError
from crazy_safegil.sim.firmware import Firmware, FirmwareConfig
from crazy_safegil.sim.onboard import AppCommand, OnboardApp

# Only where the environment names one: a test must not depend on one machine's folders.
CHECKOUT = os.environ.get("CRAZY_SAFEGIL_FIRMWARE_CHECKOUT", "")
needs_checkout = pytest.mark.skipif(
    not CHECKOUT, reason="no crazyflie-firmware checkout: set CRAZY_SAFEGIL_FIRMWARE_CHECKOUT to a clone "
                         "(git clone --recursive https://github.com/bitcraze/crazyflie-firmware) to run these")


@pytest.fixture(scope="session")
def firmware_cache(tmp_path_factory):
    """The bindings built once per session into a fresh cache (about 13 s on 2 cores)."""
    cache = tmp_path_factory.mktemp("fwcache")
    old = os.environ.get("SAFEGIL_FW_CACHE")
    os.environ["SAFEGIL_FW_CACHE"] = str(cache)
    t0 = time.monotonic()
    folder = fwbindings.build(CHECKOUT)
    yield folder, time.monotonic() - t0
    if old is None:
        os.environ.pop("SAFEGIL_FW_CACHE", None)
    else:
        os.environ["SAFEGIL_FW_CACHE"] = old


# ---------------------------------------------------------------------------- always
@pytest.mark.parametrize("what", ["missing", "not_firmware"])
def test_a_bad_checkout_is_one_line(tmp_path, what):
    path = tmp_path / "nothing" if what == "missing" else tmp_path
    with pytest.raises(SimError) as err:
        fwloop.make_factory(path)
    msg = str(err.value)
    assert "\n" not in msg and str(path) in msg
    assert ("not found" in msg) if what == "missing" else ("not a crazyflie-firmware checkout" in msg)


def test_a_checkout_without_submodules_says_how_to_fetch_them(tmp_path):
    for f in fwbindings._REQUIRED:
        (tmp_path / f).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / f).write_text("")
    with pytest.raises(SimError, match="submodule update --init"):
        fwbindings.check_checkout(tmp_path)


def test_a_bad_checkout_in_a_uri_is_one_line(sim_link, tmp_path):
    with pytest.raises(SimError, match="not found"):
        sim_link.get_drone(f"sim://empty?lockstep=1&firmware={tmp_path / 'nothing'}")


# ---------------------------------------------------------------------------- with a checkout
@needs_checkout
def test_bindings_are_cached_by_commit(firmware_cache):
    folder, _ = firmware_cache
    assert folder.name.startswith(fwbindings.checkout_key(Path(CHECKOUT))[:40])
    mtime = (folder / "cffirmware.py").stat().st_mtime_ns
    t0 = time.monotonic()
    assert fwbindings.build(CHECKOUT) == folder                  # the second call reuses the entry
    assert time.monotonic() - t0 < 2.0 and (folder / "cffirmware.py").stat().st_mtime_ns == mtime
    a, b = fwbindings.load(CHECKOUT), fwbindings.load(CHECKOUT)
    assert a._cffirmware is not b._cffirmware                   # each drone its own controller statics


@needs_checkout
def test_hover_and_setpoint_step_over_cflib_with_the_firmware_loops(sim_link, firmware_cache):
    uri = f"sim://empty?lockstep=1&seed=1&firmware={CHECKOUT}"
    scf = open_link(uri)
    try:
        drone = sim_link.get_drone(uri)
        assert isinstance(drone.fw.fil, fwloop.FirmwareLoop)
        x0, y0 = drone.fw.state_values[:2]
        rec = LogRecorder(scf.cf, "state", [("stateEstimate.z", "float"), ("stateEstimate.x", "float")])
        for _ in range(400):
            scf.cf.commander.send_hover_setpoint(0.0, 0.0, 0.0, 0.5)
        s = drone.fw.state_values
        assert s[dynamics.Z] == pytest.approx(0.5, abs=0.05)
        assert abs(s[dynamics.X] - x0) < 0.1 and abs(s[dynamics.Y] - y0) < 0.1
        rec.wait_for(300, timeout_s=10)
        assert rec.samples[-1][1]["stateEstimate.z"] == pytest.approx(0.5, abs=0.05)   # the firmware's Kalman
        for _ in range(400):                                    # a 0.5 m step forward, position setpoints
            scf.cf.commander.send_position_setpoint(x0 + 0.5, y0, 0.5, 0.0)
        s = drone.fw.state_values
        assert s[dynamics.X] == pytest.approx(x0 + 0.5, abs=0.08) and s[dynamics.Z] == pytest.approx(0.5, abs=0.05)
        assert max(drone.fw.fil.pwm) > 0.0
        rec.stop()
    finally:
        scf.close_link()


class _LeanApp(OnboardApp):
    """Leans 5 deg forward (wire pitch nose up negative) at 0.5 m after 2 s; counts its calls."""

    def __init__(self):
        self.calls = 0

    def step(self, inputs):
        self.calls += 1
        return AppCommand(0.0, -5.0 if inputs.t_s > 2.0 else 0.0, 0.5)


@needs_checkout
def test_the_onboard_app_flies_through_the_firmware_loop(firmware_cache):
    fw = Firmware(load_scene("empty"), 2, FirmwareConfig(loop_factory=fwloop.make_factory(CHECKOUT)))
    app = _LeanApp()
    fw.set_app(app)
    fw.advance(2.0)
    assert fw.state_values[dynamics.Z] == pytest.approx(0.5, abs=0.06)
    vx = fw.state_values[dynamics.VX]
    fw.advance(0.6)
    assert app.calls == 260                              # the 100 Hz app loop, as without the firmware
    assert fw.state_values[dynamics.PITCH] > 0.06       # ~5 deg nose down, flown by controllerPid
    assert fw.state_values[dynamics.VX] > vx + 0.3
