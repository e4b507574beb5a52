"""The guidance model: build, runtime bounds and failure modes, and its effect on a flight."""
from __future__ import annotations

import json
import math

import numpy as np
import pytest

from crazy_safegil.course.scene import load_scene
from crazy_safegil.guidance import build
from crazy_safegil.guidance.runtime import GuidanceError, GuidanceRuntime
from crazy_safegil.sim.batch import BatchSim
from crazy_safegil.teleop.scripted import ScriptedPilot


def test_build_writes_model_grid_and_meta(coarse_guidance):
    for name in ("value_net.onnx", "values.npz", "guidance.json", "value_net.pt"):
        assert (coarse_guidance / name).is_file()
    rt = GuidanceRuntime(coarse_guidance, load_scene("w22"))
    assert rt.meta["scene_hash"] == load_scene("w22").content_hash()
    m = rt.meta["metrics"]
    # The search steps a held acceleration over 0.2 s and compares V there; the gradient rule is its
    # first-order form. They part where V barely depends on d (about a third of these states).
    assert m["sign_agreement"] > 0.7 and m["mode_agreement"] > 0.55
    again = build.check(coarse_guidance)
    assert again["onnx_vs_torch_max_abs_m"] < 1e-4
    assert abs(again["value_mae_m"] - m["value_mae_m"]) < 0.02


def test_safe_control_leans_up_the_value_gradient_and_d_star_down(coarse_guidance):
    """The sign conventions (course/frames.py): pitch accelerates +x, roll accelerates -y. The safe
    control climbs V over the lookahead (dV/dv + h/2 dV/dp), the disturbance descends it."""
    from crazy_safegil.guidance.runtime import LOOKAHEAD_S, push_gradient
    from crazy_safegil.teleop.guidance_model import RuntimeValueModel

    rt = GuidanceRuntime(coarse_guidance, load_scene("w22"))
    model = RuntimeValueModel(rt, safe_angle_deg=10.0)
    rng = np.random.default_rng(4)
    x = (rt.lo + (rt.hi - rt.lo) * rng.random((200, 4))).astype(np.float32)
    b = np.full(200, rt.dbar_max, np.float32)
    _, g = rt.evaluate(np.concatenate([x, b[:, None]], 1))
    u, d = model.optimal_control(x, b), model.optimal_disturbance(x, b)
    p = g[:, 2:4] + 0.5 * LOOKAHEAD_S * g[:, 0:2]
    np.testing.assert_array_equal(push_gradient(g), p)
    np.testing.assert_array_equal(u, np.stack([-10.0 * np.sign(p[:, 1]), 10.0 * np.sign(p[:, 0])], 1))
    # the planar model's accelerations: ax = g tan(pitch), ay = -g tan(roll)
    accel = lambda a: np.stack([np.tan(np.radians(a[:, 1])), -np.tan(np.radians(a[:, 0]))], 1)  # noqa: E731
    assert ((accel(u) * p).sum(1) >= 0).all() and ((accel(d) * p).sum(1) <= 0).all()
    assert ((accel(u) * p).sum(1) > 0).mean() > 0.9


def test_disturbance_is_bounded_and_zero_at_zero_dbar(coarse_guidance):
    rt = GuidanceRuntime(coarse_guidance)
    rng = np.random.default_rng(0)
    for _ in range(300):
        state = rng.uniform([-2, -3, -3, -3], [7, 3, 3, 3])       # also far outside the model's box
        dbar = rng.uniform(-0.2, 0.8)
        out = rt.query(state, dbar, command_deg=rng.uniform(-20, 20, 2))
        bound = min(max(dbar, 0.0), rt.dbar_max) * rt.d_scale_deg
        assert abs(out.d_roll_deg) <= bound + 1e-9 and abs(out.d_pitch_deg) <= bound + 1e-9
        assert math.isfinite(out.value_m)
    zero = rt.query([1.0, 0.3, 0.5, 0.0], 0.0)
    assert (zero.d_roll_deg, zero.d_pitch_deg) == (0.0, 0.0) and math.isfinite(zero.value_m)
    assert rt.query([9.0, 0.0, 0.0, 0.0], 0.2).clamped and rt.clamped_inputs >= 1


def test_nan_state_gives_zero_disturbance_and_is_counted(coarse_guidance):
    rt = GuidanceRuntime(coarse_guidance, mode="search")
    for bad in ([math.nan, 0, 0, 0], [0, math.inf, 0, 0]):
        out = rt.query(bad, 0.3)
        assert (out.d_roll_deg, out.d_pitch_deg) == (0.0, 0.0) and not out.valid
    assert rt.query([0, 0, 0, 0], math.nan).d_roll_deg == 0.0
    assert rt.invalid_inputs == 3


def test_the_loops_one_state_path_is_the_batch_path(coarse_guidance):
    # The teleop loop asks for one state at a time through Python floats (RuntimeValueModel's
    # one-state path): the same d* and V, bit for bit, as the batched arrays; the same counts.
    from crazy_safegil.teleop.guidance_model import RuntimeValueModel

    one, batch = (RuntimeValueModel(GuidanceRuntime(coarse_guidance)) for _ in range(2))
    rng = np.random.default_rng(5)
    states = rng.uniform([-2, -3, -3, -3], [7, 3, 3, 3], (400, 4)).astype(np.float32)
    states[::50, 1] = np.nan
    dbar = rng.uniform(0.0, 0.5, 400).astype(np.float32)
    d_batch, v_batch = batch.optimal_disturbance(states, dbar), batch.value(states, dbar)
    for k in range(400):
        d, v = one.optimal_disturbance(states[k], dbar[k:k + 1]), one.value(states[k], dbar[k:k + 1])
        assert np.array_equal(d[0], d_batch[k]) and np.array_equal(v, v_batch[k:k + 1], equal_nan=True), k
    assert (one.runtime.invalid_inputs, one.runtime.clamped_inputs) == \
        (batch.runtime.invalid_inputs, batch.runtime.clamped_inputs) and one.runtime.invalid_inputs == 8


@pytest.mark.parametrize("hidden", [(64, 64, 64), (8, 1), (1,), (5, 3)])
def test_the_loops_trimmed_graph_gives_the_batch_numbers(coarse_guidance, tmp_path, hidden):
    # disturbance_one runs the graph less its batch-size bookkeeping (the Expand of the output
    # weight): d* and V of the batch path bit for bit, narrow layers (width 1) included.
    import shutil

    import torch

    from crazy_safegil.guidance.build import export_onnx
    from crazy_safegil.guidance.network import ValueNet

    model_dir = tmp_path / "g"
    shutil.copytree(coarse_guidance, model_dir)
    rt0 = GuidanceRuntime(coarse_guidance)
    torch.manual_seed(sum(hidden))
    export_onnx(ValueNet(np.append(rt0.lo, 0.0), np.append(rt0.hi, rt0.dbar_max), hidden, 0.7), model_dir /
                "value_net.onnx")
    rt = GuidanceRuntime(model_dir)
    # The trimmed graph is in use where its outputs are the batch path's; with a last hidden layer of
    # width 1 onnxruntime optimizes it otherwise (the last bit differs), and the load check keeps it whole.
    assert (rt._session_one is not rt.session) == (hidden[-1] > 1)
    rng = np.random.default_rng(4)
    states = rng.uniform([-2, -3, -3, -3], [7, 3, 3, 3], (300, 4)).astype(np.float32)
    dbar = rng.uniform(0.0, 0.5, 300).astype(np.float32)
    d_batch, v_batch = rt.disturbance_batch(states, dbar)
    for k in range(300):
        d_roll, d_pitch, v = rt.disturbance_one(*states[k].tolist(), float(dbar[k]))
        assert np.float32(v).tobytes() == v_batch[k].tobytes(), (hidden, k)
        assert np.array([d_roll, d_pitch], np.float32).tobytes() == d_batch[k].astype(np.float32).tobytes(), k


def test_the_loops_float_step_is_guided_action(coarse_guidance):
    # The teleop step runs Algorithm 1 in Python floats (guided_action_one): the applied command,
    # d, dbar and V of guided_action on arrays, bit for bit (signed zeros and NaN included), guided,
    # at dmax 0 and unguided with V recorded, with the same draws and the same counts.
    from crazy_safegil.collect import SafeGILSource, ZeroSource, guided_action
    from crazy_safegil.collect.safegil import guided_action_one
    from crazy_safegil.teleop.draws import UniformAhead
    from crazy_safegil.teleop.guidance_model import RuntimeValueModel

    def bits(*values):
        return b"".join(np.asarray(v, dtype=np.float64).tobytes() for v in values)

    rng = np.random.default_rng(8)
    states = rng.uniform([-2, -3, -3, -3], [7, 3, 3, 3], (300, 4))
    states[::40, 2] = np.nan
    pilot = rng.uniform(-15, 15, (300, 2))
    for dmax, guided in ((0.3, True), (0.0, True), (0.3, False)):
        one, arrays = (RuntimeValueModel(GuidanceRuntime(coarse_guidance)) for _ in range(2))
        src_one, src_arr = (SafeGILSource(m, dmax) if guided else ZeroSource() for m in (one, arrays))
        draws_one, draws_arr = UniformAhead(np.random.default_rng(3)), UniformAhead(np.random.default_rng(3))
        for k in range(300):
            a1, r1 = guided_action_one(tuple(states[k].tolist()), tuple(pilot[k].tolist()), src_one, draws_one,
                                       value_model=one)
            a2, r2 = guided_action(states[k], pilot[k], src_arr, draws_arr, value_model=arrays)
            assert bits(a1, r1.d, r1.dbar, r1.value) == bits(a2, r2.d, r2.dbar, r2.value), (dmax, guided, k)
        assert (one.runtime.invalid_inputs, one.runtime.clamped_inputs) == \
            (arrays.runtime.invalid_inputs, arrays.runtime.clamped_inputs)


def test_model_of_another_scene_refuses_to_load(coarse_guidance):
    with pytest.raises(GuidanceError, match="built for scene 'w22'"):
        GuidanceRuntime(coarse_guidance, load_scene("w11"))


def test_gradient_and_search_modes_agree_on_most_states(coarse_guidance):
    # The search compares V after a held acceleration over LOOKAHEAD_S = 0.2 s; the gradient rule is
    # its first-order form, and the two part where V barely depends on d.
    assert build.mode_agreement(coarse_guidance, __import__("crazy_safegil.reach.io", fromlist=["load"]).load(
        coarse_guidance / "values.npz"), 0.5, n=400, v_trust=1.5) > 0.55


def fly(scene, seed, runtime=None, dmax=0.3, steps=1200):
    """Scripted pilot in the batched simulator; returns the closest approach (m)."""
    sim = BatchSim(scene, 1)
    rng = np.random.default_rng(seed)
    lo, hi = np.array(scene.start_lo_m), np.array(scene.start_hi_m)
    sim.reset(lo + (hi - lo) * rng.random(2), airborne=True)
    pilot = ScriptedPilot(scene, seed=seed)
    closest = math.inf
    for _ in range(steps):
        s = sim.state[0]
        roll, pitch = pilot.command(s[0], s[1], s[3], s[4])
        if runtime is not None:
            d = runtime.query((s[0], s[1], s[3], s[4]), rng.uniform(0, dmax))
            roll, pitch = roll + d.d_roll_deg, pitch + d.d_pitch_deg
        sim.step(math.radians(roll), math.radians(pitch), scene.flight_height_m)
        closest = min(closest, float(sim.clearance_m()[0]))
        if sim.crashed[0] or sim.reached_goal[0]:
            break
    return closest


def test_guidance_pushes_the_drone_towards_the_obstacles(coarse_guidance):
    scene = load_scene("w22")
    rt = GuidanceRuntime(coarse_guidance, scene)
    plain = [fly(scene, s) for s in range(4)]
    guided = [fly(scene, s, rt) for s in range(4)]
    assert np.mean(guided) < np.mean(plain) - 0.03, (plain, guided)


def test_network_value_is_the_grid_value_without_offset(coarse_guidance):
    """The distilled V against the grid V at random states of the trusted box: within the build's
    own stated error, no bias, and the right sign inside a cylinder and in open space at hover."""
    import torch

    from crazy_safegil.export.guidance_c import load_value_net
    from crazy_safegil.reach import io as reach_io

    meta = json.loads((coarse_guidance / "guidance.json").read_text())
    rt = GuidanceRuntime(coarse_guidance, load_scene("w22"))
    vf = reach_io.load(coarse_guidance / "values.npz")
    rng = np.random.default_rng(11)
    x = (rt.lo + (rt.hi - rt.lo) * rng.random((4000, 4))).astype(np.float32)
    b = (rt.dbar_max * rng.random(4000)).astype(np.float32)
    v_net, _ = rt.evaluate(np.concatenate([x, b[:, None]], 1))
    v_grid = vf.value(torch.as_tensor(x), torch.as_tensor(b)).numpy()
    err = v_net - v_grid
    stated = meta["metrics"]["value_mae_m"]
    assert np.abs(err).mean() < 1.5 * stated + 0.005
    assert abs(float(err.mean())) < max(0.5 * stated, 0.01)
    # its sign where the grid's is clear: inside cylinders, walls, and open space alike
    clear = np.abs(v_grid) > 0.1
    assert (np.sign(v_net[clear]) == np.sign(v_grid[clear])).mean() > 0.9
    scene = load_scene("w22")
    probe = np.array([[scene.start_center_m[0], scene.start_center_m[1], 0.0, 0.0, 0.0]], np.float32)
    assert rt.evaluate(probe)[0][0] > 0.1           # hovering at the start is safe
    # The grid check above only sees an offset beyond the coarse build's own error (about 7 cm here);
    # what the runtime answers must also be the distilled network itself, to float precision.
    net, _ = load_value_net(coarse_guidance)
    with torch.no_grad():
        v_torch = net(torch.as_tensor(np.concatenate([x, b[:, None]], 1))).numpy()
    np.testing.assert_allclose(v_net, v_torch, atol=1e-4)


def test_failure_distance_is_less_the_cylinder_radius_the_drones_and_the_margin():
    """Issue 30: cylinders grown by the margin alone (the drone's radius left out) passed the suite.
    l(x) at known points of w22 is the distance to a cylinder's centre (or to the wall) less the
    cylinder's radius (none for a wall), the drone's radius and the margin."""
    from dataclasses import replace

    from crazy_safegil.course import geometry
    from crazy_safegil.course.body import DRONE_RADIUS_M
    from crazy_safegil.guidance import problem

    scene = load_scene("w22")
    cfg = problem.GuidanceConfig()
    assert (DRONE_RADIUS_M, cfg.drone_radius_m, cfg.margin_m) == (0.06, 0.06, 0.05)
    cyl = scene.cylinders[0]
    assert (cyl.x_m, cyl.y_m, cyl.radius_m) == (1.5, 0.55, 0.165)
    pts = np.array([[1.5 + 0.3, 0.55 + 0.4],     # 0.5 m from that cylinder's centre (nearest part)
                    [1.5 - 0.165 - 0.3, 0.55],   # 0.3 m from its surface
                    [1.5, 0.55],                 # its centre
                    [0.5, 1.2]])                 # 0.3 m from the wall y = 1.5 (cylinders over 1 m away)
    want = np.array([0.5 - 0.165 - 0.06 - 0.05, 0.3 - 0.06 - 0.05, -0.165 - 0.06 - 0.05, 0.3 - 0.06 - 0.05])
    assert problem.clearance_fn(scene, cfg)(pts) == pytest.approx(want, abs=1e-9)
    # Each term on its own: a bigger drone or margin shrinks l by exactly the difference.
    assert problem.clearance_fn(scene, replace(cfg, drone_radius_m=0.1))(pts) == pytest.approx(want - 0.04, abs=1e-9)
    assert problem.clearance_fn(scene, replace(cfg, margin_m=0.0))(pts) == pytest.approx(want + 0.05, abs=1e-9)
    # The course's own clearance (the drone's body, no margin) agrees off the walls.
    assert geometry.clearance_m(pts[:3], scene) - cfg.margin_m == pytest.approx(want[:3], abs=1e-9)


def test_cli_build_of_an_up_to_date_folder_says_it_kept_it(coarse_guidance, tmp_path, capsys, monkeypatch):
    import shutil
    from dataclasses import replace

    from crazy_safegil.cli import main
    from crazy_safegil.guidance import distill, problem

    out = tmp_path / "g"
    shutil.copytree(coarse_guidance, out)
    real = build.build

    def as_the_fixture(scene, out, cfg, dcfg, settings, *a, **k):
        # The coarse_guidance fixture's settings (conftest.py), which no command-line flag gives.
        return real(scene, out, problem.GuidanceConfig(cell_m=0.25, v_points=9, levels=3),
                    distill.DistillConfig(samples=20_000, epochs=10, batch=1024, eval_samples=10_000),
                    replace(build.SOLVER, compile=False, max_horizon=3.0), *a, **k)

    def no_solve(*a, **k):
        raise AssertionError("an up-to-date folder was solved again")

    monkeypatch.setattr(build, "build", as_the_fixture)
    monkeypatch.setattr(build, "_solved_grid", no_solve)
    assert main(["guidance", "build", "--scene", "w22", "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert text.startswith(f"up to date: kept {out} (built ") and "for scene w22" in text, text
    assert "solve " not in text and "value MAE" in text, text


def test_cli_check_prints_the_build_summary_and_json_on_request(coarse_guidance, capsys, monkeypatch):
    from crazy_safegil.cli import main

    real, once = build.check, {}
    monkeypatch.setattr(build, "check", lambda d: once.setdefault("m", real(d)))   # measured once, printed twice
    assert main(["guidance", "check", str(coarse_guidance)]) == 0
    text = capsys.readouterr().out
    assert text.startswith("guidance for scene w22 in ") and not text.lstrip().startswith("{"), text
    assert "value MAE" in text and "mode agreement" in text and "ONNX vs torch" in text, text
    assert main(["guidance", "check", str(coarse_guidance), "--json"]) == 0
    assert json.loads(capsys.readouterr().out) == once["m"]
