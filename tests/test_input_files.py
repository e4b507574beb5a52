"""Issue 30 item 5: every file the project reads is checked (size, nesting, schema) before any work,
and a bad one is one error line (exit 2), never a traceback: scenes, gamepad mappings, guidance.json,
a run's config.json and model.pt, a dataset's meta/info.json and journal. Also the scene checks that
would otherwise let every episode crash or end at once, and the reach solver's step bound.
"""
from __future__ import annotations

import json
import subprocess
import sys

import pytest
import torch
from test_dataset import frame, record

from crazy_safegil import validate
from crazy_safegil.cli import main
from crazy_safegil.course.scene import Scene, SceneError, load_scene
from crazy_safegil.dataset import store
from crazy_safegil.errors import UserError

DEEP = '{"a": ' + "[" * 100_000 + "]" * 100_000 + "}"


def one_line(capsys, argv, text, rc=2):
    code = main([str(a) for a in argv])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == rc and len(err) == 1 and text in err[0] and "Traceback" not in err[0], (code, err)


def test_parse_json_limits():
    with pytest.raises(UserError, match="nested deeper than 32"):
        validate.parse_json(DEEP, "f")
    with pytest.raises(UserError, match="nested deeper than 32"):
        validate.parse_json("[" * 40 + "]" * 40, "f", kind=None)       # under the recursion limit too
    with pytest.raises(UserError, match="must hold a JSON object, not list"):
        validate.parse_json("[1]", "f")
    with pytest.raises(UserError, match="bytes, over the"):
        validate.parse_json(" " * (validate.MAX_JSON_BYTES + 1), "f")
    assert validate.parse_json('{"a": [[1]]}', "f") == {"a": [[1]]}


@pytest.mark.parametrize("content, text", [
    ('{"buttons": 5}', "'buttons' must be a JSON object, got 5"),
    ("[1, 2]", "must hold a JSON object, not list"),
    (b"\x7fELF\x02\x01\x01\x00\xff\xfe", "not a UTF-8 text file"),
    (DEEP, "nested deeper than 32"),
    ('{"invert_roll": 1}', "'invert_roll' must be a JSON true or false"),
    ('{"roll_axis": "x"}', "'roll_axis' must be a JSON whole number"),
    (None, "is a folder"),
])
def test_fly_mapping_files(capsys, tmp_path, content, text):
    path = tmp_path / "pad.json"
    if content is None:
        path.mkdir()
    elif isinstance(content, bytes):
        path.write_bytes(content)
    else:
        path.write_text(content)
    one_line(capsys, ["fly", "--uri", "sim://w22?lockstep=1", "--pilot", "gamepad", "--mapping", path,
                      "--out", tmp_path / "ds"], text)
    assert not (tmp_path / "ds").exists()


def _scene(**changes) -> dict:
    d = load_scene("w22").to_dict()
    d.update(changes)
    return d


def test_scene_that_every_episode_would_crash_or_end_at_once():
    with pytest.raises(SceneError, match="headroom"):
        Scene.from_dict(_scene(ceiling_m=0.51))
    d = load_scene("w22").to_dict()
    with pytest.raises(SceneError, match="overlaps the goal box"):
        Scene.from_dict(_scene(goal_lo_m=d["start_lo_m"], goal_hi_m=d["start_hi_m"]))
    Scene.from_dict(_scene(ceiling_m=0.8))          # 0.5 m flight + 0.06 m radius + 0.2 m: enough


@pytest.mark.parametrize("content, text", [
    (DEEP, "nested deeper than 32"),
    (json.dumps(_scene(ceiling_m=0.51)), "headroom"),
])
def test_scene_files(capsys, tmp_path, content, text):
    path = tmp_path / "s.json"
    path.write_text(content)
    one_line(capsys, ["sim", "--scene", path, "--duration", "0.1"], text)


def _run_folder(tmp_path, name, hidden=(8, 8), model: bytes | None = None, config_text: str | None = None):
    from crazy_safegil.dataset import tofmemory
    from crazy_safegil.dataset.observation import DEFAULT_FEATURES
    from crazy_safegil.train.policy import PolicyMLP

    run = tmp_path / name
    run.mkdir()
    feats = list(DEFAULT_FEATURES)
    torch.save(PolicyMLP(len(feats), (8, 8)).state_dict(), run / "model.pt")
    if model is not None:
        (run / "model.pt").write_bytes(model)
    cfg = {"format": "crazy_safegil.policy/1", "features": feats, "tof_memory": tofmemory.definition(),
           "model": {"class": "PolicyMLP", "n_in": len(feats), "hidden": list(hidden), "n_out": 2,
                     "activation": "tanh"}}
    (run / "config.json").write_text(config_text or json.dumps(cfg))
    return run


@pytest.mark.parametrize("kw, text", [
    ({"hidden": [3_000_000, 3_000_000]}, "a hidden layer width must be in [1, 4096], got 3000000"),
    ({"hidden": [-1]}, "a hidden layer width must be in [1, 4096], got -1"),
    ({"hidden": ["8"]}, "a hidden layer width must be a whole number"),
    ({"model": b""}, "model.pt is empty"),
    ({"config_text": DEEP}, "nested deeper than 32"),
    ({"config_text": "[]"}, "must hold a JSON object"),
])
def test_run_folders_are_checked_before_anything_is_allocated(capsys, tmp_path, kw, text):
    run = _run_folder(tmp_path, "run", **kw)
    one_line(capsys, ["export", run, "--c", tmp_path / "c", "--onnx", tmp_path / "p.onnx"], text)
    assert not (tmp_path / "c").exists() and not (tmp_path / "p.onnx").exists()
    one_line(capsys, ["sim-eval", "--policy-c", tmp_path / "none", "--scene", "w22", "--torch-run", run,
                      "--out", tmp_path / "e.json"], text)
    assert not (tmp_path / "e.json").exists()


def _journal(root, lines: list):
    (root / "journal").mkdir(exist_ok=True)
    (root / "journal" / "episode-000001.jsonl").write_text(
        "".join((x if isinstance(x, str) else json.dumps(x)) + "\n" for x in lines))


def _frame_json(**changes):
    f = {k: (v.tolist() if hasattr(v, "tolist") else v) for k, v in frame(0).items()}
    f.update(changes)
    return f


META = {"episode_index": 1, "scene": "w22", "pilot": "scripted", "seed": 1, "guided": True, "dmax": 0.3,
        "task": "fly"}


@pytest.mark.parametrize("lines, text", [
    ([{"meta": META}, _frame_json(**{"command.z": "high"}), _frame_json()], "'command.z' must be a number"),
    ([{"meta": META}, "5", _frame_json()], "a frame must be a JSON object"),
    ([{"meta": {k: v for k, v in META.items() if k != "pilot"}}, _frame_json()], "meta 'pilot' is missing"),
    ([{"meta": META}, _frame_json(**{"observation.state": [1.0, 2.0]}), _frame_json()],
     "'observation.state' must be a list of 9 numbers"),
    ([{"meta": META}, DEEP, _frame_json()], "nested deeper than 32"),
])
def test_damaged_journals_are_one_line(capsys, tmp_path, lines, text):
    root = tmp_path / "ds"
    record(root, episodes=1, frames=5)
    _journal(root, lines)
    one_line(capsys, ["data", "check", "--recover", root], text)
    with pytest.raises(store.DatasetError, match="the journal is damaged"):     # what fly --append does first
        store.DatasetWriter(root, append=True)
    assert store.read_info(root)["total_episodes"] == 1


def test_a_torn_last_journal_line_is_still_dropped(tmp_path):
    root = tmp_path / "ds"
    record(root, episodes=1, frames=5)
    _journal(root, [{"meta": META}, _frame_json(), '{"time.firmware": 0.0, "observ'])
    assert store.recover(root) == [1]


@pytest.mark.parametrize("content, text", [(DEEP, "nested deeper than 32"), ("[1]", "must hold a JSON object")])
def test_dataset_info_json(capsys, tmp_path, content, text):
    root = tmp_path / "ds"
    record(root, episodes=1, frames=5)
    (root / "meta" / "info.json").write_text(content)
    one_line(capsys, ["data", "info", root], text)


def test_guidance_json(capsys, tmp_path):
    (tmp_path / "g").mkdir()
    (tmp_path / "g" / "guidance.json").write_text(DEEP)
    one_line(capsys, ["guidance", "check", tmp_path / "g"], "nested deeper than 32")


def test_data_info_into_a_closed_pipe(tmp_path):
    root = tmp_path / "ds"
    record(root, episodes=1, frames=5)
    r = subprocess.run(f"{sys.executable} -m crazy_safegil.cli data info {root} | head -c 1", shell=True,
                       capture_output=True, text=True, timeout=60)
    assert r.stderr == "", r.stderr


def test_reach_refuses_a_solve_of_too_many_steps(capsys, tmp_path):
    one_line(capsys, ["reach", "double-integrator", "--scene", "wall", "--grid", "21,21", "--dbar", "0,0.5",
                      "--cfl", "1e-6", "--out", tmp_path / "v.npz"], "time steps")
    assert not (tmp_path / "v.npz").exists()


def test_train_on_actions_no_crazyflie_can_fly_fails_before_training(capsys, tmp_path):
    from crazy_safegil.dataset.store import DatasetWriter

    root = tmp_path / "ds"
    w = DatasetWriter(root)
    for e in range(3):
        w.begin_episode("w22", "scripted", e, False, 0.0)
        for k in range(20):
            w.add_frame(**{**frame(k, guided=False), "action": [1e30 if e == 2 else 1.0, 0.0]})
        w.end_episode("goal")
    w.close()
    one_line(capsys, ["train", root, "--out", tmp_path / "run", "--quiet"], "the action reaches 1e+30 deg")
    assert not (tmp_path / "run").exists()


def test_fly_to_a_port_with_nothing_listening(capsys, tmp_path):
    import logging
    import socket

    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:       # a loopback port nobody listens on
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    root, handlers, level = logging.getLogger(), logging.getLogger().handlers[:], logging.getLogger().level
    root.handlers.clear()                   # so that fly's basicConfig logs to this test's stderr
    try:
        one_line(capsys, ["fly", "--uri", f"udp://127.0.0.1:{port}", "--scene", "w22", "--pilot", "scripted",
                          "--out", tmp_path / "ds"], "could not connect")
    finally:
        root.handlers[:] = handlers
        root.setLevel(level)
    assert not (tmp_path / "ds").exists()
