"""Export of the onboard policy: generated C vs onnxruntime vs torch, determinism, the C flying the
simulator (batched and as the Firmware's onboard app), bad models, cross-compilation for the M4F."""
from __future__ import annotations

import json
import re

import numpy as np
import pytest
import torch
from test_policy_train import record_scripted
from torch import nn

from crazy_safegil.course.scene import load_scene
from crazy_safegil.dataset.observation import DEFAULT_FEATURES
from crazy_safegil.export import ExportError
from crazy_safegil.export.cross import CYCLES, cost, cross_compile, layers_of, memory_step_cost
from crazy_safegil.export.evaluate import fly_batch, fly_batch_many
from crazy_safegil.export.fold import fold
from crazy_safegil.export.host import CPolicy
from crazy_safegil.export.onboard import OnboardPolicyApp, TorchPolicyApp, attach
from crazy_safegil.export.writer import export_model, export_run, onnx_outputs, sample_inputs
from crazy_safegil.sim.firmware import Firmware
from crazy_safegil.sim.onboard import AppCommand, AppInputs, OnboardApp
from crazy_safegil.train import policy as P


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    base = tmp_path_factory.mktemp("export")
    record_scripted(base / "demo", "w11", episodes=8, seed=5)
    P.train_run([base / "demo"], base / "run", P.TrainConfig(epochs=20, seed=0, val_frac=0.0), progress=None)
    return base / "run"


@pytest.fixture(scope="module")
def exported(run, tmp_path_factory):
    out = tmp_path_factory.mktemp("exported")
    export_run(run, out / "policy.onnx", out / "policy_c")
    return out


@pytest.fixture(scope="module")
def cpolicy(exported):
    return CPolicy(exported / "policy_c")


def test_c_agrees_with_onnxruntime_and_torch_on_10000_inputs(run, exported, cpolicy):
    model, config = P.load_run(run)
    folded = fold(model, config["features"])
    x = sample_inputs(folded, 10_000, seed=123)          # covers the clamp range and beyond
    with torch.no_grad():
        ref_torch = model(torch.from_numpy(x)).numpy()
    ref_onnx = onnx_outputs((exported / "policy.onnx").read_bytes(), x)
    got = cpolicy.forward(x)
    np.testing.assert_allclose(got, ref_onnx, rtol=1e-4, atol=1e-5)
    np.testing.assert_allclose(got, ref_torch, rtol=1e-4, atol=1e-5)
    np.testing.assert_allclose(ref_onnx, ref_torch, rtol=1e-4, atol=1e-5)
    assert np.abs(got).max() > 1.0                          # a real signal, not all zeros


def test_export_is_deterministic_and_printed_floats_round_trip(run, exported, tmp_path):
    export_run(run, tmp_path / "again.onnx", tmp_path / "c")
    assert (tmp_path / "again.onnx").read_bytes() == (exported / "policy.onnx").read_bytes()
    for f in ("policy.h", "policy_weights.c", "policy.c"):
        assert (tmp_path / "c" / f).read_bytes() == (exported / "policy_c" / f).read_bytes()
    model, config = P.load_run(run)
    folded = fold(model, config["features"])
    text = (exported / "policy_c" / "policy_weights.c").read_text()
    head = f"policy_w0[32 * {len(DEFAULT_FEATURES)}] = {{"
    body = text[text.index(head) + len(head):]
    lits = re.findall(r"(-?[0-9.]+(?:e[-+]?\d+)?)f", body[:body.index("};")])
    assert np.array_equal(np.array(lits, dtype=np.float32), folded.layers[0].weight.reshape(-1))
    h = (exported / "policy_c" / "policy.h").read_text()
    assert f"#define POLICY_INPUT_DIM {len(DEFAULT_FEATURES)}" in h and "#define POLICY_OUTPUT_DIM 2" in h
    assert "void policy_forward(const float *in, float *out);" in h
    for i, f in enumerate(DEFAULT_FEATURES):
        assert re.search(rf"in\[\s*{i}\]\s+{f}\s", h)
    code = re.sub(r"/\*.*?\*/", "", (exported / "policy_c" / "policy.c").read_text(), flags=re.S)
    assert "static const float" in text and "malloc" not in code and "double" not in code
    assert re.findall(r"#include <(\w+\.h)>", code + h) == ["stdint.h"]    # no C library header


def test_c_command_matches_the_python_mirror_and_falls_back(run, cpolicy):
    model, config = P.load_run(run)
    rng = np.random.default_rng(0)
    n = 500
    state = np.column_stack([rng.uniform(-0.3, 4, n), rng.uniform(-1, 1, n), rng.uniform(0.4, 0.6, n),
                             rng.uniform(-0.2, 1, (n, 3)), rng.uniform(-10, 10, (n, 3))]).astype(np.float32)
    tof = rng.integers(0, 4500, (n, 8)).astype(np.uint16)
    r_c, p_c, z_c, v_c = OnboardPolicyApp(cpolicy, 0.5, 10.0).step(AppInputs(0.0, state, tof))
    r_t, p_t, z_t, v_t = TorchPolicyApp(model, config["features"], 0.5, 10.0).step(AppInputs(0.0, state, tof))
    assert v_c.all() and v_t.all() and z_c == z_t == 0.5
    np.testing.assert_allclose(r_c, r_t, atol=1e-4)
    np.testing.assert_allclose(p_c, p_t, atol=1e-4)
    assert np.abs(r_c).max() <= 10.0 and np.abs(p_c).max() <= 10.0
    bad = state[:3].copy()
    bad[0, 1] = np.nan                                    # y is an input
    bad[1, 3] = np.inf
    roll, pitch, valid, out = cpolicy.command(bad, tof[:3], 15.0)
    assert valid.tolist() == [False, False, True] and roll[:2].tolist() == [0, 0] and pitch[:2].tolist() == [0, 0]
    assert np.isnan(out[:2]).all()
    roll, pitch, valid, _ = cpolicy.command(state[:5], tof[:5], float("nan"))   # NaN cap: no tilt
    assert valid.all() and not np.abs(roll).any() and not np.abs(pitch).any()


def test_c_policy_flies_where_the_torch_policy_does(run, cpolicy):
    model, config = P.load_run(run)
    scene = load_scene("w11")
    z = scene.flight_height_m
    rt = fly_batch(TorchPolicyApp(model, config["features"], z), scene, 6, seed_base=40, max_time_s=14)
    rc = fly_batch(OnboardPolicyApp(cpolicy, z), scene, 6, seed_base=40, max_time_s=14)
    safe = [i for i, o in enumerate(rt.outcome) if o != "crash"]
    assert len(safe) >= 3, rt.outcome
    assert all(rc.outcome[i] != "crash" for i in safe), (rt.outcome, rc.outcome)
    assert rc.rate("goal") >= 0.5
    np.testing.assert_allclose(rc.closest_m[safe], rt.closest_m[safe], atol=0.05)
    s = rc.summary()
    assert set(s) >= {"collision_rate", "goal_rate", "closest_approach_m"} and rc.fallbacks == 0


class _Steer(OnboardApp):
    """Pitch forward at a fixed roll; NaN every 7th step (a fallback) when asked to."""

    def __init__(self, roll_deg, nan=False):
        self.roll_deg, self.nan, self.k = roll_deg, nan, 0

    def step(self, inputs):
        self.k += 1
        roll = np.full(len(inputs.state), float("nan") if self.nan and self.k % 7 == 0 else self.roll_deg)
        return AppCommand(roll, np.full(len(roll), 6.0), 0.5, np.isfinite(roll))


class _Radio(OnboardApp):
    def step(self, inputs):
        return None


def test_policies_flown_side_by_side_fly_as_each_alone(cpolicy):
    """fly_batch_many (the demo's evaluation: P policies in one batch) gives every policy the
    flights fly_batch gives it alone, to the bit: starts, sensor noise (BatchSim copies),
    outcomes, closest approach, end times, fallbacks and trajectories."""
    scene = load_scene("w22")
    z = scene.flight_height_m
    apps = lambda: [OnboardPolicyApp(cpolicy, z), _Steer(8.0), _Radio(), _Steer(-3.0, nan=True)]  # noqa: E731
    many = fly_batch_many(apps(), scene, 5, seed_base=77, max_time_s=6.0, keep_xy=True)
    alone = [fly_batch(a, scene, 5, seed_base=77, max_time_s=6.0, keep_xy=True) for a in apps()]
    assert {o for r in alone for o in r.outcome} >= {"crash", "timeout"}
    assert alone[3].fallbacks > 0 and len({len(r.xy) for r in alone}) > 1
    for m, a in zip(many, alone):
        assert (m.outcome, m.crash_kind, m.fallbacks) == (a.outcome, a.crash_kind, a.fallbacks)
        np.testing.assert_array_equal(m.closest_m, a.closest_m)
        np.testing.assert_array_equal(m.time_s, a.time_s)
        np.testing.assert_array_equal(m.xy, a.xy)


def test_onboard_app_flies_the_simulated_firmware_and_falls_back(exported, cpolicy, sim_link):
    drone = sim_link.get_drone("sim://w11?seed=3&lockstep=1")
    app = attach(drone.fw, exported / "policy_c")
    # As on the drone (docs/onboard_policy.md: take off first, then safegil.enable = 1): a level
    # hover at the flight height for 2 s, then the policy flies.
    policy_app, t_enable_s = app, 2.0

    class TakeOffFirst:
        def step(self, inputs):
            if inputs.t_s < t_enable_s:
                return AppCommand(0.0, 0.0, policy_app.z_m, True)
            return policy_app.step(inputs)

    drone.fw.set_app(TakeOffFirst())
    with drone.lock:
        drone.fw.advance(2.0 + 9.0)
    fw = drone.fw
    assert app.steps == pytest.approx(900, abs=2) and app.fallbacks == 0
    assert not fw.crashed and fw.state[0, 0] > 2.0           # flew down the course on its own
    assert fw.in_goal() or fw.state[0, 0] > 3.0
    # Invalid input: level hover at the set height; disabled: back to the radio.
    fb = OnboardPolicyApp(cpolicy, z_m=0.5)
    out = fb.step(AppInputs(0.0, np.array([[0, np.nan, 0.5, 0, 0, 0, 0, 0, 0]]), np.full((1, 8), 4000)))
    assert (out.roll_deg.tolist(), out.wire_pitch_deg.tolist(), out.z_m, out.valid.tolist()) == ([0.0], [0.0], 0.5,
                                                                                                 [False])
    assert fb.fallbacks == 1
    fb.enabled = False
    assert fb.step(AppInputs(0.0, np.zeros((1, 9)), np.full((1, 8), 4000))) is None
    fw2 = Firmware(load_scene("w22"), seed=1)
    fw2.set_app(fb)
    fb.enabled = True
    fw2.advance(3.0)
    assert fw2.is_flying and not fw2.crashed


def test_unsupported_models_and_nan_weights_are_refused_without_output(run, tmp_path):
    model, config = P.load_run(run)
    feats = config["features"]
    c_dir, onnx_path = tmp_path / "c", tmp_path / "p.onnx"
    gelu = P.PolicyMLP(11, (8, 8))
    gelu.bc.net[1] = nn.GELU()
    with pytest.raises(ExportError, match="GELU, which the C exporter does not support"):
        export_model(gelu, feats, onnx_path, c_dir)
    with pytest.raises(ExportError, match="ELU"):
        export_model(P.PolicyMLP(11, (8,), activation="elu"), feats, onnx_path, c_dir)
    conv = P.PolicyMLP(11, (8,))
    conv.bc.net[0] = nn.Conv1d(1, 1, 3)
    with pytest.raises(ExportError, match="Conv1d"):
        export_model(conv, feats, onnx_path, c_dir)
    with pytest.raises(ExportError, match="takes a PolicyMLP"):
        export_model(nn.LSTM(11, 2), feats, onnx_path, c_dir)
    nan = P.PolicyMLP(11, (8,))
    with torch.no_grad():
        nan.bc.net[0].weight[2, 3] = float("nan")
    with pytest.raises(ExportError, match="non-finite"):
        export_model(nan, feats, onnx_path, c_dir)
    assert not c_dir.exists() and not onnx_path.exists() and list(tmp_path.iterdir()) == []
    # An existing output keeps its old contents when a later export fails.
    export_model(model, feats, onnx_path, c_dir)
    before = {p.name: p.read_bytes() for p in c_dir.iterdir()}
    with pytest.raises(ExportError):
        export_model(nan, feats, onnx_path, c_dir)
    assert {p.name: p.read_bytes() for p in c_dir.iterdir()} == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["c", "p.onnx"]


def test_cross_compiles_for_the_cortex_m4f_within_budget(exported, run, tmp_path, arm_gcc):
    model, config = P.load_run(run)
    c = cost(layers_of(fold(model, config["features"])))
    assert c["macs"] == len(DEFAULT_FEATURES) * 32 + 2 * 32 * 32 + 32 * 2 and c["time_ms_est_168mhz"] < 0.2
    r = cross_compile(exported / "policy_c", tmp_path / "arm")   # -ffreestanding: needs no C library
    assert r["flash_bytes"] < 16 * 1024 and r["ram_bytes"] <= 512
    assert r["undefined_symbols"] == []                      # no libm, no soft double, no malloc
    # The ToF memory's step (the default policy reads it) is part of the command's time: every kept
    # (row, zone) is scanned twice (the nearest hit, then the hits around it), so its cost grows
    # with the rows kept; forward pass and memory together stay a few percent of the 10 ms period.
    from crazy_safegil.dataset import tofmemory
    m = memory_step_cost(tofmemory.SLOTS, 8)
    per_point = CYCLES["memory_scan"] + CYCLES["memory_aim"]
    assert m["distance_tests"] == 640 and m["cycles_est"] == round(
        320 * per_point + 8 * CYCLES["memory_store"] + CYCLES["memory_fixed"])
    assert memory_step_cost(80, 8)["cycles_est"] - m["cycles_est"] == round(320 * per_point)
    assert c["time_ms_est_168mhz"] + m["time_ms_est_168mhz"] < 0.25


def test_cli_export_and_sim_eval(run, tmp_path, capsys):
    from crazy_safegil.cli import main

    c_dir = tmp_path / "c"
    assert main(["export", str(run), "--onnx", str(tmp_path / "p.onnx"), "--c", str(c_dir), "--check", "2000"]) == 0
    assert "vs onnxruntime on 2000 inputs" in capsys.readouterr().out
    out = tmp_path / "eval.json"
    assert main(["sim-eval", "--policy-c", str(c_dir), "--scene", "w11", "--trials", "3", "--seed-base", "7",
                 "--max-time", "12", "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "collision rate" in text and "goal rate" in text
    s = json.loads(out.read_text())
    assert s["trials"] == 3 and s["seed_base"] == 7 and len(s["closest_approach_m"]["per_trial"]) == 3
    assert main(["export", str(tmp_path / "nope"), "--c", str(tmp_path / "c2")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "not a training run" in err[0]
    assert main(["sim-eval", "--policy-c", str(tmp_path / "nope"), "--scene", "w11"]) == 2
    assert "lacks policy.h" in capsys.readouterr().err
    old = tmp_path / "old"                                     # an export from before the ToF memory
    old.mkdir()
    for f in ("policy.h", "policy_weights.c", "policy.c"):
        (old / f).write_text((c_dir / f).read_text().replace("policy_memory_t", "policy_state_t"))
    assert main(["sim-eval", "--policy-c", str(old), "--scene", "w11"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "before the policy's ToF memory" in err[0]
