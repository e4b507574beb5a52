"""Nothing the user made is lost (issue 30, item 2).

Every command that replaces an output replaces only what it made there (the output marker of
crazy_safegil/files.py, checked by its content), refuses `.`, `..`, the home folder and any
dataset, and checks before the work starts. A full disk or a read-only folder in the middle of a
recording keeps the finished episodes, the open one's frames (its journal) and meta/info.json.
"""
from __future__ import annotations

import errno
import json

import pytest
from test_dataset import frame, one_kept_one_open, record

from crazy_safegil.cli import main
from crazy_safegil.dataset import store
from crazy_safegil.dataset.check import validate
from crazy_safegil.dataset.store import DatasetWriter
from crazy_safegil.errors import UserError
from crazy_safegil.files import MARKER_FILE, check_output_dir, publish_dir
from crazy_safegil.guidance import build
from crazy_safegil.train import policy as P


class WorkStarted(Exception):
    """Raised where a command's real work begins: every check must come before it."""


def no_work(*a, **k):
    raise WorkStarted()


def one_error_line(capsys, rc):
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and "error:" in err[0], err
    return err[0]


@pytest.fixture(scope="module")
def made(tmp_path_factory):
    """A recorded dataset and a training run made from it by `train_run`."""
    base = tmp_path_factory.mktemp("noloss")
    record(base / "ds", episodes=4, frames=60)
    P.train_run([base / "ds"], base / "run", P.TrainConfig(epochs=1, seed=0, val_frac=0.0), progress=None)
    return base


def test_train_overwrite_keeps_a_dataset_and_notes_inside_the_run(made, tmp_path, capsys, monkeypatch):
    import shutil

    run = tmp_path / "run"
    shutil.copytree(made / "run", run)
    record(run / "mine", episodes=1, frames=20)
    (run / "notes.txt").write_text("my notes")
    monkeypatch.setattr(P, "fit", no_work)
    line = one_error_line(capsys, main(["train", str(made / "ds"), "--out", str(run), "--overwrite"]))
    assert "mine" in line or "notes.txt" in line, line
    assert (run / "notes.txt").read_text() == "my notes" and validate(run / "mine") == []


def test_a_run_is_replaced_only_while_it_holds_what_train_made(made, tmp_path):
    import shutil

    run = tmp_path / "run"
    shutil.copytree(made / "run", run)
    assert check_output_dir(run, P.RUN_KIND) == run                    # untouched: replaceable
    with pytest.raises(UserError, match="pass --overwrite"):
        check_output_dir(run, P.RUN_KIND, overwrite=False)
    with pytest.raises(UserError, match="not a guidance model"):
        check_output_dir(run, build.BUILD_KIND)                          # the marker's kind, by content
    (run / "config.json").write_text((run / "config.json").read_text().replace('"epochs": 1', '"epochs": 2'))
    with pytest.raises(UserError, match="config.json, changed since"):
        check_output_dir(run, P.RUN_KIND)
    # a marker forged by name only (not its content) is not one
    fake = tmp_path / "fake"
    fake.mkdir()
    (fake / MARKER_FILE).write_text('{"kind": "training run"}')
    (fake / "model.pt").write_bytes(b"mine")
    with pytest.raises(UserError, match="no output marker"):
        check_output_dir(fake, P.RUN_KIND)
    # what a command writes later into its own folder (a plot, an ONNX export) is recorded
    tmp = tmp_path / ".new"
    tmp.mkdir()
    (tmp / "a.txt").write_text("a")
    publish_dir(tmp, tmp_path / "new", "test output")
    from crazy_safegil.files import atomic_write_bytes

    atomic_write_bytes(tmp_path / "new" / "b.bin", b"b")
    assert check_output_dir(tmp_path / "new", "test output")
    assert json.loads((tmp_path / "new" / MARKER_FILE).read_text())["files"].keys() == {"a.txt", "b.bin"}


def test_export_refuses_to_write_into_a_dataset(made, capsys):
    info = made / "ds" / "meta" / "info.json"
    before = info.read_bytes()
    line = one_error_line(capsys, main(["export", str(made / "run"), "--onnx", str(info), "--check", "0"]))
    assert "inside the dataset" in line and info.read_bytes() == before
    one_error_line(capsys, main(["export", str(made / "run"), "--c", str(made / "ds" / "c"), "--check", "0"]))
    assert not (made / "ds" / "c").exists()


def test_an_output_file_is_replaced_only_when_this_project_wrote_it(made, tmp_path, capsys):
    mine = tmp_path / "policy.onnx"
    mine.write_bytes(b"my own model")
    one_error_line(capsys, main(["export", str(made / "run"), "--onnx", str(mine), "--check", "0"]))
    assert mine.read_bytes() == b"my own model"
    ours = tmp_path / "ours.onnx"
    assert main(["export", str(made / "run"), "--onnx", str(ours), "--check", "0"]) == 0
    assert main(["export", str(made / "run"), "--onnx", str(ours), "--check", "0", "--overwrite"]) == 0  # our own


def test_export_replaces_its_own_output_only_with_overwrite(made, tmp_path, capsys, monkeypatch):
    from crazy_safegil.export import writer

    run, c, onnx = str(made / "run"), tmp_path / "c", tmp_path / "p.onnx"
    assert main(["export", run, "--c", str(c), "--onnx", str(onnx), "--check", "0"]) == 0
    before = {p.name: p.read_bytes() for p in [onnx, *c.iterdir()]}
    capsys.readouterr()
    real = writer.export_run
    monkeypatch.setattr(writer, "export_run", no_work)
    line = one_error_line(capsys, main(["export", run, "--c", str(c), "--check", "0"]))
    assert f"--c {c}/policy.h exists; pass --overwrite" in line, line
    line = one_error_line(capsys, main(["export", run, "--onnx", str(onnx), "--check", "0"]))
    assert f"--onnx {onnx} exists; pass --overwrite" in line, line
    assert {p.name: p.read_bytes() for p in [onnx, *c.iterdir()]} == before
    monkeypatch.setattr(writer, "export_run", real)
    assert main(["export", run, "--c", str(c), "--onnx", str(onnx), "--check", "0", "--overwrite"]) == 0


def test_guidance_build_keeps_a_folder_of_the_users_files(tmp_path, capsys, monkeypatch):
    f = tmp_path / "F"
    f.mkdir()
    (f / "guidance.json").write_text('{"mine": true}')
    (f / "values.npz").write_bytes(b"my values")
    monkeypatch.setattr(build, "_solved_grid", no_work)
    line = one_error_line(capsys, main(["guidance", "build", "--scene", "w11", "--out", str(f)]))
    assert "no output marker" in line
    assert (f / "guidance.json").read_text() == '{"mine": true}' and (f / "values.npz").read_bytes() == b"my values"


@pytest.mark.parametrize("where", [".", "..", "home"])
def test_dot_dotdot_and_home_are_refused_before_any_work(made, tmp_path, capsys, monkeypatch, where):
    cwd = tmp_path / "a" / "b"
    cwd.mkdir(parents=True)
    monkeypatch.chdir(cwd)
    home = tmp_path / "home"
    home.mkdir()
    monkeypatch.setenv("HOME", str(home))
    out = str(home) if where == "home" else where
    monkeypatch.setattr(build, "_solved_grid", no_work)
    monkeypatch.setattr(P, "fit", no_work)
    one_error_line(capsys, main(["guidance", "build", "--scene", "w11", "--out", out]))
    one_error_line(capsys, main(["train", str(made / "ds"), "--out", out, "--overwrite"]))
    with pytest.raises(UserError):
        DatasetWriter(out)
    assert (cwd.exists() and home.exists() and not any(home.iterdir()))


def test_no_output_inside_a_dataset_nor_over_one(made, tmp_path, capsys, monkeypatch):
    ds = made / "ds"
    with pytest.raises(UserError, match="inside the dataset"):
        DatasetWriter(ds / "more")
    with pytest.raises(UserError, match="inside the dataset"):
        DatasetWriter(ds / "meta" / "x", append=True)
    monkeypatch.setattr(P, "fit", no_work)
    other = tmp_path / "other"
    record(other, episodes=1, frames=20)
    line = one_error_line(capsys, main(["train", str(ds), "--out", str(other), "--overwrite"]))
    assert "holds a dataset" in line and validate(other) == []
    assert not (ds / "more").exists()


# ---------------------------------------------------------------------- a full disk, a read-only folder
class Disk:
    """Makes the dataset writer's files fail as a full disk (ENOSPC) or a read-only folder (EROFS)
    does: every write while `full` is set; with `ok` = n, the atomic write after n more of them
    (and every one after it, or only that one with `once`)."""

    def __init__(self, monkeypatch, err=errno.ENOSPC):
        self.full, self.ok, self.once, self.err = False, None, False, err
        atomic, journal = store.atomic_write_bytes, store._open_journal
        disk = self

        def write(path, data):
            if disk.ok is not None:
                disk.ok -= 1
                if disk.ok < 0:
                    disk.full, disk.ok = True, None
                    if disk.once:
                        disk.full = False
                        raise OSError(disk.err, "No space left on device")
            disk.check()
            atomic(path, data)

        class Journal:
            def __init__(self, f):
                self.f = f

            def write(self, s):
                disk.check()
                return self.f.write(s)

            def flush(self):
                disk.check()
                self.f.flush()

            def fileno(self):
                return self.f.fileno()

            def close(self):
                self.f.close()

        monkeypatch.setattr(store, "atomic_write_bytes", write)
        monkeypatch.setattr(store, "_open_journal", lambda p: Journal(journal(p)))

    def check(self):
        if self.full:
            raise OSError(self.err, "No space left on device" if self.err == errno.ENOSPC else "Read-only file system")

    def free(self):
        self.full, self.ok = False, None


def fly_into(root, disk, first_episode, at_frame=None, at_commit=None):
    """One finished episode (unless first_episode), then one that meets the full disk."""
    w = DatasetWriter(root)
    raised = []
    if not first_episode:
        w.begin_episode("w22", "scripted", 0, True, 0.3)
        for k in range(80):
            w.add_frame(**frame(k))
        w.end_episode("goal")
    w.begin_episode("w22", "scripted", 1, True, 0.3)
    try:
        for k in range(250):
            if k == at_frame:
                disk.full = True
            w.add_frame(**frame(k))
        disk.ok = at_commit
        w.end_episode("goal")
    except OSError as exc:
        raised.append(exc)
    try:
        w.close()                      # the session's end: the open episode is tried once more
    except OSError as exc:
        raised.append(exc)
    return raised


def journal_frames(root):
    return [len(p.read_text().splitlines()) - 1 for p in (root / "journal").glob("episode-*.jsonl")]


@pytest.mark.parametrize("err", [errno.ENOSPC, errno.EROFS])
def test_a_full_disk_in_the_first_episode_leaves_a_readable_dataset_and_its_journal(tmp_path, monkeypatch, err):
    disk = Disk(monkeypatch, err)
    root = tmp_path / "ds"
    assert fly_into(root, disk, first_episode=True, at_frame=150)
    disk.free()
    assert store.is_dataset(root) and store.read_episodes(root) == []       # no --recover needed to read it
    assert journal_frames(root) and journal_frames(root)[0] >= 100           # the frames up to the last flush
    assert store.recover(root) == [0] and validate(root) == []


def test_a_commit_that_fails_midway_keeps_the_dataset_as_it_was(tmp_path, monkeypatch):
    disk = Disk(monkeypatch)
    root = tmp_path / "ds"
    # the data file and the episode table are written, then the disk is full for good
    assert fly_into(root, disk, first_episode=False, at_commit=2)
    disk.free()
    eps = store.read_episodes(root)
    assert eps[0]["length"] == 80 and eps[0]["status"] == "complete"
    assert len(store.read_frames(root)) == sum(e["length"] for e in eps)    # readable as it stands
    store.recover(root)
    eps = store.read_episodes(root)
    assert [e["seed"] for e in eps] == [0, 1] and validate(root) == []       # the episode once, not twice


def test_a_commit_failed_once_is_undone_and_the_episode_kept_when_space_returns(tmp_path, monkeypatch):
    disk = Disk(monkeypatch)
    root = tmp_path / "ds"
    w = one_kept_one_open(root, 120)
    disk.ok, disk.once = 3, True      # info.json fails; the undo's writes find space again
    with pytest.raises(OSError):
        w.end_episode("goal")
    disk.free()
    assert [e["length"] for e in store.read_episodes(root)] == [80]
    assert validate(root) == ["an interrupted episode awaits recovery in journal/ (the next writer, or "
                              "`safegil data check --recover`, turns it into an episode marked interrupted)"]
    w.close()                         # the open episode, committed now that there is space
    assert [e["length"] for e in store.read_episodes(root)] == [80, 120] and validate(root) == []
