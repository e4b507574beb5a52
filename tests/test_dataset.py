"""Dataset writing, reading, durability and recovery."""
from __future__ import annotations

import json
import math
import subprocess
import sys

import numpy as np
import pytest

from crazy_safegil.dataset import store
from crazy_safegil.dataset.store import DatasetError, DatasetWriter


def frame(k, guided=True):
    return {"time.firmware": k * 0.01, "observation.state": np.arange(9) + k,
            "observation.environment_state": np.full(8, 4.0),
            "action": [1.0, -2.0], "guidance.d": [0.5, 0.0] if guided else [0.0, 0.0],
            "guidance.dbar": 0.2 if guided else 0.0, "guidance.value": 0.3 if guided else math.nan,
            "command.applied": [1.5, -2.0], "command.z": 0.5, "loop.dt": 0.01,
            "flag.crashed": False, "flag.filter": False, "flag.link_lost": False}


def one_kept_one_open(root, open_frames):
    """A writer with episode 0 (80 frames) kept and episode 1 open with `open_frames` frames."""
    w = DatasetWriter(root)
    w.begin_episode("w22", "scripted", 0, True, 0.3)
    for k in range(80):
        w.add_frame(**frame(k))
    w.end_episode("goal")
    w.begin_episode("w22", "scripted", 1, True, 0.3)
    for k in range(open_frames):
        w.add_frame(**frame(k))
    return w


def record(root, episodes=2, frames=50, append=False):
    w = DatasetWriter(root, append=append)
    for e in range(episodes):
        w.begin_episode("w22", "scripted", e, True, 0.3)
        for k in range(frames):
            w.add_frame(**frame(k))
        w.end_episode("goal")
    w.close()
    return w


def test_round_trip_layout_and_columns(tmp_path):
    root = tmp_path / "ds"
    record(root)
    info = store.read_info(root)
    assert info["codebase_version"] == "v3.0" and info["fps"] == 100
    assert info["total_episodes"] == 2 and info["total_frames"] == 100
    assert (root / "data/chunk-000/file-000.parquet").is_file()
    assert (root / "meta/episodes/chunk-000/file-000.parquet").is_file()
    table = store.read_frames(root)
    state = store.column(table, "observation.state")
    assert state.shape == (100, 9) and state.dtype == np.float32
    assert store.column(table, "index").tolist() == list(range(100))
    assert store.column(table, "frame_index")[50] == 0 and store.column(table, "episode_index")[50] == 1
    stats = json.loads((root / "meta/stats.json").read_text())
    assert stats["action"]["mean"] == [1.0, -2.0]


def test_refuses_to_overwrite_and_appends_only_when_asked(tmp_path):
    root = tmp_path / "ds"
    record(root, episodes=1)
    with pytest.raises(DatasetError, match="already holds a dataset"):
        DatasetWriter(root)
    record(root, episodes=1, append=True)
    assert store.read_info(root)["total_episodes"] == 2
    (tmp_path / "other").mkdir()
    (tmp_path / "other" / "notes.txt").write_text("mine")
    with pytest.raises(DatasetError, match="not empty"):
        DatasetWriter(tmp_path / "other")


KILLED = r"""
import os, sys
sys.path.insert(0, {tests!r})
from test_dataset import one_kept_one_open
w = one_kept_one_open({root!r}, 250)
os._exit(9)   # killed mid-episode: no close, no flush beyond the journal's own
"""


def test_killed_process_keeps_finished_episodes_and_recovers_the_open_one(tmp_path):
    root = tmp_path / "ds"
    code = KILLED.format(tests=str(__import__("pathlib").Path(__file__).parent), root=str(root))
    proc = subprocess.run([sys.executable, "-c", code], timeout=60)
    assert proc.returncode == 9
    eps = store.read_episodes(root)
    assert [e["length"] for e in eps] == [80] and eps[0]["status"] == "complete"
    assert store.recover(root) == [1]
    eps = store.read_episodes(root)
    assert eps[1]["status"] == "interrupted" and 200 <= eps[1]["length"] <= 250
    assert len(store.read_frames(root)) == 80 + eps[1]["length"]


def test_not_a_dataset_is_one_clear_error(tmp_path):
    with pytest.raises(DatasetError, match="not a dataset"):
        store.read_info(tmp_path)
    (tmp_path / "meta").mkdir()
    (tmp_path / "meta" / "info.json").write_text("{oops")
    with pytest.raises(DatasetError, match="not valid JSON"):
        store.read_info(tmp_path)


# ---------------------------------------------------------------------- the LeRobot v3.0 layout
LEGACY = __import__("pathlib").Path(__file__).parent / "data" / "legacy-0.1"
# Recorded by crazy_safegil 0.1 (commit ebbd686): two real-time scripted flights over sim://w22
# cut to 40 frames, plus the journal of a third episode left open (25 frames from the middle of a
# flight, its clock restarted at 0). The timestamps are the firmware clock, with the gaps of the
# telemetry samples a loaded machine missed.


def lerobot_info_keys():
    # lerobot.datasets.utils.DatasetInfo (0.7.1), less the two it leaves out when unset.
    return {"codebase_version", "fps", "features", "total_episodes", "total_frames", "total_tasks", "chunks_size",
            "data_files_size_in_mb", "video_files_size_in_mb", "data_path", "video_path", "robot_type", "splits"}


def test_the_layout_is_the_one_lerobot_reads(tmp_path):
    import pyarrow.parquet as pq

    from crazy_safegil.dataset import schema
    from crazy_safegil.dataset.check import validate

    root = tmp_path / "ds"
    w = DatasetWriter(root)
    for e, n in enumerate((30, 45)):
        w.begin_episode("w22", "scripted", e, True, 0.3)
        for k in range(n):
            f = frame(k)
            f["time.firmware"] = k * 0.01 + (0.02 if k > 10 else 0.0)       # a missed sample at k = 11
            w.add_frame(**f)
        w.end_episode("goal")
    w.close()
    info = json.loads((root / "meta/info.json").read_text())
    assert set(info) == lerobot_info_keys()
    assert info["splits"] == {"train": "0:2"} and info["total_tasks"] == 1
    assert {k: info["features"][k] for k in schema.BOOKKEEPING} == {
        k: {"dtype": "int64" if k != "timestamp" else "float32", "shape": [1], "names": None}
        for k in schema.BOOKKEEPING}
    tasks = pq.read_table(root / "meta/tasks.parquet")
    assert json.loads(tasks.schema.metadata[b"pandas"])["index_columns"] == ["task"]
    assert tasks.to_pylist() == [{"task_index": 0, "task": "fly the course to the goal"}]
    eps = pq.read_table(root / "meta/episodes/chunk-000/file-000.parquet").to_pylist()
    assert [(e["meta/episodes/chunk_index"], e["meta/episodes/file_index"], e["data/file_index"]) for e in eps] \
        == [(0, 0, 0), (0, 0, 1)]
    assert eps[1]["stats/observation.state/q50"] and len(eps[1]["stats/observation.state/q99"]) == 9
    assert eps[1]["stats/index/min"] == [30.0] and eps[1]["stats/index/count"] == [45]
    stats = json.loads((root / "meta/stats.json").read_text())
    assert set(stats) == {f.name for f in schema.FEATURES}
    assert set(stats["flag.crashed"]) == set(schema.STAT_KEYS) and stats["frame_index"]["max"] == [44.0]
    t = store.read_frames(root)
    fi = store.column(t, "frame_index")
    assert np.allclose(store.column(t, "timestamp"), fi / 100, atol=1e-6)    # what LeRobot assumes
    assert store.column(t, "time.firmware")[11] == pytest.approx(0.13)      # the drone's clock, kept
    assert validate(root) == []


def test_statistics_follow_lerobots_algorithm():
    from crazy_safegil.dataset import stats

    rng = np.random.default_rng(0)
    a, b = rng.normal(1.0, 2.0, (700, 3)), rng.uniform(-5, 5, (300, 3))
    sa = stats.feature_stats(a)
    assert np.allclose(sa["mean"], a.mean(0)) and np.allclose(sa["std"], a.std(0))
    # Quantiles from a 5000-bin histogram: the q-th order statistic, to a bin and a neighbour.
    width = (a.max(0) - a.min(0)) / stats.HISTOGRAM_BINS
    order = np.sort(a, axis=0)
    for key, q in (("q01", 0.01), ("q10", 0.1), ("q50", 0.5), ("q99", 0.99)):
        k = round(q * len(a))                                      # 1-based rank
        assert (order[k - 2] - width <= sa[key]).all() and (sa[key] <= order[k] + width).all(), key
    # Over episodes: exact count-weighted moments, extremes, and LeRobot's quantile envelope.
    agg = stats.aggregate([sa, stats.feature_stats(b)])
    both = np.concatenate([a, b])
    assert np.allclose(agg["mean"], both.mean(0)) and np.allclose(agg["std"], both.std(0))
    assert np.array_equal(agg["min"], both.min(0)) and agg["count"].tolist() == [1000]
    assert (agg["q01"] == np.minimum(sa["q01"], stats.feature_stats(b)["q01"])).all()
    # A row with a NaN is left out; a feature without one finite row drops out of the aggregate.
    c = a.copy()
    c[5, 1] = np.nan
    assert stats.feature_stats(c)["count"].tolist() == [699]
    empty = stats.feature_stats(np.full((10, 3), np.nan))
    assert np.allclose(stats.aggregate([sa, empty])["mean"], sa["mean"])


def test_statistics_of_a_constant_column_at_any_magnitude():
    """A constant column's 5000 bins over [x - 1e-10, x + 1e-10] have no distinct float64 edges once
    |x| is above ~256: episode_index is such a column from episode 256 on, and every later commit
    failed."""
    from crazy_safegil.dataset import stats

    for x in (0.0, 1.0, 255.0, 256.0, 300.0, 4000.0, 1e6):
        s = stats.feature_stats(np.full((50, 1), x))
        assert s["min"] == s["max"] == s["mean"] == x and s["std"] == 0.0 and s["count"].tolist() == [50]
        for key in ("q01", "q10", "q50", "q90", "q99"):
            assert s[key] == pytest.approx(x, abs=2e-10), (x, key)
    frames = [{"time.firmware": i / 100, "observation.state": (0.1,) * 9,
               "observation.environment_state": (4.0,) * 8,
               "action": (1.0, 2.0)} for i in range(5)]
    ep_stats = store._episode_stats(store._frames_table(frames, 300, 12_000, 0))
    assert ep_stats["episode_index"]["q50"] == pytest.approx(300.0, abs=2e-10)
    assert ep_stats["index"]["min"] == 12_000


def test_reads_files_lerobot_wrote_with_several_episodes(tmp_path):
    import pyarrow as pa
    import pyarrow.parquet as pq

    from crazy_safegil.dataset.check import validate

    root = tmp_path / "ds"
    record(root, episodes=3, frames=20)
    # LeRobot's merge packs episodes into one file through pandas (variable-size lists) and drops
    # nothing else; here episodes 0 and 1 share file-000 the way it writes them.
    parts = [pq.read_table(root / f"data/chunk-000/file-00{i}.parquet") for i in (0, 1)]
    t = pa.concat_tables(parts)
    t = t.cast(pa.schema([pa.field(f.name, pa.list_(f.type.value_type)) if pa.types.is_fixed_size_list(f.type)
                          else f for f in t.schema]))
    pq.write_table(t, root / "data/chunk-000/file-000.parquet")
    (root / "data/chunk-000/file-001.parquet").unlink()
    ep_path = root / "meta/episodes/chunk-000/file-000.parquet"
    eps = pq.read_table(ep_path).to_pylist()
    eps[1]["data/file_index"] = 0
    pq.write_table(pa.Table.from_pylist(eps, schema=pq.read_schema(ep_path)), ep_path)
    frames = store.read_frames(root)
    assert store.column(frames, "index").tolist() == list(range(60))
    assert len(store.read_frames(root, [store.read_episodes(root)[1]])) == 20
    assert validate(root) == []


def test_check_catches_what_would_break_lerobot(tmp_path):
    import pyarrow.parquet as pq

    from crazy_safegil.dataset.check import validate

    root = tmp_path / "ds"
    record(root, episodes=2, frames=20)
    path = root / "data/chunk-000/file-001.parquet"
    t = pq.read_table(path)
    ts = store.column(t, "timestamp").copy()
    ts[3] += 0.004
    pq.write_table(t.set_column(0, "timestamp", pa_array(ts)), path)
    (root / "data/chunk-000/file-007.parquet").write_bytes((root / "data/chunk-000/file-000.parquet").read_bytes())
    info = json.loads((root / "meta/info.json").read_text())
    info["writer"] = "someone"
    (root / "meta/info.json").write_text(json.dumps(info))
    problems = "\n".join(validate(root))
    assert "episode 1: timestamp is not frame_index / 100" in problems
    assert "file-007.parquet belongs to no episode" in problems
    assert "unknown keys ['writer']" in problems


def pa_array(values):
    import pyarrow as pa

    return pa.array(values, pa.float32())


def test_an_older_recording_is_read_and_migrated(tmp_path):
    import shutil

    from crazy_safegil.dataset.check import summary, validate

    root = tmp_path / "old"
    shutil.copytree(LEGACY, root)
    assert store.layout(root) == 1
    t = store.read_frames(root)
    fw, fi = store.column(t, "time.firmware"), store.column(t, "frame_index")
    assert np.allclose(store.column(t, "timestamp"), fi / 100, atol=1e-6)
    assert (np.abs(fw - fi / 100) > 0.005).any()                 # the old timestamps: the firmware clock
    assert not store.column(t, "guidance.has_value").any() and (store.column(t, "guidance.value") == 0).all()
    assert summary(root)["late_frames"] > 0
    assert "safegil data migrate" in validate(root)[0]
    assert store.migrate(root) and store.layout(root) == store.LAYOUT and not store.migrate(root)
    assert not (root / "meta/tasks.jsonl").exists()
    assert np.array_equal(store.column(store.read_frames(root), "time.firmware"), fw)
    assert validate(root) == ["an interrupted episode awaits recovery in journal/ (the next writer, or "
                              "`safegil data check --recover`, turns it into an episode marked interrupted)"]
    assert store.recover(root) == [2]                            # the old writer's journal
    eps = store.read_episodes(root)
    assert eps[2]["status"] == "interrupted" and eps[2]["length"] == 25
    assert store.read_provenance(root)["guidance"]["mode"] == "gradient"
    assert validate(root) == []


def test_appending_to_an_older_recording_migrates_it_first(tmp_path):
    import shutil

    from crazy_safegil.dataset.check import validate

    root = tmp_path / "old"
    shutil.copytree(LEGACY, root)
    record(root, episodes=1, frames=15, append=True)
    assert [e["status"] for e in store.read_episodes(root)] == ["complete", "complete", "interrupted", "complete"]
    assert validate(root) == []


def test_rerun_opens_the_dataset_with_its_own_lerobot_reader(tmp_path):
    from rerun.experimental import LeRobotReader

    root = tmp_path / "ds"
    record(root, episodes=2, frames=25)
    reader = LeRobotReader(root)
    assert reader.version == "v3" and reader.episodes() == [0, 1]
    rows = {c.entity_path: c.num_rows for c in reader.stream(1) if not c.is_static}
    assert rows["/time.firmware"] == 25 and rows["/observation.state"] == 25
    assert rows["/observation.environment_state"] == 25
    # rerun's reader skips bool (and int8/uint8/int64) features; the float32 0/1 flags it plots
    assert all(rows.get(f"/{name}") == 25 for name in FLAGS), sorted(rows)


# ---------------------------------------------------------------------- what LeRobot trains on, rerun plots
LAYOUT_2 = __import__("pathlib").Path(__file__).parent / "data" / "layout-2"
# Recorded by DatasetWriter at commit fbc29f2 (layout 2): two episodes of 6 frames, the ToF row as
# observation.tof and bool flags (flag.filter True at frame 2, flag.crashed at episode 1's last
# frame, guidance.has_value False from frame 4 on).
ZONE_NAMES = [f"tof_d{i}_m" for i in range(8)]
FLAGS = ("guidance.has_value", "flag.crashed", "flag.filter", "flag.link_lost")


def test_the_tof_row_is_lerobots_environment_state_and_flags_are_float32(tmp_path):
    import pyarrow as pa
    import pyarrow.parquet as pq

    root = tmp_path / "ds"
    w = DatasetWriter(root)
    w.begin_episode("w22", "scripted", 0, True, 0.3)
    for k in range(10):
        w.add_frame(**{**frame(k), "flag.crashed": k == 9, "flag.filter": np.bool_(k == 3)})
    w.end_episode("crashed")
    w.close()
    feats = store.read_info(root)["features"]
    assert "observation.tof" not in feats
    assert {k: feats["observation.environment_state"][k] for k in ("dtype", "shape", "names")} == {
        "dtype": "float32", "shape": [8], "names": ZONE_NAMES}
    raw = pq.read_table(root / "data/chunk-000/file-000.parquet")
    assert raw.schema.field("observation.environment_state").type == pa.list_(pa.float32(), 8)
    for name in FLAGS:
        assert feats[name]["dtype"] == "float32" and raw.schema.field(name).type == pa.float32(), name
    assert raw.column("flag.crashed").to_pylist() == [0.0] * 9 + [1.0]
    assert raw.column("flag.filter").to_pylist()[2:5] == [0.0, 1.0, 0.0]
    assert raw.column("guidance.has_value").to_pylist() == [1.0] * 10


def test_migrate_renames_the_tof_row_of_a_layout_2_recording(tmp_path, capsys):
    import shutil

    import pyarrow as pa
    import pyarrow.parquet as pq

    from crazy_safegil.cli import main
    from crazy_safegil.dataset.check import validate

    root = tmp_path / "old"
    shutil.copytree(LAYOUT_2, root)
    assert store.layout(root) == 2
    assert "safegil data migrate" in validate(root)[0]
    assert main(["data", "check", str(root)]) == 1
    assert "extra feature" not in capsys.readouterr().out        # observation.tof is no extra: it is old
    before = store.read_frames(root)                 # read as it is, in the current schema
    assert store.column(before, "observation.environment_state").shape == (12, 8)
    assert main(["data", "migrate", str(root)]) == 0
    assert "migrated" in capsys.readouterr().out
    assert store.layout(root) == store.LAYOUT and not store.migrate(root)
    info = json.loads((root / "meta/info.json").read_text())
    assert "observation.tof" not in info["features"]
    assert info["features"]["observation.environment_state"]["names"] == ZONE_NAMES
    assert all(info["features"][n]["dtype"] == "float32" for n in FLAGS)
    assert list(json.loads((root / "meta/stats.json").read_text())).count("observation.environment_state") == 1
    ep_cols = pq.read_schema(root / "meta/episodes/chunk-000/file-000.parquet").names
    assert "stats/observation.environment_state/q99" in ep_cols and not any("observation.tof" in c for c in ep_cols)
    raw = pq.read_table(root / "data/chunk-000/file-001.parquet")
    assert "observation.tof" not in raw.column_names and raw.schema.field("flag.crashed").type == pa.float32()
    assert raw.column("flag.crashed").to_pylist() == [0.0] * 5 + [1.0]
    assert json.loads((root / "meta/safegil.json").read_text())["layout"] == store.LAYOUT
    assert store.read_frames(root).equals(before)
    assert validate(root) == []


def test_an_interrupted_migration_leaves_a_readable_dataset_that_migrates_again(tmp_path, monkeypatch):
    import shutil

    from crazy_safegil.dataset.check import validate

    root = tmp_path / "old"
    shutil.copytree(LAYOUT_2, root)
    before = store.read_frames(root)
    real = store._atomic_write_json

    def full_disk_at_info(path, obj):
        if path.name == "info.json":
            raise OSError(28, "No space left on device")
        real(path, obj)

    monkeypatch.setattr(store, "_atomic_write_json", full_disk_at_info)
    with pytest.raises(OSError):
        store.migrate(root)
    monkeypatch.undo()
    assert store.layout(root) == 2 and not list(root.rglob("*.tmp*"))     # no half-written file
    assert store.read_frames(root).equals(before)
    assert store.migrate(root) and validate(root) == [] and store.read_frames(root).equals(before)


def add_feature_as_lerobot_does(root, name="observation.tof_copy"):
    """What lerobot.datasets.dataset_tools.add_features leaves: the column in every data file, its
    info.json entry, its stats.json entry and its stats/* columns in the episode table."""
    import pyarrow.parquet as pq

    from crazy_safegil.dataset import schema, stats

    for path in sorted(root.glob("data/*/*.parquet")):
        t = pq.read_table(path)
        pq.write_table(t.append_column(name, t.column("observation.environment_state")), path)
    info = json.loads((root / "meta/info.json").read_text())
    info["features"][name] = {"dtype": "float32", "shape": [8], "names": None}
    (root / "meta/info.json").write_text(json.dumps(info))
    total = stats.feature_stats(store.column(store.read_frames(root), "observation.environment_state"))
    st = json.loads((root / "meta/stats.json").read_text())
    st[name] = {k: v.tolist() for k, v in total.items()}
    (root / "meta/stats.json").write_text(json.dumps(st))
    path = root / "meta/episodes/chunk-000/file-000.parquet"
    t = pq.read_table(path)
    for key in schema.STAT_KEYS:
        t = t.append_column(f"stats/{name}/{key}", t.column(f"stats/observation.environment_state/{key}"))
    pq.write_table(t, path)


def test_check_reports_a_feature_another_tool_added_and_passes(tmp_path, capsys):
    from crazy_safegil.cli import main
    from crazy_safegil.dataset import check

    root = tmp_path / "ds"
    record(root, episodes=2, frames=20)
    add_feature_as_lerobot_does(root)
    assert check.validate(root) == []
    assert check.extra_features(root) == ["extra feature 'observation.tof_copy' (added by another tool), not checked"]
    assert main(["data", "check", str(root)]) == 0
    out = capsys.readouterr().out
    assert "extra feature 'observation.tof_copy' (added by another tool), not checked" in out
    assert out.rstrip().endswith(": OK")
    with pytest.raises(DatasetError, match="extra feature 'observation.tof_copy'.*another --out"):
        DatasetWriter(root, append=True)          # new episodes would lack the column
