"""The `safegil` command's contract for bad input, and the package as installed from a wheel."""
from __future__ import annotations

import json
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest

from crazy_safegil.cli import main
from crazy_safegil.dataset import store
from crazy_safegil.demo.config import EVAL_SCENES, DemoConfig, DemoResult
from crazy_safegil.demo.report import table_markdown

ROOT = Path(__file__).resolve().parents[1]


def run_cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "crazy_safegil.cli", *args], capture_output=True, text=True,
                          timeout=60)


@pytest.mark.parametrize("args, message", [
    (["sim", "--scene", "atlantis", "--duration", "0.1"], "unknown scene 'atlantis'"),
    (["sim", "--scene", "/nonexistent/scene.json", "--duration", "0.1"], "not found"),
    (["sim", "--udp", "70000", "--duration", "0.1"], "--udp must be in [1, 65535], got 70000"),
    (["fly", "--uri", "sim://atlantis", "--pilot", "scripted", "--out", "/tmp/never-written"],
     "unknown scene 'atlantis'"),
    (["demo", "--full", "--tiny"], "exclude each other"),
    (["demo", "--tiny", "--eval-seed-base", "-1"], "must be in [0, 4294967295], got -1"),
    (["demo", "--tiny", "--demos", "4,2"], "distinct increasing counts"),
    (["demo", "--tiny", "--demos", "2,four"], "comma-separated whole numbers"),
])
def test_bad_input_is_one_clear_line(args, message):
    proc = run_cli(*args)
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and message in lines[0], proc.stderr
    assert "Traceback" not in proc.stderr


def test_malformed_scene_file_is_one_clear_line(tmp_path):
    bad = tmp_path / "bad.json"
    bad.write_text('{"name": "bad", "cylinders": [{"x_m": 1}]}')
    proc = run_cli("sim", "--scene", str(bad), "--duration", "0.1")
    assert proc.returncode == 2 and len(proc.stderr.strip().splitlines()) == 1, proc.stderr


def test_help_lists_every_command(capsys):
    with pytest.raises(SystemExit):
        main(["--help"])
    out = capsys.readouterr().out
    for name in ("sim", "demo", "reach"):
        assert name in out


def test_demo_runs_end_to_end_at_a_tiny_size(tmp_path):
    out, cache = tmp_path / "report", tmp_path / "cache"
    proc = subprocess.run([sys.executable, "-m", "crazy_safegil.cli", "demo", "--tiny", "--out", str(out),
                           "--cache", str(cache)], capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-2000:]
    for name in ("report.md", "trajectories.png", "value_distribution.png", "collisions_vs_demos.png",
                 "results.json"):
        assert (out / name).is_file(), name
    assert list(cache.glob("collect/*/rerun/collection.rrd"))
    assert list(cache.glob("export/*/policy.c"))
    # The tables printed and reported are the results, pooled over pilots from flights actually flown.
    from crazy_safegil.demo import pooled
    from crazy_safegil.demo.config import RUN_KEYS, UNSEEN

    cfg = DemoConfig.tiny()
    body = json.loads((out / "results.json").read_text())
    res = DemoResult(**{k: v for k, v in body.items() if k in DemoResult.__dataclass_fields__})
    runs = body["runs"]
    # One run entry per pilot, method, course, demonstration count and seed, with the keys.
    assert runs and all(tuple(r) == RUN_KEYS for r in runs)
    pilots = cfg.pilot_seeds()
    assert sorted({r["pilot"] for r in runs}) == pilots == [p["pilot"] for p in body["pilots"]] and len(pilots) >= 2
    k = cfg.table_demos
    for method in ("bc", "safegil", "bc+filter"):
        for scene in EVAL_SCENES:
            for p in pilots:
                mine = sorted((r for r in runs if r["method"] == method and r["course"] == scene and r["demos"] == k
                               and r["pilot"] == p), key=lambda r: r["seed"])
                assert [r["seed"] for r in mine] == list(range(cfg.seeds))
                assert all(r["trials"] == cfg.trials and abs(r["collision_rate"] + r["goal_rate"] + r["timeout_rate"]
                                                             - 1) < 1e-9 for r in mine)
                assert all(round(r["collision_rate"] * cfg.trials) == r["collision_rate"] * cfg.trials for r in mine)
            # the per-pilot rows add up to the pooled cell
            c = body["pooled"]["table"]["collision_rate"][method][scene]
            assert c["mean"] == pytest.approx(np.mean(c["per_pilot"]))
            assert c["per_pilot"] == pytest.approx(
                [np.mean([r["collision_rate"] for r in runs if r["method"] == method and r["course"] == scene
                          and r["demos"] == k and r["pilot"] == p]) for p in pilots])
            assert c["mean"] == pytest.approx(pooled.pooled_mean(pooled.rate_array(runs, method, scene, k)))
    smaller = {(r["method"], r["course"], r["demos"]) for r in runs if r["demos"] != k}
    assert smaller == {(m, c, kk) for m in ("bc", "safegil") for c in UNSEEN for kk in cfg.demos if kk != k}
    sentence = body["pooled"]["reading"]["sentence"]
    assert sentence in proc.stdout and sentence in (out / "report.md").read_text()
    assert body["config"]["eval_seed_base"] == cfg.eval_seed_base and set(body["diagnostics"]) == {"bc", "safegil"}
    assert (out / "value_slices.png").is_file()
    assert table_markdown(res) in proc.stdout and table_markdown(res, "goal_rate") in proc.stdout
    assert table_markdown(res) in (out / "report.md").read_text()
    assert "--tiny" in (out / "report.md").read_text() and "mean nothing" in (out / "report.md").read_text()
    evals = [json.loads(p.read_text()) for p in cache.glob("eval/*.json")]
    assert evals and all(e["trials"] == cfg.trials and len(e["outcome"]) == cfg.trials for e in evals)
    # Every policy is fitted to all its demonstrations: none is held out for validation.
    runs = [json.loads(p.read_text()) for p in cache.glob("train/*/config.json")]
    assert runs and all(r["history"]["val_episodes"] == [] and r["history"]["train_episodes"] for r in runs)
    # BC's demonstrations carry V but no disturbance; SAFE-GIL's are pushed within dbar x 25 deg.
    for d in cache.glob("collect/*-*-*"):
        frames = store.read_frames(d)
        dist, dbar = store.column(frames, "guidance.d"), store.column(frames, "guidance.dbar")
        assert len(store.read_episodes(d)) == max(cfg.demos)
        assert {f"-p{p}-" in d.name for p in pilots} >= {True}
        assert np.isfinite(store.column(frames, "guidance.value")).all()
        if "-safegil" in d.name:
            assert np.abs(dist).max() > 0 and dbar.max() <= cfg.dmax + 1e-6
            assert (np.abs(dist) <= dbar[:, None] * 25.0 + 1e-4).all()
        else:
            assert "-bc-" in d.name and not np.abs(dist).any() and not dbar.any()
    # Every stage is cached: a rerun recomputes nothing.
    again = subprocess.run([sys.executable, "-m", "crazy_safegil.cli", "demo", "--tiny", "--out", str(out),
                            "--cache", str(cache)], capture_output=True, text=True, timeout=600)
    assert again.returncode == 0 and "collected" not in again.stderr and "building guidance" not in again.stderr


def test_wheel_carries_the_mapped_packages_and_scene_files(tmp_path):
    subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-q",
                    "-w", str(tmp_path), str(ROOT)], check=True, timeout=300)
    wheel = next(tmp_path.glob("crazy_safegil-*.whl"))
    names = set(zipfile.ZipFile(wheel).namelist())
    assert "crazy_safegil/sim/link.py" in names and "crazy_safegil/teleop/flight.py" in names
    assert "crazy_safegil/course/scenes/w22.json" in names and "crazy_safegil/course/dubins_paper.json" in names
    # No generic top-level packages in site-packages.
    assert not any(n.startswith(("sim/", "teleop/")) for n in names)
    target = tmp_path / "site"
    subprocess.run([sys.executable, "-m", "pip", "install", "--no-deps", "-q", "--target", str(target), str(wheel)],
                   check=True, timeout=300)
    code = ("import crazy_safegil.sim.link as s, crazy_safegil.teleop.flight as f, crazy_safegil.course.scene as c; "
            "print(s.__file__); print(f.__file__); print(c.load_scene('w22').name)")
    proc = subprocess.run([sys.executable, "-I", "-c", f"import sys; sys.path.insert(0, {str(target)!r}); {code}"],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr
    sim_file, teleop_file, scene = proc.stdout.split()
    assert sim_file.startswith(str(target)) and teleop_file.startswith(str(target)) and scene == "w22"
