"""On-board guidance in the loop: the exported guidance C as the simulated drone's out-of-tree
controller stage (what firmware_policy/src/guide_app.c does on the drone), and `safegil fly
--guidance-onboard`, which records the drone's own d and V."""
from __future__ import annotations

import math
import struct

import numpy as np
import pytest

from crazy_safegil.cli import main
from crazy_safegil.course.scene import load_scene
from crazy_safegil.dataset import store
from crazy_safegil.export.guidance_c import export_guidance
from crazy_safegil.guidance.onboard import OnboardGuidance
from crazy_safegil.sim.commander import ZDISTANCE
from crazy_safegil.sim.firmware import CONTROLLER_FRESH_MS, CONTROLLER_OOT, CONTROLLER_PID, DEG, Firmware
from crazy_safegil.teleop.onboard_guidance import compare_recorded_values


@pytest.fixture(scope="module")
def guidance_c(coarse_guidance, tmp_path_factory):
    out = tmp_path_factory.mktemp("onboard") / "c"
    export_guidance(coarse_guidance, out, check=200)
    return out


def hover_then(fw, seconds, roll_deg=0.0, wire_pitch_deg=0.0):
    for _ in range(int(round(seconds / 0.01))):
        assert fw.apply_generic(ZDISTANCE, struct.pack("<ffff", roll_deg, wire_pitch_deg, 0.0, 0.5)) is None
        fw.advance(0.01)


def test_the_controller_stage_adds_d_to_radio_setpoints_only(guidance_c):
    fw = Firmware(load_scene("w22"), seed=2)
    g = OnboardGuidance(guidance_c, load_scene("w22"), dmax=0.4, seed=7)
    fw.set_controller(g)
    assert fw.controller_type == CONTROLLER_OOT          # stabilizer.controller's default with a stage flashed
    hover_then(fw, 2.0, 2.0, -3.0)                       # enable = 0: the pilot's setpoint, exactly
    assert g.steps == 0 and fw.commanded_attitude_rad[:2] == pytest.approx((2.0 * DEG, 3.0 * DEG))
    g.enable = 1
    dbars = []
    for _ in range(40):
        hover_then(fw, 0.01, 2.0, -3.0)
        assert not fw.crashed
        roll, pitch, _ = fw.commanded_attitude_rad
        assert g.active == 1 and abs(abs(g.d_roll_deg) - 25.0 * g.dbar) < 1e-3
        assert abs(g.d_pitch_deg) == abs(g.d_roll_deg)
        # roll + d_roll; the user pitch (+3 deg here) + d_pitch
        assert (roll / DEG, pitch / DEG) == pytest.approx((2.0 + g.d_roll_deg, 3.0 + g.d_pitch_deg), abs=1e-4)
        assert math.isfinite(g.value_m)
        dbars.append(g.dbar)
    assert g.steps == 40 and 0.0 <= min(dbars) and max(dbars) <= 0.4 and np.std(dbars) > 0.05   # resampled
    # stabilizer.controller = PID: the stage is bypassed (guide_app.c checks controllerGetType()); 0 selects it again.
    fw.select_controller(CONTROLLER_PID)
    hover_then(fw, 0.1, 2.0, -3.0)
    assert g.steps == 40 and g.active == 0 and fw.commanded_attitude_rad[:2] == pytest.approx((2.0 * DEG, 3.0 * DEG))
    fw.select_controller(0)
    hover_then(fw, 0.01, 2.0, -3.0)
    assert fw.controller_type == CONTROLLER_OOT and g.steps == 41 and g.active == 1
    # No fresh radio setpoint (the watchdog's business): the last one rules for CONTROLLER_FRESH_MS
    # (the app's SETPOINT_FRESH_MS), then the controller stands aside.
    with_radio = g.steps
    fw.advance(0.3)
    assert 0 < g.steps - with_radio <= CONTROLLER_FRESH_MS // 10 + 1
    assert g.active == 0 and g.d_roll_deg == 0.0
    stale = g.steps
    fw.advance(0.2)
    assert g.steps == stale
    # An app flying (priority above the radio's): no disturbance on its setpoints.
    fw.reset()
    hover_then(fw, 1.0)
    with_radio = g.steps
    fw.set_app(type("Hold", (), {"step": lambda self, inputs: (0.0, 0.0, 0.5)})())
    hover_then(fw, 0.5, 2.0, -3.0)
    assert g.steps == with_radio and fw.commanded_attitude_rad[:2] == pytest.approx((0.0, 0.0))


def test_fly_guidance_onboard_records_the_drones_d_and_v(sim_link, guidance_c, coarse_guidance, tmp_path, capsys):
    on, host = tmp_path / "on", tmp_path / "host"
    base = ["fly", "--uri", "sim://w22?seed=4&lockstep=1", "--pilot", "scripted", "--episodes", "1", "--dmax", "0.3"]
    assert main([*base, "--guidance-onboard", str(guidance_c), "--out", str(on)]) == 0
    sim_link.forget_all()
    assert main([*base, "--guidance", str(coarse_guidance), "--out", str(host)]) == 0
    capsys.readouterr()
    t_on, t_host = store.read_frames(on), store.read_frames(host)
    assert t_on.column_names == t_host.column_names                 # the same dataset, whoever computes d
    d, dbar, v = (store.column(t_on, c) for c in ("guidance.d", "guidance.dbar", "guidance.value"))
    dbar = dbar.reshape(-1)
    active = np.abs(d).max(1) > 0
    assert active.mean() > 0.9 and np.isfinite(v).all()
    np.testing.assert_allclose(np.abs(d[active]), 25.0 * dbar[active, None].repeat(2, 1), atol=1e-3)
    assert 0.1 < dbar.mean() < 0.2 and dbar.max() <= 0.3                    # U(0, 0.3), resampled on the drone
    # The label is the pilot's own command at the recorded state (Algorithm 1), the drone's d apart.
    from crazy_safegil.teleop.scripted import ScriptedPilot

    st, act = store.column(t_on, "observation.state"), store.column(t_on, "action")
    intent = np.array([ScriptedPilot(load_scene("w22")).intent(*r[[0, 1, 3, 4]].astype(np.float64)) for r in st])
    # (the pilot sees the simulator's truth, the dataset holds the estimate: close, not equal)
    # (median ~1 deg: the estimate's error through the pilot's gain); a label holding the drone's d
    # too would be off by |d| = 25 dbar, a median of ~3.75 deg.
    err = np.abs(act - intent).max(1)
    assert np.median(err) < 1.5, np.median(err)
    assert store.read_episodes(on)[0]["guided"] and store.read_provenance(on)["guidance"]["mode"] == "onboard-search"
    # The same pilot, guided by the drone (search) or by the host (gradient): V distributed alike. One
    # episode each: its frames are strongly correlated, so the iid KS critical value does not apply;
    # a loose bound here (0.19 measured), the figure over many episodes from benchmarks/onboard_guidance.py.
    c = compare_recorded_values(on, host)
    assert c["ks"] < 0.35, c


def one_line(argv, capsys, match):
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and match in err[0], err


def test_fly_guidance_onboard_refuses_bad_input(sim_link, guidance_c, coarse_guidance, tmp_path, capsys, udp_sim):
    out = tmp_path / "ds"
    base = ["fly", "--pilot", "scripted", "--episodes", "1", "--out", str(out)]
    one_line([*base, "--uri", "sim://w11?lockstep=1", "--guidance-onboard", str(guidance_c)], capsys,
             "was built for scene 'w22'")
    one_line([*base, "--uri", "sim://w22?lockstep=1", "--guidance-onboard", str(tmp_path / "nope")], capsys,
             "lacks guidance.h")
    one_line([*base, "--uri", "sim://w22?lockstep=1", "--guidance-onboard", str(guidance_c), "--guidance",
              str(coarse_guidance)], capsys, "not both")
    # A drone whose firmware carries no on-board guidance (the UDP simulator serves a plain one).
    one_line([*base, "--uri", udp_sim.uri, "--scene", "w22", "--guidance-onboard", str(guidance_c)], capsys,
             "has no on-board guidance")
    assert not out.exists()
