"""`safegil preflight`: one line per check against the simulator, each injected fault (no Flow deck, no
or another on-board guidance, a low battery, no simulator on the port) failing exactly its own line
with its fix, and the simulator's fault options (sim:// flowdeck= / battery=, `safegil sim
--no-flow-deck --battery-v`)."""
from __future__ import annotations

import os
import subprocess
import sys
import time

import pytest
from cfutil import free_udp_port

from crazy_safegil.export.guidance_c import export_guidance
from crazy_safegil.guidance.onboard import attach
from crazy_safegil.teleop import preflight

SAFEGIL = [sys.executable, "-m", "crazy_safegil.cli"]


@pytest.fixture(scope="module")
def guidance_c(coarse_guidance, tmp_path_factory):
    out = tmp_path_factory.mktemp("preflight") / "c"
    export_guidance(coarse_guidance, out, check=200)
    return out


def failed(checks):
    return [c for c in checks if c.ok is False]


def test_a_sim_drone_carrying_its_guidance_passes(sim_link, guidance_c):
    uri = "sim://w22?id=preflight-ok"
    attach(sim_link.get_drone(uri), guidance_c)          # what flashing the app does
    checks = preflight.run(uri, guidance_onboard=guidance_c)
    assert preflight.passed(checks), preflight.report(checks)
    names = [c.name for c in checks]
    assert names == ["link", "firmware", "app", "flow deck", "tof", "battery", "level", "guidance"]
    assert "layout 0x" in checks[2].value and "V at rest" in checks[5].value


def _layout_changed(drone, c_dir):
    g = attach(drone, c_dir)
    g.header = {**g.header, "layout": g.header["layout"] ^ 1}     # an app exported by another version


@pytest.mark.parametrize("query, install, name, fix", [
    ("flowdeck=0", None, "flow deck", "seat the Flow deck v2"),
    ("battery=3.3", None, "battery", "charge the battery"),
    ("", "none", "app", "tools/build_firmware.sh"),
    ("", "other layout", "app", "re-export and flash it"),
])
def test_each_injected_fault_fails_its_own_line_with_its_fix(sim_link, guidance_c, query, install, name, fix):
    uri = f"sim://w22?id=preflight-{name.replace(' ', '')}-{install}&{query}".rstrip("&")
    if install == "other layout":
        _layout_changed(sim_link.get_drone(uri), guidance_c)
    checks = preflight.run(uri, guidance_onboard=guidance_c if install else None)
    bad = failed(checks)
    assert [c.name for c in bad] == [name], preflight.report(checks)
    assert fix in bad[0].fix and bad[0].line().startswith(f"FAIL  {name}")
    assert not preflight.passed(checks)


def test_no_simulator_on_the_port_says_how_to_start_one(sim_link):
    port = free_udp_port()
    checks = preflight.run(f"udp://127.0.0.1:{port}", preflight.scene_for("sim://w22", None), connect_timeout_s=1.5)
    assert checks[0].ok is False and f"`safegil sim --udp {port}`" in checks[0].fix
    assert all(c.ok is None for c in checks[1:])          # nothing else could be checked


def _run(args, timeout=60):
    env = {**os.environ, "SDL_VIDEODRIVER": "dummy", "SDL_AUDIODRIVER": "dummy"}
    return subprocess.run([*SAFEGIL, *args], capture_output=True, text=True, timeout=timeout, env=env)


def test_the_command_exits_0_only_when_all_pass_and_the_udp_sim_takes_the_faults():
    ok = _run(["preflight", "sim://w22"])
    assert ok.returncode == 0, ok.stdout + ok.stderr
    assert ok.stdout.count("PASS") == 7 and "FAIL" not in ok.stdout and "ready to fly" in ok.stdout
    port = free_udp_port()
    sim = subprocess.Popen([*SAFEGIL, "sim", "--udp", str(port), "--no-flow-deck", "--battery-v", "3.4",
                            "--duration", "60"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        assert "simulated Crazyflie" in sim.stdout.readline()     # it serves
        t0 = time.monotonic()
        bad = _run(["preflight", f"udp://127.0.0.1:{port}", "--scene", "w22"])
        assert time.monotonic() - t0 < 30
    finally:
        sim.terminate()
        sim.wait(timeout=10)
    lines = [ln for ln in bad.stdout.splitlines() if ln.startswith("FAIL")]
    assert bad.returncode == 1, bad.stdout + bad.stderr
    assert len(lines) == 2 and lines[0].startswith("FAIL  flow deck") and "deck.bcFlow2 = 0" in lines[0]
    assert lines[1].startswith("FAIL  battery") and "3.3" in lines[1] and "charge" in lines[1]
