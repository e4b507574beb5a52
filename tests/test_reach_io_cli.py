"""Value files, scenes, failure helpers and the `safegil reach` / `reach-plot` commands."""
from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from crazy_safegil.cli import main
from crazy_safegil.course.domains import get_domain
from crazy_safegil.errors import UserError
from crazy_safegil.reach import io, sets
from crazy_safegil.reach.compute import compute, levels
from crazy_safegil.reach.grid import Grid, parse_grid_spec
from crazy_safegil.reach.solver import SolverSettings


@pytest.fixture(scope="module")
def small_file(tmp_path_factory):
    path = tmp_path_factory.mktemp("reach") / "dubins.npz"
    vf = compute("dubins", "circle", grid=(21, 21, 20), dbar=levels(0.6, 3), settings=SolverSettings(horizon=1.0))
    io.save(path, vf)
    return path, vf


def test_round_trip(small_file):
    path, vf = small_file
    back = io.load(path)
    assert torch.equal(back.values, vf.values)
    assert back.grid == vf.grid
    assert back.levels == (0.0, 0.3, 0.6)
    assert back.system.name == "dubins" and back.system.params() == vf.system.params()
    with np.load(path, allow_pickle=False) as z:
        assert z["values"].dtype == np.float32 and z["values"].shape == (3, 21, 21, 20)
        assert z["periodic"].tolist() == [False, False, True]
        meta = json.loads(str(z["meta"]))
    for key in io.META_KEYS:
        assert key in meta
    assert meta["scene"] == "circle" and meta["version"]


def _rewrite(src, dst, **changes):
    with np.load(src, allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files}
    for k, v in changes.items():
        if v is None:
            arrays.pop(k)
        else:
            arrays[k] = v
    with open(dst, "wb") as fh:
        np.savez(fh, **arrays)
    return dst


@pytest.mark.parametrize("change,message", [
    ({"values": None}, "missing values"),
    ({"values": np.zeros((3, 21, 21, 20), np.float64)}, "float32"),
    ({"shape": np.array([21, 21, 19])}, "does not match"),
    ({"dbar": np.array([0.0, 0.6, 0.3])}, "strictly increasing"),
    ({"dbar": np.array([0.0, 0.3])}, "2 dbar levels but 3"),
    ({"periodic": np.array([0, 0, 1])}, "bool"),
    ({"lo": np.array([5.0, -5.0, -3.0])}, "lo < hi"),
    ({"values": np.full((3, 21, 21, 20), np.nan, np.float32)}, "non-finite"),
    ({"meta": np.array("not json")}, "not valid JSON"),
    ({"meta": np.array('{"a": ' + "[" * 100_000 + "]" * 100_000 + "}")}, "nested deeper than 32"),
    ({"meta": np.array(json.dumps({"system": "dubins"}))}, "meta lacks"),
    ({"meta": np.array([1, 2])}, "JSON string"),
    ({"values": np.array([{"a": 1}], dtype=object)}, "pickle"),
])
def test_bad_files_are_explained(small_file, tmp_path, change, message):
    bad = _rewrite(small_file[0], tmp_path / "bad.npz", **change)
    with pytest.raises(UserError, match=message):
        io.load(bad)


def test_not_an_npz(tmp_path):
    p = tmp_path / "x.npz"
    p.write_text("hello")
    with pytest.raises(UserError, match="not a readable"):
        io.load(p)
    with pytest.raises(UserError, match="no such file"):
        io.load(tmp_path / "missing.npz")


def test_unknown_system_in_meta(small_file, tmp_path):
    with np.load(small_file[0], allow_pickle=False) as z:
        meta = json.loads(str(z["meta"]))
    meta["system"] = "hovercraft"
    bad = _rewrite(small_file[0], tmp_path / "bad.npz", meta=np.array(json.dumps(meta)))
    with pytest.raises(UserError, match="unknown system"):
        io.load(bad)


def test_shapes_signed_distances_and_json():
    x = torch.tensor([0.0, 2.0, 0.5, -3.0])
    y = torch.tensor([0.0, 0.0, 0.5, 4.0])
    c = sets.Circle((0.0, 0.0), 1.0)
    assert torch.allclose(c((x, y)), torch.tensor([-1.0, 1.0, 0.5 ** 0.5 - 1, 4.0]))
    b = sets.Box((-1.0, -1.0), (1.0, 1.0))
    assert torch.allclose(b((x, y)), torch.tensor([-1.0, 1.0, -0.5, (4 + 9) ** 0.5]))
    hp = sets.HalfPlane((0.0, 2.0), 1.0)  # failure y <= 0.5
    assert torch.allclose(hp((x, y)), y - 0.5)
    arena = sets.Complement(sets.Box((-2.0, -2.0), (2.0, 2.0)))
    assert (arena((x, y)) >= 0).tolist() == [True, True, True, False]  # (2, 0) is on the wall
    shape = sets.Union(sets.Grown(c, 0.2), sets.Intersection(b, hp), arena)
    again = sets.from_dict(json.loads(json.dumps(shape.to_dict())))
    assert again == shape
    assert torch.allclose(again((x, y)), torch.minimum(torch.minimum(c((x, y)) - 0.2,
                                                                     torch.maximum(b((x, y)), hp((x, y)))),
                                                       arena((x, y))))
    with pytest.raises(UserError):
        sets.from_dict({"type": "blob"})


def test_scenes():
    paper = get_domain("dubins", "paper")
    assert paper.goal is not None and paper.periodic == (False, False, True)
    g = paper.grid((21, 21, 11))
    assert (paper.failure(g.components()) <= 0).any()
    assert float(paper.goal([torch.tensor(4.0), torch.tensor(3.5)])) < 0
    assert float(paper.failure([torch.tensor(4.0), torch.tensor(3.5)])) > 0  # goal is free
    runway = get_domain("taxi", "runway")
    assert float(runway.failure([torch.tensor(10.5), torch.tensor(0.0), torch.tensor(0.0)])) < 0
    assert float(runway.failure([torch.tensor(-9.0), torch.tensor(0.0), torch.tensor(0.0)])) > 0
    with pytest.raises(UserError, match="unknown scene"):
        get_domain("dubins", "maze")
    with pytest.raises(UserError, match="not found"):
        get_domain("crazyflie", "nowhere.json")


def test_scene_file(tmp_path):
    course = {"system": "crazyflie", "lo": [0, -1, -1, -1], "hi": [3, 1, 1, 1], "periodic": [False] * 4,
              "default_grid": [9, 9, 7, 7],
              "failure": {"type": "union", "parts": [
                  {"type": "grown", "margin": 0.1, "part": {"type": "cylinder", "center": [1.5, 0], "radius": 0.165,
                                                            "axes": [0, 1]}},
                  {"type": "complement", "part": {"type": "box", "lo": [0.2, -0.8], "hi": [2.8, 0.8],
                                                  "axes": [0, 1]}}]}}
    path = tmp_path / "course.json"
    path.write_text(json.dumps(course))
    vf = compute("crazyflie", str(path), dbar=[0.0, 0.5], settings=SolverSettings(horizon=0.3))
    assert vf.values.shape == (2, 9, 9, 7, 7)
    # a larger disturbance bound grows the BRT (values themselves may differ by the
    # dbar-dependent numerical dissipation on a grid this coarse)
    assert (vf.values[1] <= 0).sum() > (vf.values[0] <= 0).sum()
    assert ((vf.values[0] <= 0) & ~(vf.values[1] <= 0)).sum() == 0
    # a 4-D file plots with two axes fixed; d* of the planar model is (roll, pitch)
    from crazy_safegil.reach.plot import parse_slices, plot_slice
    png = plot_slice(vf, parse_slices(["vx=0,vy=0.2"], vf.system.state_names), 0.25, tmp_path / "cf.png", arrows=5)
    assert png.stat().st_size > 1000
    assert vf.optimal_disturbance(torch.tensor([[0.5, 0.0, 0.0, 0.0]]), 0.5).shape == (1, 2)


def test_grid_specs():
    assert parse_grid_spec("11", 3) == (11, 11, 11)
    assert parse_grid_spec("11,12,13", 3) == (11, 12, 13)
    for bad in ("11,x", "11,12", "2"):
        with pytest.raises(UserError):
            parse_grid_spec(bad, 3)
    g = Grid.make((0.0, -1.0), (1.0, 1.0), (11, 10), (False, True))
    assert g.spacing == pytest.approx((0.1, 0.2))
    assert float(g.axis(1)[-1]) == pytest.approx(0.8)  # periodic: end point excluded


def test_cli_reach_and_plot(tmp_path, capsys):
    out = tmp_path / "v.npz"
    rc = main(["reach", "dubins", "--scene", "circle", "--grid", "21,21,16", "--dmax", "0.6", "--levels", "3",
               "--horizon", "1.0", "--out", str(out), "--quiet", "--compile", "off"])
    assert rc == 0
    assert "3 dbar level(s)" in capsys.readouterr().out
    vf = io.load(out)
    assert vf.levels == (0.0, 0.3, 0.6)
    png = tmp_path / "brt.png"
    rc = main(["reach-plot", str(out), "--slice", "theta=0", "--dbar", "0.45", "--out", str(png), "--arrows", "7"])
    assert rc == 0
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


@pytest.mark.parametrize("argv,message", [
    (["reach", "hovercraft", "--scene", "circle", "--dbar", "0.5", "--out", "x.npz"], "unknown system"),
    (["reach", "dubins", "--scene", "maze", "--dbar", "0.5", "--out", "x.npz"], "unknown scene"),
    (["reach", "dubins", "--scene", "circle", "--grid", "21,a", "--dbar", "0.5", "--out", "x.npz"], "bad --grid"),
    (["reach", "dubins", "--scene", "circle", "--dbar", "0.5", "--dmax", "1", "--levels", "3", "--out", "x.npz"],
     "not both"),
    (["reach", "dubins", "--scene", "circle", "--out", "x.npz"], "disturbance levels"),
    (["reach", "dubins", "--scene", "circle", "--dbar", "0.5,0.2", "--out", "x.npz"], "increasing"),
    (["reach", "dubins", "--scene", "circle", "--dbar", "0.5", "--param", "wings=2", "--out", "x.npz"],
     "bad parameters"),
    (["reach-plot", "missing.npz", "--slice", "theta=0", "--out", "x.png"], "no such file"),
])
def test_cli_bad_input_is_one_line(argv, message, capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert message in err and len(err.splitlines()) == 1 and "Traceback" not in err


def test_cli_plot_bad_slice(small_file, tmp_path, capsys):
    assert main(["reach-plot", str(small_file[0]), "--slice", "phi=0", "--out", str(tmp_path / "a.png")]) == 2
    assert "bad --slice" in capsys.readouterr().err
    assert main(["reach-plot", str(small_file[0]), "--out", str(tmp_path / "a.png")]) == 2
    assert "fix all but two" in capsys.readouterr().err
    assert main(["reach-plot", str(small_file[0]), "--slice", "theta=0", "--dbar", "0.9",
                 "--out", str(tmp_path / "a.png")]) == 2
    assert "outside" in capsys.readouterr().err
