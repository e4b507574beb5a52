"""`safegil preflight`: one line per check against the simulator, each injected fault (no Flow deck, no
or another on-board guidance, no or another policy app, a low battery, no pad, no simulator on the
port) failing exactly its own line with its fix, and the simulator's fault options (sim:// flowdeck= /
battery=, `safegil sim --no-flow-deck --battery-v`)."""
from __future__ import annotations

import os
import subprocess
import sys
import time

import pytest
import torch
from cfutil import free_udp_port

from crazy_safegil import cli
from crazy_safegil.dataset.observation import DEFAULT_FEATURES, parse_features
from crazy_safegil.export import onboard as policy_app
from crazy_safegil.export.guidance_c import export_guidance
from crazy_safegil.export.writer import export_model
from crazy_safegil.guidance.onboard import attach
from crazy_safegil.teleop import preflight
from crazy_safegil.train.policy import PolicyMLP

SAFEGIL = [sys.executable, "-m", "crazy_safegil.cli"]


@pytest.fixture(scope="module")
def guidance_c(coarse_guidance, tmp_path_factory):
    out = tmp_path_factory.mktemp("preflight") / "c"
    export_guidance(coarse_guidance, out, check=200)
    return out


@pytest.fixture(scope="module")
def policies(tmp_path_factory):
    """Two exported policy C folders of different input layouts: the default features and y,vx,vy,tof."""
    out = tmp_path_factory.mktemp("preflight_policy")
    torch.manual_seed(0)
    for name, features in (("default", DEFAULT_FEATURES), ("other", parse_features("y,vx,vy,tof"))):
        export_model(PolicyMLP(len(features), (8,)).eval(), features, None, out / name)
    return out / "default", out / "other"


def failed(checks):
    return [c for c in checks if c.ok is False]


def test_the_policy_on_board_passes_and_another_or_none_fails_its_own_line(sim_link, policies, capsys):
    mine, other = policies
    uri = "sim://w22?id=preflight-policy"
    policy_app.attach(sim_link.get_drone(uri), mine)      # what flashing the firmware with that policy does
    checks = preflight.run(uri, policy=mine)
    assert preflight.passed(checks), preflight.report(checks)
    assert [c.name for c in checks][:4] == ["link", "firmware", "app", "policy"]
    assert f"the policy of {mine} on board" in checks[3].value and f"{len(DEFAULT_FEATURES)} inputs" in checks[3].value
    checks = preflight.run(uri, policy=other)           # the drone carries another input layout
    bad = failed(checks)
    assert [c.name for c in bad] == ["policy"], preflight.report(checks)
    assert "another policy on board" in bad[0].value
    assert f"safegil export RUN --c {other}" in bad[0].fix and f"tools/build_firmware.sh CRAZYFLIE_BASE {other}" \
        in bad[0].fix
    # A drone without the app, through the command: exit 1, one FAIL line.
    assert cli.main(["preflight", "sim://w22?id=preflight-noapp", "--policy", str(mine)]) == 1
    lines = [ln for ln in capsys.readouterr().out.splitlines() if ln.startswith("FAIL")]
    assert len(lines) == 1 and lines[0].startswith("FAIL  policy") and "no SAFE-GIL policy app on board" in lines[0]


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


def test_the_pad_check_passes_with_a_pad_of_the_mapping(sim_link, pads):
    uri = "sim://w22?id=preflight-pad"
    pads("xbox").plug()
    checks = preflight.run(uri, pilot="gamepad", mapping="xbox")
    assert preflight.passed(checks), preflight.report(checks)
    assert checks[-1].name == "pad" and "Xbox 360 Controller (6 axes, 11 buttons), mapping xbox" in checks[-1].value


def test_the_pad_check_fails_a_pad_without_the_mappings_axes(pads):
    pads("generic").plug()                   # 4 axes: the xbox mapping's pitch is axis 4
    c = preflight.check_pad("gamepad", "xbox")
    assert c.ok is False and "(4 axes, 12 buttons)" in c.value and "`safegil pad`" in c.fix


def test_the_pad_check_fails_one_line_without_a_pad(sim_link, pads):
    checks = preflight.run("sim://w22?id=preflight-nopad", pilot="gamepad", mapping="xbox")
    bad = failed(checks)
    assert [c.name for c in bad] == ["pad"], preflight.report(checks)
    assert "no pad" in bad[0].value and "no gamepad found" in bad[0].fix
