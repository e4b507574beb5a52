"""Issue 14, items 6-10: every bad argument, model or file gets one error line (exit 2) and writes nothing.

Each case runs the real `safegil` entry point in this process (crazy_safegil.cli.main) and checks
the exit code, that stderr is one line naming the problem, and that no output appeared.
"""
from __future__ import annotations

import json
import shutil

import numpy as np
import pytest
from test_dataset import record

from crazy_safegil.cli import main
from crazy_safegil.dataset import store
from crazy_safegil.dataset.check import validate


def one_line(capsys, argv, text, rc=2):
    try:
        code = main([str(a) for a in argv])
    except SystemExit as exc:              # argparse's own errors exit from inside parse_args
        code = exc.code
    err = capsys.readouterr().err.strip().splitlines()
    assert code == rc and len(err) == 1 and text in err[0], (code, err)
    return err[0]


FLY = ["fly", "--uri", "sim://w22?lockstep=1", "--pilot", "scripted"]


@pytest.mark.parametrize("args, text", [
    (["--max-angle", "-10"], "--max-angle must be in (0, 25]"),
    (["--max-angle", "nan"], "--max-angle must be in (0, 25]"),
    (["--max-angle", "1000"], "--max-angle must be in (0, 25]"),
    (["--timeout", "0"], "--timeout must be in (0, 3600]"),
    (["--timeout", "nan"], "--timeout must be in (0, 3600]"),
    (["--dmax", "nan"], "dmax"),
    (["--episodes", "0"], "--episodes must be in [1, "),
    (["--seed", "-1"], "--seed must be in [0, "),
    (["--filter-margin", "inf"], "--filter-margin must be"),
    (["--max-angle", "x"], "--max-angle must be a number, got 'x'"),
])
def test_fly_arguments(capsys, tmp_path, args, text):
    one_line(capsys, FLY + ["--out", tmp_path / "ds", *args], text)
    assert not (tmp_path / "ds").exists()


@pytest.mark.parametrize("args, text", [
    (["--dbar", "0,1e6"], "must be in [0, 1], got 1000000.0"),
    (["--dbar", "0", "--param", "v=NaN"], "system parameter 'v' (--param) must be a finite number"),
    (["--dbar", "0", "--grid", "100000"], "more than the 2.5e+08"),
    (["--dbar", "0", "--threads", "-1"], "--threads must be in [1, 1024]"),
    (["--dbar", "0", "--max-horizon", "inf"], "--max-horizon must be"),
])
def test_reach_arguments(capsys, tmp_path, args, text):
    one_line(capsys, ["reach", "dubins", "--scene", "circle", "--out", tmp_path / "v.npz", *args], text)
    assert not (tmp_path / "v.npz").exists()


def test_reach_never_overwrites_silently_and_forged_files_are_refused(capsys, tmp_path):
    # Item 10: an existing --out needs --overwrite. Item 9: an .npz whose header claims 8 TiB.
    out = tmp_path / "v.npz"
    out.write_bytes(b"mine")
    one_line(capsys, ["reach", "dubins", "--scene", "circle", "--dbar", "0", "--out", out], "pass --overwrite")
    assert out.read_bytes() == b"mine"
    import io
    import zipfile

    from crazy_safegil.reach import io as reach_io

    buf = io.BytesIO()
    np.lib.format.write_array_header_1_0(buf, {"descr": "<f4", "fortran_order": False,
                                               "shape": (1 << 20, 1 << 20, 2)})
    with zipfile.ZipFile(tmp_path / "forged.npz", "w") as z:
        for k in reach_io.KEYS:
            z.writestr(k + ".npy", buf.getvalue())
    one_line(capsys, ["reach-plot", tmp_path / "forged.npz", "--out", tmp_path / "p.png"], "claims shape")


@pytest.fixture
def dataset(tmp_path):
    root = tmp_path / "data"
    record(root, episodes=2, frames=20)
    return root


@pytest.mark.parametrize("args, text", [
    (["--steps", "0"], "--steps must be in [1, "),
    (["--batch-size", "0"], "--batch-size must be in [1, "),
    (["--val-frac", "nan"], "--val-frac must be in [0, 1)"),
    (["--lr", "1e30"], "--lr must be in (0, 1]"),
    (["--seed", "-1"], "--seed must be in [0, "),
])
def test_train_arguments(capsys, tmp_path, dataset, args, text):
    one_line(capsys, ["train", dataset, "--out", tmp_path / "run", *args], text)
    assert not (tmp_path / "run").exists()


@pytest.mark.parametrize("args, text", [
    (["--cell", "0"], "--cell must be in [0.02, 1]"),
    (["--samples", "0"], "--samples must be in [1000, "),
    (["--v-points", "100000"], "--v-points must be in [3, 201]"),
])
def test_guidance_build_arguments(capsys, tmp_path, args, text):
    one_line(capsys, ["guidance", "build", "--scene", "w22", "--out", tmp_path / "g", *args], text)
    assert not (tmp_path / "g").exists()


def test_sim_eval_arguments_and_existing_output(capsys, tmp_path):
    base = ["sim-eval", "--policy-c", tmp_path / "nope", "--scene", "w11", "--out", tmp_path / "e.json"]
    one_line(capsys, base + ["--max-time", "nan"], "--max-time must be in (0, 3600]")
    one_line(capsys, base + ["--trials", "0"], "--trials must be in [1, ")
    one_line(capsys, base + ["--max-angle", "nan"], "--max-angle must be in (0, 30]")
    (tmp_path / "e.json").write_text("{}")
    one_line(capsys, base, "pass --overwrite")
    assert (tmp_path / "e.json").read_text() == "{}"


def test_a_five_gigabyte_file_is_not_read_to_be_refused(capsys, tmp_path, monkeypatch):
    import pathlib

    big = tmp_path / "cf2.bin"
    with open(big, "wb") as f:
        f.truncate(5 * 2**30)                 # sparse: 5 GB long, nothing on disk
    read_bytes = pathlib.Path.read_bytes

    def refuse_big(self):
        assert self.stat().st_size < 2**24, f"read {self.stat().st_size} bytes into memory"
        return read_bytes(self)
    monkeypatch.setattr(pathlib.Path, "read_bytes", refuse_big)
    one_line(capsys, ["flash", big, "--uri", "radio://0/80/2M/E7E7E7E7E7"], "bytes of application flash")


def test_data_check_finds_nan_huge_actions_and_bad_fps(tmp_path):
    # Item 8: what `data check` said OK to before.
    cases = {}
    for name, change in (("tof", ("observation.environment_state", np.nan)), ("d", ("guidance.d", np.nan)),
                         ("action", ("action", 1e30))):
        root = tmp_path / name
        record(root, episodes=1, frames=5)
        path = root / store.DATA_PATH.format(chunk_index=0, file_index=0)
        import pyarrow as pa
        import pyarrow.parquet as pq

        t = pq.read_table(path)
        col, value = change
        k = t.schema.field(col).type.list_size
        arr = pa.array([[value] * k] * len(t), type=t.schema.field(col).type)
        pq.write_table(t.set_column(t.column_names.index(col), col, arr), path)
        cases[name] = validate(root)
    assert any("non-finite values in observation.environment_state" in p for p in cases["tof"])
    assert any("non-finite values in guidance.d" in p for p in cases["d"])
    assert any("action reaches 1e+30 deg" in p for p in cases["action"])
    root = tmp_path / "fps"
    record(root, episodes=1, frames=5)
    info = json.loads((root / "meta/info.json").read_text())
    (root / "meta/info.json").write_text(json.dumps({**info, "fps": 0}))
    assert any("fps 0" in p for p in validate(root))


def test_damaged_datasets_are_one_line(capsys, tmp_path):
    # Item 9: info.json as a list, a dropped column, a column of the wrong type.
    import pyarrow.parquet as pq

    for name in ("list", "dropped", "types"):
        root = tmp_path / name
        record(root, episodes=1, frames=5)
        path = root / store.DATA_PATH.format(chunk_index=0, file_index=0)
        if name == "list":
            (root / "meta/info.json").write_text("[1, 2]")
            text = "must hold a JSON object"
        elif name == "dropped":
            pq.write_table(pq.read_table(path).drop(["action"]), path)
            text = "lacks the column 'action'"
        else:
            t = pq.read_table(path)
            import pyarrow as pa

            i = t.column_names.index("command.z")
            pq.write_table(t.set_column(i, "command.z", pa.array(["high"] * len(t))), path)
            text = "wrong type"
        one_line(capsys, ["train", root, "--out", tmp_path / f"run-{name}"], text)
        main(["data", "check", str(root)])
        out = capsys.readouterr()
        assert text in out.out and "Traceback" not in out.err


def guidance_copy(src, tmp_path):
    dst = tmp_path / "g"
    shutil.copytree(src, dst)
    return dst


def test_guidance_models_that_would_fly_wrong_are_refused(capsys, tmp_path, coarse_guidance):
    # Item 6 and 9: |d| scale of 1e9 deg, an ONNX graph that is not a guidance net, one that
    # outputs NaN, a pickled value_net.pt, an incomplete guidance.json; each refused before
    # anything flies or prints. And `guidance plot --out NAME` says the name it wrote.
    import torch

    from crazy_safegil.guidance import build
    from crazy_safegil.guidance.network import ValueNet

    fly = FLY[:2] + ["sim://w22?lockstep=1"] + FLY[3:]
    meta = json.loads((coarse_guidance / "guidance.json").read_text())

    g = guidance_copy(coarse_guidance, tmp_path / "scale")
    (g / "guidance.json").write_text(json.dumps({**meta, "config": {**meta["config"], "d_scale_deg": 1e9}}))
    one_line(capsys, fly + ["--guidance", g, "--out", tmp_path / "a"], "config.d_scale_deg must be in (0, 30]")

    g = guidance_copy(coarse_guidance, tmp_path / "short")
    (g / "guidance.json").write_text(json.dumps({k: v for k, v in meta.items() if k != "hi"}))
    one_line(capsys, fly + ["--guidance", g, "--out", tmp_path / "b"], "lacks 'hi'")

    g = guidance_copy(coarse_guidance, tmp_path / "policy")
    torch.onnx.export(torch.nn.Linear(4, 2), (torch.zeros(1, 4),), str(g / "value_net.onnx"), input_names=["input"],
                      dynamo=False)
    one_line(capsys, fly + ["--guidance", g, "--out", tmp_path / "c"], "is not a guidance network")

    g = guidance_copy(coarse_guidance, tmp_path / "nan")
    net = ValueNet(meta["lo"], meta["hi"], tuple(meta["hidden"]))
    net.load_state_dict(torch.load(g / "value_net.pt", weights_only=True))
    with torch.no_grad():
        next(net.parameters()).fill_(float("nan"))
    build.export_onnx(net, g / "value_net.onnx")
    one_line(capsys, fly + ["--guidance", g, "--out", tmp_path / "d"], "outputs NaN or inf")
    one_line(capsys, ["guidance", "check", g], "outputs NaN or inf")

    g = guidance_copy(coarse_guidance, tmp_path / "pickle")
    torch.save({"weights": object()}, g / "value_net.pt")                # a pickle payload
    one_line(capsys, ["guidance", "check", g], "is not this model's weights")
    for name in "abcd":
        assert not (tmp_path / name).exists()

    assert main(["guidance", "plot", str(coarse_guidance), "--out", str(tmp_path / "slices")]) == 0
    assert capsys.readouterr().out.strip() == f"wrote {tmp_path / 'slices.png'}"
    assert (tmp_path / "slices.png").is_file()


def test_an_unwritable_output_folder_is_one_line(capsys, tmp_path, monkeypatch, coarse_guidance):
    # Item 9: read-only output folders. Root ignores permission bits, so the refusal a user would
    # get (EACCES / EROFS from the OS) is injected where every atomic write creates its temp file.
    import errno

    from crazy_safegil import files

    def refuse(*a, dir=None, **k):
        raise OSError(errno.EROFS, "Read-only file system", str(dir))
    monkeypatch.setattr(files.tempfile, "mkstemp", refuse)
    one_line(capsys, ["guidance", "plot", coarse_guidance, "--out", tmp_path / "s.png"], "Read-only file system")
    assert not (tmp_path / "s.png").exists()


def test_a_damaged_demo_cache_entry_is_recomputed_not_fatal(tmp_path):
    # Item 9: a torn JSON in the demo's cache reads as a miss (the stage runs again).
    from crazy_safegil.demo import stages

    (tmp_path / "torn.json").write_text('{"collision_rate": 0.')
    (tmp_path / "good.json").write_text('{"collision_rate": 0.5}')
    assert stages._cached_json(tmp_path / "torn.json") is None
    assert stages._cached_json(tmp_path / "missing.json") is None
    assert stages._cached_json(tmp_path / "good.json") == {"collision_rate": 0.5}
