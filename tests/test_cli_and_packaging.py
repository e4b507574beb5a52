"""The `safegil` command's contract for bad input, and the package as installed from a wheel."""
from __future__ import annotations

import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

from crazy_safegil.cli import main

ROOT = Path(__file__).resolve().parents[1]


def run_cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "crazy_safegil.cli", *args], capture_output=True, text=True,
                          timeout=60)


@pytest.mark.parametrize("args, message", [
    (["sim", "--scene", "atlantis", "--duration", "0.1"], "unknown scene 'atlantis'"),
    (["sim", "--scene", "/nonexistent/scene.json", "--duration", "0.1"], "not found"),
    (["sim", "--udp", "70000", "--duration", "0.1"], "not a port number"),
    (["fly", "--uri", "sim://atlantis", "--pilot", "scripted", "--out", "/tmp/never-written"], "unknown scene 'atlantis'"),
    (["demo", "--full", "--tiny"], "exclude each other"),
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
    assert "| BC |" in proc.stdout and "| SAFE-GIL |" in proc.stdout and "| BC + filter |" in proc.stdout
    for name in ("report.md", "trajectories.png", "value_distribution.png", "collisions_vs_demos.png",
                 "results.json"):
        assert (out / name).is_file(), name
    assert list(cache.glob("collect/*/rerun/collection.rrd"))
    assert list(cache.glob("export/*/policy.c"))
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
    assert "crazy_safegil/sim/scenes/w22.json" in names
    # No generic top-level packages in site-packages.
    assert not any(n.startswith(("sim/", "teleop/")) for n in names)
    target = tmp_path / "site"
    subprocess.run([sys.executable, "-m", "pip", "install", "--no-deps", "-q", "--target", str(target), str(wheel)],
                   check=True, timeout=300)
    code = ("import crazy_safegil.sim.scene as s, crazy_safegil.teleop.flight as f; "
            "print(s.__file__); print(s.load_scene('w22').name)")
    proc = subprocess.run([sys.executable, "-I", "-c", f"import sys; sys.path.insert(0, {str(target)!r}); {code}"],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr
    assert str(target) in proc.stdout and "w22" in proc.stdout
