"""`safegil study` through crazy_safegil.cli.main: outputs, and one error line per bad input."""
import json
import subprocess
import sys

import pytest
import torch

from crazy_safegil.cli import main
from crazy_safegil.reach import io
from crazy_safegil.reach.compute import compute
from crazy_safegil.reach.solver import SolverSettings

TINY = ["--demos", "2", "--seeds", "1", "--eval-states", "4", "--bc-steps", "20", "--horizon", "2"]


def test_study_writes_results_table_and_plots(tmp_path):
    torch.set_num_threads(1)
    out = tmp_path / "s" / "results.json"
    rc = main(["study", "dubins", "--methods", "bc,safegil,bc+filter", *TINY, "--grid", "21,21,16",
               "--ablate-dmax", "0.3,0.6", "--seed-bases", "3,4", "--cache-dir", str(tmp_path / "cache"),
               "--out", str(out.parent), "--quiet"])
    assert rc == 0
    res = json.loads(out.read_text())
    assert {"runs", "summary", "paired", "config", "ablation", "execution", "timing"} <= set(res)
    assert len(res["runs"]) == 3 * 2      # methods x seed bases
    for r in res["runs"]:
        # the keys issue 13 fixed for results.json, shared with `safegil demo`
        assert {"method", "task", "demos", "seed", "trials", "collision_rate", "goal_rate", "timeout_rate",
                "seed_base", "cost"} <= set(r)
        assert r["task"] == "dubins" and r["trials"] == 4 and r["seed_base"] in (3, 4)
    assert {r["method"] for r in res["summary"]} == {"bc", "safegil", "bc+filter"}
    row = res["summary"][0]
    assert row["n"] == 2 and row["seed_bases"] == [3, 4] and len(row["collision_rate_by_base"]) == 2
    assert row["collision_rate_lo"] <= row["collision_rate_mean"] <= row["collision_rate_hi"]
    assert {p["a"] for p in res["paired"]} == {"safegil"}
    assert {r["dmax"] for r in res["ablation"]} == {0.3, 0.6}
    assert res["config"]["seed_bases"] == [3, 4] and res["execution"]["machine"]["cores"] >= 1
    assert res["config"]["bc"]["val_fraction"] == 0.0      # every demonstration is trained on
    assert res["execution"]["backend"] == "serial"
    for f in ("results.md", "fig_safety.png", "fig_filter.png", "fig_demos.png", "fig_rollouts.png", "fig_values.png"):
        assert (out.parent / f).is_file(), f
    assert "| bc | 2 |" in (out.parent / "results.md").read_text()
    assert list((tmp_path / "cache").glob("dubins-paper-*.npz"))


def _one_error_line(capsys, argv, needle):
    rc = main(argv)
    err = capsys.readouterr().err.strip()
    assert rc == 2
    assert len(err.splitlines()) == 1, err
    assert err.startswith("safegil study: error:") and needle in err, err


@pytest.mark.parametrize("argv,needle", [
    (["study", "dubins", "--methods", "bc,nope"], "unknown method 'nope'"),
    (["study", "boat"], "unknown study 'boat'"),
    (["study", "dubins", "--seed-bases", "1,x"], "--seed-bases must be a whole number, got 'x'"),
    (["study", "dubins", "--seed-bases", ","], "--seed-bases is empty"),
    (["study", "dubins", "--seed-bases", "2,-1"], "--seed-bases must be in [0, 4294967295], got -1"),
    (["study", "dubins", "--seed-bases", "5,5"], "repeats a base"),
    (["study", "dubins", "--observation", "camera"], "no observation 'camera'"),
    (["study", "dubins", "--ray", "localhost:notaport"], "is not HOST:PORT"),
    (["study", "dubins", "--demos", ","], "--demos is empty"),
    (["study", "dubins", "--demos", ""], "--demos is empty"),
    (["study", "dubins", "--dmax", "1.5"], "--dmax must be in [0, 1], got 1.5"),
    (["study", "taxi", "--dmax", "-0.1"], "--dmax must be in [0, 1], got -0.1"),
    (["study", "dubins", "--ablate-dmax", "0.2,2"], "--ablate-dmax must be in [0, 1], got 2"),
    (["study", "dubins", "--seeds", "0"], "--seeds must be in [1, 1000], got 0"),
    (["study", "dubins", "--horizon", "0"], "--horizon must be in (0, 1000] s, got 0"),
    # --out is the results folder, as every other command's --out that writes several files
    (["study", "dubins", "--out", "out/r.json"], "--out is the results folder"),
    (["study", "dubins", "--demos", "1e20"], "--demos must be in [1, 10000], got 100000000000000000000"),
])
def test_bad_input_is_one_line(capsys, argv, needle):
    _one_error_line(capsys, argv, needle)


def test_ray_address_that_does_not_answer(capsys, tmp_path):
    import socket
    with socket.socket() as s:          # a loopback port nobody listens on
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    _one_error_line(capsys, ["study", "dubins", *TINY, "--grid", "21,21,16", "--cache-dir", str(tmp_path),
                             "--methods", "bc", "--no-plots", "--ray", f"127.0.0.1:{port}",
                             "--out", str(tmp_path / "r")], "does not answer")
    assert not (tmp_path / "r" / "results.json").exists()


def test_value_file_for_another_system(tmp_path, capsys):
    p = io.save(tmp_path / "taxi.npz", compute("taxi", "runway", grid=(11, 5, 9), dbar=[0.0, 0.6],
                                                settings=SolverSettings(horizon=0.5)))
    _one_error_line(capsys, ["study", "dubins", "--value", str(p), *TINY], "is for system 'taxi', not 'dubins'")
    _one_error_line(capsys, ["study", "taxi", "--value", str(tmp_path / "missing.npz"), *TINY], "no such file")


def test_subprocess_error_is_one_line():
    r = subprocess.run([sys.executable, "-m", "crazy_safegil.cli", "study", "dubins", "--methods", "magic"],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2
    assert r.stderr.strip().count("\n") == 0 and "unknown method 'magic'" in r.stderr
