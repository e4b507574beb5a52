"""The simulator's Python flight code against the figures measured on crazyflie-firmware's own code
(issue 34; docs/simulator.md, "Measured against the firmware").

The reference numbers and the small controller stream (the scripted pilot's first 2.5 s over w22,
with the firmware's answers to it) are in tests/data, written by
`benchmarks/firmware_vs_python.py --firmware CHECKOUT --write-test-data tests/data`. The first three
tests need no checkout; the last runs the firmware comparison itself when
CRAZY_SAFEGIL_FIRMWARE_CHECKOUT names one (with its bindings built in CHECKOUT/build).
"""
from __future__ import annotations

import importlib.util
import json
import os
import sys
from pathlib import Path

import numpy as np
import pytest

from crazy_safegil.sim import dynamics

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT / "tests" / "data"


def _bench():
    spec = importlib.util.spec_from_file_location("firmware_vs_python", ROOT / "benchmarks" / "firmware_vs_python.py")
    mod = importlib.util.module_from_spec(spec)
    sys.modules.setdefault("firmware_vs_python", mod)
    spec.loader.exec_module(mod)
    return mod


B = _bench()
REF = json.loads((DATA / B.FIGURES_FILE).read_text())
# Tolerances, from the published figures: the firmware's own step response moves by +-0.012 s in
# time constant and +-0.003 s in delay over motor time constants of 0.01-0.04 s; the first-order
# lag of the Python path must sit within that spread of the firmware's closest first-order lag.
TAU_TOL_S = 0.02
T63_TOL_S = 0.025


@pytest.mark.parametrize("axis", ["roll", "pitch"])
def test_python_attitude_step_within_the_firmware_figures(axis):
    t, y = B.python_step(dynamics.ROLL if axis == "roll" else dynamics.PITCH)
    got = B.two_point(t, y, B.STEP_DEG)
    fw = REF["step"]
    fw_tau = fw[f"firmware_{axis}_best_first_order_tau_s"]
    fw_t63 = fw[f"firmware_{axis}_tau_motor_{B.TAU_MOTOR_S:g}"]["t63_s"]
    fw_delay = fw[f"firmware_{axis}_tau_motor_{B.TAU_MOTOR_S:g}"]["delay_s"]
    assert abs(got["tau_s"] - fw_tau) <= TAU_TOL_S, (got, fw_tau)
    assert abs(got["t63_s"] - fw_t63) <= T63_TOL_S, (got, fw_t63)
    assert got["delay_s"] <= fw_delay + 0.005, (got, fw_delay)      # no more dead time than the firmware
    # the published Python figures are what this code measures
    assert got["tau_s"] == pytest.approx(REF["python_path"][f"step_{axis}"]["tau_s"], abs=0.004)


def test_filter_attitude_lag_is_the_measured_one():
    # BC + filter (collect/filter.py) decides on a first-order attitude lag: the measured one
    from crazy_safegil.collect.filter import AttitudeLag
    for axis in ("roll", "pitch"):
        assert abs(AttitudeLag().tau_s - REF["step"][f"firmware_{axis}_best_first_order_tau_s"]) <= TAU_TOL_S
    assert AttitudeLag().tau_s == dynamics.DroneParams().tau_att_s


def test_python_estimator_hover_drift_within_the_figures():
    runs = B.python_hover_drift(REF["hover_seeds"])
    drift = float(np.median([r["drift_xy_m"] for r in runs]))
    rms_vx = float(np.median([r["rms_vx"] for r in runs]))
    ref_py, ref_kal = REF["hover_median"]["python"], REF["hover_median"]["kalman"]
    assert drift == pytest.approx(ref_py["drift_xy_m"], rel=0.3)
    # of the order of the firmware Kalman's drift on ideal flow counts (not above: a real floor
    # adds texture and bias the ideal measurement model has not)
    assert 0.25 * ref_kal["drift_xy_m"] <= drift <= 1.5 * ref_kal["drift_xy_m"], (drift, ref_kal)
    assert rms_vx == pytest.approx(ref_py["rms_vx"], rel=0.2)
    assert rms_vx <= 2.5 * ref_kal["rms_vx"]


def test_python_controller_on_the_committed_stream():
    doc = json.loads((DATA / B.STREAM_FILE).read_text())
    rec = B.stream_from_json(doc)
    fw = np.array(doc["firmware_out"])
    py = B.replay_python(rec, thrust_base=36000.0)       # the firmware's thrustBase: the laws alone
    got = B.compare(py, fw, B.after_reinit(rec))
    ref = REF["stream_python_base_36000_vs_firmware"]
    assert got["roll_deg"]["rms"] <= 0.01 and got["pitch_deg"]["rms"] <= 0.01, got
    # what is left: the firmware's pidZ integral (ki 0.5), which the Python height hold leaves out
    assert got["thrust_pwm"]["rms"] <= ref["thrust_pwm"]["rms"] * 1.05 + 50.0, (got["thrust_pwm"], ref["thrust_pwm"])
    assert got["thrust_pwm"]["max"] <= ref["thrust_pwm"]["max"] * 1.05 + 50.0, (got["thrust_pwm"], ref["thrust_pwm"])
    assert got["yawrate_deg_s"]["rms"] <= ref["yawrate_deg_s"]["rms"] * 1.2 + 0.1
    # the take-off burst above 60000: the firmware's position loop saturates at UINT16_MAX only
    high = fw[:, 3] > 60000.0
    assert high.any()
    assert np.max(np.abs(py[high, 3] - fw[high, 3])) < 200.0, (py[high, 3], fw[high, 3])


CHECKOUT = os.environ.get("CRAZY_SAFEGIL_FIRMWARE_CHECKOUT")


@pytest.mark.skipif(not CHECKOUT, reason="CRAZY_SAFEGIL_FIRMWARE_CHECKOUT is not set: no crazyflie-firmware "
                                         "checkout (with its bindings built) to measure against")
def test_firmware_comparison(tmp_path):
    assert B.main(["--firmware", CHECKOUT, "--seeds", "1", "--out", str(tmp_path)]) == 0
    fig = json.loads((tmp_path / "figures.json").read_text())
    for name, v in fig["controller"].items():
        assert v["python"]["roll_deg"]["rms"] < 0.01 and v["python"]["pitch_deg"]["rms"] < 0.01, (name, v)
    for axis in ("roll", "pitch"):
        fw_tau = fig["step"][f"firmware_{axis}_best_first_order_tau_s"]
        assert abs(fw_tau - dynamics.DroneParams().tau_att_s) <= TAU_TOL_S, fw_tau
        assert fw_tau == pytest.approx(REF["step"][f"firmware_{axis}_best_first_order_tau_s"], abs=0.01)
    assert sorted(p.name for p in tmp_path.glob("*.png")) == ["attitude_step.png", "controller_replay.png",
                                                              "hover_estimate.png", "hover_velocity.png"]
    doc = json.loads((DATA / B.STREAM_FILE).read_text())
    cf, so = B.load_firmware(CHECKOUT, None)
    fw = B.replay_firmware(cf, B.FirmwareStatics(cf, so), B.stream_from_json(doc))
    if B._commit(CHECKOUT) == doc["firmware_commit"]:       # the same firmware answers the same
        assert np.allclose(fw, np.array(doc["firmware_out"]), rtol=1e-5, atol=1e-3)
