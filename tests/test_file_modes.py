"""Outputs honour the umask (issue 33 item 4): every folder a command makes is 0777 & ~umask and every
file 0666 & ~umask, as `mkdir` and `open` make them, so a lab's group or a web server can read them.
The temporary files and folders the outputs are built in (mkstemp 0600, mkdtemp 0700) are not a
reason for a published output to be private.

Real writers run under umask 022 and 027: an atomic file write, a figure, a recorded dataset, a
training run folder (train_run on a tiny dataset) and its export (ONNX and the C folder).
"""
from __future__ import annotations

import os
import stat
from pathlib import Path

import pytest
from test_dataset import record

from crazy_safegil.files import atomic_write_bytes, current_umask, save_figure


@pytest.fixture(params=[0o022, 0o027], ids=["umask022", "umask027"])
def umask(request):
    old = os.umask(request.param)
    try:
        yield request.param
    finally:
        os.umask(old)


def _wrong_modes(root: Path, mask: int, top: bool = True) -> list[str]:
    """Every folder (with `root` itself when `top`) and file under `root` whose mode is not what
    mkdir / open would give under `mask`."""
    paths = [root] if top else []
    paths += sorted(root.rglob("*")) if root.is_dir() else []
    wrong = []
    for p in paths:
        st = p.lstat()
        if stat.S_ISLNK(st.st_mode):
            continue
        want = (0o777 if stat.S_ISDIR(st.st_mode) else 0o666) & ~mask
        if stat.S_IMODE(st.st_mode) != want:
            wrong.append(f"{p.relative_to(root.parent)}: {stat.S_IMODE(st.st_mode):o}, want {want:o}")
    return wrong


def test_current_umask_reads_without_changing(umask):
    assert current_umask() == umask
    assert current_umask() == umask          # reading it left it as it was


def test_atomic_write_and_figure(tmp_path, umask):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    atomic_write_bytes(tmp_path / "a" / "b" / "x.json", b"{}\n")
    atomic_write_bytes(tmp_path / "a" / "b" / "x.json", b"{}\n")        # replacing keeps the mode
    fig, ax = plt.subplots()
    ax.plot([0, 1], [0, 1])
    save_figure(fig, tmp_path / "a" / "fig.png")
    plt.close(fig)
    assert not _wrong_modes(tmp_path / "a", umask)


def test_dataset_run_and_export(tmp_path, umask):
    from crazy_safegil.export.writer import export_run
    from crazy_safegil.train.policy import TrainConfig, train_run

    data = tmp_path / "data"
    record(data, episodes=2, frames=20)
    run = tmp_path / "models" / "run"
    train_run([data], run, TrainConfig(steps=2, hidden=(4,)), progress=None)
    export_run(run, tmp_path / "exports" / "policy.onnx", tmp_path / "exports" / "c")
    wrong = [w for root in ("data", "models", "exports") for w in _wrong_modes(tmp_path / root, umask)]
    assert not wrong, f"under umask {umask:03o}: {wrong}"
    assert (run / "model.pt").is_file() and (tmp_path / "exports" / "c" / "policy.h").is_file()
