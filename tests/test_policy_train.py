"""BC training of the onboard policy from recorded datasets: features, split, run directory, errors.

`record_scripted` (also used by the export tests) records demonstrations the way the teleop app
does, with the scripted pilot flying drones of the batched simulator: observation.state is the
flow-deck estimate (deg, pitch in the user sense), observation.environment_state the ToF row in m
(15 Hz, held), action the pilot's roll/pitch.
"""
from __future__ import annotations

import json
import math

import numpy as np
import pytest
import torch

from crazy_safegil.course import geometry
from crazy_safegil.course.scene import load_scene
from crazy_safegil.dataset import observation as O
from crazy_safegil.dataset.store import DatasetWriter
from crazy_safegil.sim.batch import BatchSim
from crazy_safegil.sim.sensors import SensorNoise
from crazy_safegil.teleop.scripted import ScriptedPilot
from crazy_safegil.train import policy as P

DEG = math.pi / 180.0


def record_scripted(root, scene_name="w11", episodes=4, seed=0, max_time_s=16.0):
    """Fly `episodes` scripted demonstrations at once and write them as a dataset at root."""
    scene = load_scene(scene_name)
    sim = BatchSim(scene, episodes, noise=SensorNoise(), seed=seed)
    lo, hi = np.array(scene.start_lo_m), np.array(scene.start_hi_m)
    xy0 = np.array([lo + (hi - lo) * np.random.default_rng(seed * 1000 + e).random(2) for e in range(episodes)])
    sim.reset(xy0, airborne=True)
    pilots = [ScriptedPilot(scene, seed=seed * 1000 + e) for e in range(episodes)]
    frames = [[] for _ in range(episodes)]
    done = np.zeros(episodes, bool)
    outcome = ["timeout"] * episodes
    held = np.zeros(episodes)
    for k in range(int(max_time_s / 0.01)):
        tof = sim.held_tof_row_mm()
        est, s = sim.estimate(), sim.state
        cmd = np.array([p.command(s[i, 0], s[i, 1], s[i, 3], s[i, 4]) for i, p in enumerate(pilots)])
        for i in np.nonzero(~done)[0]:
            st = est[i].copy()
            st[6:9] /= DEG
            frames[i].append({"time.firmware": k * 0.01, "observation.state": st,
                              "observation.environment_state": tof[i] / 1000.0,
                              "action": cmd[i], "command.applied": cmd[i], "command.z": scene.flight_height_m,
                              "loop.dt": 0.01, "guidance.d": [0.0, 0.0], "guidance.dbar": 0.0,
                              "flag.crashed": False, "flag.filter": False, "flag.link_lost": False})
        sim.step(cmd[:, 0] * DEG, cmd[:, 1] * DEG, scene.flight_height_m)
        # the goal is a stop in the box, as for the teleop app's episodes (course.geometry)
        s = sim.state
        held = geometry.goal_held_s(held, geometry.stopped_in_goal(s[:, 0], s[:, 1], s[:, 3], s[:, 4], scene), 0.01)
        for i in np.nonzero(~done & (sim.crashed | geometry.reached_goal(held)))[0]:
            outcome[i] = "crashed" if sim.crashed[i] else "goal"
            done[i] = True
        if done.all():
            break
    w = DatasetWriter(root)
    for e in range(episodes):
        w.begin_episode(scene_name, "scripted", seed * 1000 + e, False, 0.0)
        for f in frames[e]:
            w.add_frame(**f)
        w.end_episode(outcome[e])
    w.close()
    return outcome


@pytest.fixture(scope="module")
def demos(tmp_path_factory):
    root = tmp_path_factory.mktemp("demos") / "w11"
    record_scripted(root, "w11", episodes=4, seed=1)
    return root


def test_features_parse_and_mirror_the_log_convention():
    assert O.parse_features("y,vx,vy,tof,seen") == O.DEFAULT_FEATURES
    assert O.parse_features("state")[:3] == ("x", "y", "z")
    with pytest.raises(O.FeatureError, match="unknown feature 'speed'"):
        O.parse_features("y,speed")
    with pytest.raises(O.FeatureError, match="twice"):
        O.parse_features("y,y")
    log = np.array([[1, 2, 0.5, 0.1, 0.2, 0.0, 3.0, -4.0, 5.0]], np.float32)   # log pitch -4 = nose down
    raw = O.raw_from_log(log, np.array([[100, 4000, 5000, 0, 1, 2, 3, 65535]]))
    assert raw[0, 7] == 4.0                                  # user pitch: +4 = forward
    assert raw[0, 9:17].tolist() == pytest.approx([0.1, 4.0, 4.0, 0.0, 0.001, 0.002, 0.003, 4.0])
    assert np.isnan(raw[0, 17:]).all()                       # no memory given: its inputs are NaN


def test_split_is_by_episode_and_seeded():
    tr, va = P.split_episodes(10, 0.2, seed=3)
    assert len(va) == 2 and not set(tr) & set(va) and sorted(tr + va) == list(range(10))
    assert P.split_episodes(10, 0.2, seed=3) == (tr, va)
    assert P.split_episodes(1, 0.2, seed=0) == ([0], [])


def test_train_run_writes_state_dict_config_and_curves(demos, tmp_path):
    cfg = P.TrainConfig(epochs=3, hidden=(16, 16), seed=0)
    run = tmp_path / "run"
    config = P.train_run([demos], run, cfg, progress=None)
    assert sorted(p.name for p in run.iterdir()) == [".safegil-output.json", "config.json", "curves.png", "model.pt"]
    c = json.loads((run / "config.json").read_text())
    assert c["features"] == list(O.DEFAULT_FEATURES) and c["model"]["hidden"] == [16, 16]
    h = c["history"]
    assert h["steps"] == 3 * math.ceil(h["train_frames"] / 256) and len(h["step"]) >= 2
    assert len(h["val_episodes"]) == 1 and len(h["train_episodes"]) == 3
    assert set(h["val_episodes"]).isdisjoint(h["train_episodes"])
    sd = torch.load(run / "model.pt", weights_only=True)      # plain tensors, no pickled objects
    assert "bc.in_mean" in sd and "bc.net.0.weight" in sd and "in_lo" in sd
    model, cfg2 = P.load_run(run)
    x = torch.zeros(1, len(O.DEFAULT_FEATURES)) + 1.0
    assert torch.isfinite(model(x)).all()
    assert config["data"]["frames"] == sum(e["frames"] for e in c["data"]["episodes"])
    # Same seed, same weights: training is reproducible.
    P.train_run([demos], tmp_path / "run2", cfg, progress=None)
    sd2 = torch.load(tmp_path / "run2" / "model.pt", weights_only=True)
    assert all(torch.equal(sd[k], sd2[k]) for k in sd)
    with pytest.raises(P.TrainError, match="not empty"):
        P.train_run([demos], run, cfg, progress=None)


def test_bc_learns_the_pilot(demos, tmp_path):
    demo = P.load_demonstrations([demos])
    model, hist = P.fit(demo, P.TrainConfig(epochs=25, seed=0), progress=None)
    std = demo.action.std(0)
    assert (np.array(hist["train_rmse_deg"]) < 0.6 * std).all()    # well below predicting the mean
    assert hist["val_mse_norm"][-1] < 0.6 and hist["best_step"] >= 1


def test_bad_datasets_give_one_clear_error(tmp_path):
    from crazy_safegil.dataset.store import DatasetError

    with pytest.raises(DatasetError, match="not a dataset"):
        P.load_demonstrations([tmp_path / "nothing"])
    empty = tmp_path / "empty"
    DatasetWriter(empty).close()
    with pytest.raises(P.TrainError, match="no usable frames"):
        P.load_demonstrations([empty])
    bad = tmp_path / "bad"
    record_scripted(bad, "w11", episodes=1, seed=2, max_time_s=0.5)
    (bad / "data/chunk-000/file-000.parquet").write_bytes(b"not parquet")
    with pytest.raises(DatasetError, match="not a readable parquet"):
        P.load_demonstrations([bad])
    (bad / "meta/info.json").write_text("{")
    with pytest.raises(DatasetError, match="not valid JSON"):
        P.load_demonstrations([bad])
    assert not (tmp_path / "run").exists()


def test_load_run_rejects_corrupt_runs(demos, tmp_path):
    run = tmp_path / "run"
    P.train_run([demos], run, P.TrainConfig(epochs=1, hidden=(8,)), progress=None)
    (run / "model.pt").write_bytes(b"garbage")
    with pytest.raises(P.TrainError, match="does not load"):
        P.load_run(run)
    with pytest.raises(P.TrainError, match="not a training run"):
        P.load_run(tmp_path / "missing")


def test_a_run_trained_with_another_tof_memory_is_refused(demos, tmp_path):
    """A memory-reading policy flown with another memory definition would see inputs it never
    learned: load_run (export, sim eval) refuses it, and a run from before the definition was
    recorded counts as the 2 s memory, one without cluster_m aimed at the nearest hit. A policy
    without memory inputs loads either way."""
    from crazy_safegil.dataset import tofmemory

    run = tmp_path / "run"
    P.train_run([demos], run, P.TrainConfig(epochs=1, hidden=(8,)), progress=None)
    c = json.loads((run / "config.json").read_text())
    assert c["tof_memory"] == tofmemory.definition()
    P.load_run(run)
    two_s = {**c, "tof_memory": {"sample_every": 5, "slots": 40}}
    nearest_only = {**c, "tof_memory": {"sample_every": 10, "slots": 40}}    # 4 s, aimed at the nearest hit
    for old in (two_s, nearest_only, {k: v for k, v in c.items() if k != "tof_memory"}):
        (run / "config.json").write_text(json.dumps(old))
        with pytest.raises(P.TrainError, match="another ToF memory.*retrain"):
            P.load_run(run)
    plain = tmp_path / "plain"
    P.train_run([demos], plain, P.TrainConfig(epochs=1, hidden=(8,), features=O.parse_features("y,vx,vy,tof")),
                progress=None)
    c = json.loads((plain / "config.json").read_text())
    (plain / "config.json").write_text(json.dumps({k: v for k, v in c.items() if k != "tof_memory"}))
    P.load_run(plain)


def test_train_cli_one_line_errors_and_success(demos, tmp_path, capsys):
    from crazy_safegil.cli import main

    run = tmp_path / "run"
    assert main(["train", str(demos), "--out", str(run), "--epochs", "2", "--hidden", "8,8", "--quiet"]) == 0
    out = capsys.readouterr().out
    assert "held out" in out and (run / "curves.png").is_file()
    # The command trains what the library and the demo train: the default inputs (ToF memory
    # included) and the default weight decay, not an older list of its own.
    config = json.loads((run / "config.json").read_text())
    assert tuple(config["features"]) == O.DEFAULT_FEATURES and "seen_m" in config["features"]
    assert config["train"]["weight_decay"] == P.TrainConfig().weight_decay > 0
    assert main(["train", str(demos), "--out", str(tmp_path / "r4"), "--epochs", "1", "--hidden", "4",
                 "--weight-decay", "0", "--features", "y,vx,vy,tof", "--quiet"]) == 0
    config = json.loads((tmp_path / "r4" / "config.json").read_text())
    assert config["train"]["weight_decay"] == 0 and len(config["features"]) == 11
    capsys.readouterr()
    assert main(["train", str(tmp_path / "none"), "--out", str(tmp_path / "r2")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "not a dataset" in err[0] and "Traceback" not in err[0]
    assert main(["train", str(demos), "--out", str(tmp_path / "r3"), "--features", "x,foo"]) == 2
    assert "unknown feature 'foo'" in capsys.readouterr().err
    assert not (tmp_path / "r2").exists() and not (tmp_path / "r3").exists()
