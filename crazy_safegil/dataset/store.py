"""Writing and reading flight datasets so that a finished episode is never lost.

Layout (LeRobotDataset v3.0, what LeRobot 0.7 reads, edits and merges):

    DIR/meta/info.json                      features, fps, counts, path templates, splits
    DIR/meta/stats.json                     per feature: min, max, mean, std, count, q01..q99
    DIR/meta/tasks.parquet                  the task strings (index) and their task_index
    DIR/meta/episodes/chunk-CCC/file-FFF.parquet   one row per episode, with per-episode stats
    DIR/meta/safegil.json                   ours: layout version, writer, guidance provenance
    DIR/data/chunk-CCC/file-FFF.parquet     frames; one file per episode (episode = 1000 C + F)
    DIR/journal/episode-NNNNNN.jsonl        the episode being recorded (frames as JSON lines)

Durability: a finished episode's frame file is written to a temporary name and renamed into
place (atomic on POSIX), then the metadata files are rewritten the same way, info.json last,
so a crash leaves either the old or the new dataset, never a half. While an episode runs its
frames go to a journal, flushed every second; if the process dies, the next `DatasetWriter`
on the folder (or `recover()`) turns the journal into an episode marked `status = "interrupted"`.
A new dataset's metadata (no episode yet) is written before its first journal, so once a folder
holds anything recorded it is a dataset that reads without `--recover`. A commit that fails (a
full disk, a folder turned read-only) is undone: the episode's files are removed and the metadata
written back as it was, so the dataset stays the one before the episode and the journal keeps the
episode's frames for recovery (a commit whose undo failed too is not recovered a second time).
Every file is written without following a link (crazy_safegil/files.py).

Older recordings are read as they are and upgraded by `migrate()`: layout 1 (crazy_safegil 0.1
before this layout: meta/tasks.jsonl, the firmware clock in `timestamp`, no per-episode
statistics) and layout 2 (the ToF row as `observation.tof`, which LeRobot's policies do not take
as an input, and bool flags, which rerun's LeRobot reader skips; schema.py).
"""
from __future__ import annotations

import json
import math
import os
from pathlib import Path
from typing import Callable

import numpy as np
import pyarrow as pa
import pyarrow.compute  # noqa: F401 - else pyarrow imports it inside the first episode's commit: 80 ms
import pyarrow.parquet as pq

from crazy_safegil import __version__, validate
from crazy_safegil.dataset import schema, stats
from crazy_safegil.dataset.lock import LOCK_FILE, FolderLock
from crazy_safegil.errors import UserError
from crazy_safegil.files import atomic_write_bytes, check_output_place, is_dataset, open_nofollow, refuse_link

DATA_PATH = "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
EPISODES_PATH = "meta/episodes/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
TASKS_PATH = "meta/tasks.parquet"
SIDECAR_PATH = "meta/safegil.json"
LEGACY_TASKS_PATH = "meta/tasks.jsonl"
LAYOUT = 3                      # meta/safegil.json "layout"; 1 = the pre-v3.0-compliant recordings,
                                # 2 = observation.tof and bool flags (schema.OLD_TOF, schema.FLAGS)
CHUNKS_SIZE = 1000              # files per chunk folder (LeRobot's default)
EPISODES_PER_META_FILE = 1000   # rows per episode-table file: bounds the rewrite at each episode end
DEFAULT_TASK = "fly the course to the goal"
JOURNAL_FLUSH_EVERY = 100


class DatasetError(UserError):
    """A dataset folder that cannot be read or written as asked."""


def data_file(episode_index: int) -> tuple[int, int]:
    """(chunk, file) of an episode's frame file as this writer lays them out."""
    return divmod(episode_index, CHUNKS_SIZE)


def _meta_file(episode_index: int) -> tuple[int, int]:
    return divmod(episode_index // EPISODES_PER_META_FILE, CHUNKS_SIZE)


def _parquet_bytes(table: pa.Table) -> bytes:
    sink = pa.BufferOutputStream()
    pq.write_table(table, sink)
    return sink.getvalue().to_pybytes()


def _json_bytes(obj) -> bytes:
    return (json.dumps(obj, indent=2, allow_nan=False) + "\n").encode()


def _atomic_write_table(path: Path, table: pa.Table) -> None:
    atomic_write_bytes(path, _parquet_bytes(table))


def _atomic_write_json(path: Path, obj) -> None:
    atomic_write_bytes(path, _json_bytes(obj))


def _write_if_changed(path: Path, data: bytes) -> None:
    """Files that rarely change (tasks, sidecar): no rewrite, and no fsync, for the same bytes."""
    if not (path.is_file() and path.read_bytes() == data):
        atomic_write_bytes(path, data)


class DatasetWriter:
    """Appends episodes to a dataset folder. One writer per folder at a time.

    `append=False` (default) refuses a folder that already holds a dataset, so nothing is
    overwritten by accident; `append=True` adds episodes to it (after recovering any journal,
    and after migrating an older recording to the current layout). `provenance` (JSON-able)
    is kept in meta/safegil.json, e.g. the guidance model the flights were flown with.
    """

    def __init__(self, root: str | Path, append: bool = False, task: str = DEFAULT_TASK,
                 provenance: dict | None = None):
        # never `.`, home, a link, nor inside another dataset (crazy_safegil/files.py)
        self.root = check_output_place(root)
        if self.root.exists() and not self.root.is_dir():
            raise DatasetError(f"{self.root} is a file, not a dataset folder; choose another --out")
        if is_dataset(self.root) and not append:
            raise DatasetError(f"{self.root} already holds a dataset; pass --append to add to it, "
                               f"or choose another --out")
        if not is_dataset(self.root) and self.root.exists() \
                and any(p for p in self.root.iterdir() if p.name not in ("journal", LOCK_FILE)):
            raise DatasetError(f"{self.root} is not empty and holds no dataset; choose an empty or new folder")
        self._lock = FolderLock(self.root)        # held until close(): one writer per folder
        try:
            if is_dataset(self.root):
                _migrate_locked(self.root)
                _recover_locked(self.root)
                self._store = _Store.load(self.root)
                if self._store.episodes:
                    from crazy_safegil.dataset.check import extra_feature_names, validate

                    problems = validate(self.root)
                    if problems:
                        raise DatasetError(f"{self.root} fails its check ({problems[0]}); nothing was added. "
                                           f"See `safegil data check {self.root}`, or record into another --out")
                    extra = extra_feature_names(self.root)
                    if extra:        # new episodes would lack that column, and info.json would lose it
                        raise DatasetError(f"{self.root} holds an extra feature {extra[0]!r} that another tool "
                                           f"added; nothing was added: record into another --out")
            else:
                if (self.root / "journal").is_dir():
                    _recover_locked(self.root, provenance)
                self._store = _Store.load(self.root) if is_dataset(self.root) else _Store(self.root, [], [], {})
            self._store.provenance.update(provenance or {})
        except BaseException:
            self._lock.release()
            raise
        if task not in self._store.tasks:
            self._store.tasks.append(task)
        self.task = task
        self._frames: list[dict] = []
        self._journal = None
        self._episode_meta: dict | None = None

    # ------------------------------------------------------------------ episodes
    @property
    def num_episodes(self) -> int:
        return len(self._store.episodes)

    @property
    def num_frames(self) -> int:
        return sum(e["length"] for e in self._store.episodes)

    @property
    def seeds(self) -> set[int]:
        """The seeds of the episodes the dataset holds."""
        return {int(e["seed"]) for e in self._store.episodes if e.get("seed") is not None}

    def begin_episode(self, scene: str, pilot: str, seed: int, guided: bool, dmax: float) -> int:
        if self._episode_meta is not None:
            raise RuntimeError("an episode is already being recorded")
        index = self.num_episodes
        meta = {"episode_index": index, "scene": scene, "pilot": pilot, "seed": int(seed),
                "guided": bool(guided), "dmax": float(dmax), "task": self.task}
        if not is_dataset(self.root):
            self._store.write_meta()          # a dataset (of no episode) before anything is recorded
        jdir = refuse_link(self.root / "journal", "journal")
        jdir.mkdir(parents=True, exist_ok=True)
        self._journal = _open_journal(jdir / f"episode-{index:06d}.jsonl")
        self._episode_meta, self._frames = meta, []       # open only once its journal is
        self._journal.write(json.dumps({"meta": meta}) + "\n")
        self._journal.flush()
        return index

    def add_frame(self, **values) -> None:
        """One step. Keys are the feature names without the bookkeeping columns (timestamp,
        frame_index, episode_index, index, task_index): time.firmware, observation.state,
        observation.environment_state (the ToF row), action, guidance.*, command.*, loop.dt, flag.*
        (bool or 0/1). A missing float feature is recorded as NaN, a missing flag as 0."""
        if self._episode_meta is None:
            raise RuntimeError("begin_episode() first")
        frame = {k: _jsonable(v) for k, v in values.items()}
        self._frames.append(frame)
        self._journal.write(json.dumps(frame, allow_nan=True) + "\n")
        if len(self._frames) % JOURNAL_FLUSH_EVERY == 0:
            self._journal.flush()
            os.fsync(self._journal.fileno())

    def end_episode(self, outcome: str, status: str = "complete",
                    pause: Callable[[], None] | None = None, telemetry_missed: int | None = None,
                    telemetry_longest_gap_s: float | None = None) -> int | None:
        """Write the episode (atomically) and drop its journal; returns its index. An episode
        without a frame is discarded instead (LeRobot cannot load an empty episode): None.

        telemetry_missed / telemetry_longest_gap_s: steps without a fresh state sample and their
        longest run in s (dataset/gaps.py); None when the recorder did not count them.

        pause: called between the commit's pieces (a column, a statistic, a file; each at most
        about a millisecond holding the GIL), so a real-time thread in the same interpreter can
        keep the commit to the times it sleeps (teleop/offthread.py)."""
        meta, frames = self._episode_meta, self._frames
        if meta is None:
            raise RuntimeError("no episode is being recorded")
        if not frames:
            self.discard_episode()
            return None
        gaps = {"telemetry_missed": None if telemetry_missed is None else int(telemetry_missed),
                "telemetry_longest_gap_s": None if telemetry_longest_gap_s is None else float(telemetry_longest_gap_s)}
        self._store.commit({**meta, **gaps}, frames, outcome, status, pause or _no_pause)
        self._close_journal(unlink=True)
        return meta["episode_index"]

    def discard_episode(self) -> None:
        """Drop the open episode (e.g. one that recorded no frame) and its journal."""
        if self._episode_meta is not None:
            self._close_journal(unlink=True)

    def _close_journal(self, unlink: bool) -> None:
        try:
            self._journal.close()
        except OSError:
            if not unlink:                # a journal being dropped may fail its last flush (a full disk)
                raise
        if unlink:
            (self.root / "journal" / f"episode-{self._episode_meta['episode_index']:06d}.jsonl").unlink(missing_ok=True)
        self._episode_meta, self._frames, self._journal = None, [], None

    def abandon(self) -> None:
        """Let the folder go without writing anything (nothing was recorded): releases the lock."""
        self._lock.release()

    def close(self, outcome: str = "stopped") -> None:
        """Finish cleanly: an episode still open is kept (marked with `outcome`) if it has frames."""
        try:
            if self._episode_meta is not None:
                self.end_episode(outcome)
            if not is_dataset(self.root):
                self._store.write_meta()
        finally:
            self._lock.release()


def _open_journal(path: Path):
    """The journal file, opened for writing without following a link (a planted one is refused)."""
    return os.fdopen(open_nofollow(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, what="journal"), "w")


def _jsonable(v):
    # Tuples, not lists: a tuple of floats (and then the frame's dict) leaves the garbage collector's
    # care, so an episode of frames held until its commit does not make every collection longer (the
    # teleop loop shares the interpreter).
    if isinstance(v, np.ndarray):
        return tuple(v.reshape(-1).astype(np.float64).tolist())
    if isinstance(v, (list, tuple)):
        return tuple(float(x) for x in v)
    if isinstance(v, (np.bool_, bool)):
        return bool(v)
    if isinstance(v, (np.integer,)):
        return int(v)
    if isinstance(v, (np.floating,)):
        return float(v)
    return v


def _default(f: schema.Feature):
    if f.name in schema.FLAGS:
        return 0.0
    if f.dtype == "int64":
        return 0
    return [math.nan] * f.shape[0] if f.shape != (1,) else math.nan


COLUMN_SLICE = 256      # frames per numpy conversion of a recorded column


def _column(values: list):
    """np.array(values), converted COLUMN_SLICE values at a time and joined: numpy holds the GIL for
    a whole conversion, and for an episode's column of 9-value tuples that was 2-3 ms in which the
    teleop loop (committing episodes on its recorder thread) could not run. Each slice's dtype is
    found as the whole list's would be, and the join promotes them to it."""
    if len(values) <= COLUMN_SLICE:
        return np.array(values)
    return np.concatenate([np.array(values[i:i + COLUMN_SLICE]) for i in range(0, len(values), COLUMN_SLICE)])


def _no_pause() -> None:
    pass


def _frames_table(frames: list[dict], episode_index: int, start: int, task_index: int,
                  pause: Callable[[], None] = _no_pause) -> pa.Table:
    cols = {}
    n = len(frames)
    fixed = {"frame_index": np.arange(n), "episode_index": np.full(n, episode_index),
             "index": np.arange(start, start + n), "task_index": np.full(n, task_index),
             "timestamp": np.arange(n, dtype=np.float64) / schema.FPS}
    value = np.array([fr.get("guidance.value", math.nan) for fr in frames], dtype=np.float64)
    fixed["guidance.has_value"] = np.isfinite(value)
    fixed["guidance.value"] = np.where(fixed["guidance.has_value"], value, 0.0)
    for f in schema.FEATURES:
        pause()
        default = _default(f)
        a = fixed[f.name] if f.name in fixed else _column([fr.get(f.name, default) for fr in frames])
        a = a.astype({"float32": np.float32, "int64": np.int64}[f.dtype]).reshape(n, -1)
        flat = pa.array(a.reshape(-1))
        cols[f.name] = flat if f.shape == (1,) else pa.FixedSizeListArray.from_arrays(flat, f.shape[0])
    return pa.Table.from_pydict(cols, schema=schema.FRAME_SCHEMA)


def _upgrade_frame(frame: dict) -> dict:
    """A journal line of an older writer: its `timestamp` was the firmware clock (layout 1), its
    ToF row `observation.tof` (layouts 1 and 2)."""
    if "time.firmware" not in frame and "timestamp" in frame:
        frame = {**frame, "time.firmware": frame["timestamp"]}
    if schema.OLD_TOF in frame and schema.TOF not in frame:
        frame = {**frame, schema.TOF: frame[schema.OLD_TOF]}
    return frame


def _episode_stats(table: pa.Table, pause: Callable[[], None] = _no_pause) -> dict[str, dict[str, np.ndarray]]:
    out = {}
    for f in schema.FEATURES:
        pause()
        out[f.name] = stats.feature_stats(column(table, f.name))
    return out


def _stats_columns(ep_stats: dict[str, dict[str, np.ndarray]]) -> dict[str, list]:
    """The episode-table columns stats/<feature>/<stat>."""
    return {f"stats/{f}/{k}": v.tolist() for f, d in ep_stats.items() for k, v in d.items()}


def _meta_key(row: dict) -> tuple[int, int]:
    return row["meta/episodes/chunk_index"], row["meta/episodes/file_index"]


def _slim(row: dict) -> dict:
    """An episode-table row without its stats/* columns (kept in the arrow tables)."""
    return {k: v for k, v in row.items() if not k.startswith("stats/")}


class _Store:
    """What the metadata is written from: the episode table (with its statistics), the tasks,
    the provenance, and the dataset's running statistics (aggregated one episode at a time, as
    LeRobot does, so that an episode's end costs the same in the first and the 1000th)."""

    def __init__(self, root: Path, episodes: list[dict], tasks: list[str], provenance: dict):
        self.root, self.tasks, self.provenance = root, tasks, provenance
        self.totals = _aggregate_episodes(episodes)
        # The episode table as arrow tables, one per file (~3 KB an episode); the rows in Python only
        # without their statistics, which as Python floats took ~40 KB an episode: a long session
        # (or an append to a large dataset) grew by that, without end.
        self._tables: dict[tuple[int, int], pa.Table] = {
            key: self._file_table(key, episodes) for key in sorted({_meta_key(e) for e in episodes})}
        self.episodes = [_slim(e) for e in episodes]

    @classmethod
    def load(cls, root: Path) -> "_Store":
        return cls(root, read_episodes(root, with_stats=True), read_tasks(root), read_provenance(root))

    def commit(self, meta: dict, frames: list[dict], outcome: str, status: str,
               pause: Callable[[], None] = _no_pause) -> None:
        index = meta["episode_index"]
        task = meta.get("task", DEFAULT_TASK)
        n_tasks = len(self.tasks)
        if task not in self.tasks:
            self.tasks.append(task)
        start = self.episodes[-1]["dataset_to_index"] if self.episodes else 0
        table = _frames_table([_upgrade_frame(fr) for fr in frames], index, start, self.tasks.index(task), pause)
        chunk, file = data_file(index)
        data_path = self.root / DATA_PATH.format(chunk_index=chunk, file_index=file)
        mchunk, mfile = _meta_file(index)
        key = (mchunk, mfile)
        # what _undo puts back: the commit only appends to the rows and tasks, and replaces totals' values
        before = (len(self.episodes), n_tasks, dict(self.totals), self._tables.get(key))
        try:
            self._commit(meta, frames, outcome, status, pause, index, task, start, table, data_path, key)
        except (OSError, UserError):      # a full disk, a read-only folder, a planted link
            self._undo(*before, key, data_path)
            raise

    def _undo(self, n_episodes: int, n_tasks: int, totals: dict, table: pa.Table | None, key,
              data_path: Path) -> None:
        """Put the dataset back as it was before a failed commit (a full disk, a read-only folder):
        first the episode table without the new row, then the new data file removed (which frees
        the space the rest needs), then the rest of the metadata. If a step fails, what is on disk
        still reads: a table row never points at a removed file; the journal (kept) is recovered
        once (_recover_locked knows an episode already in the table)."""
        del self.episodes[n_episodes:], self.tasks[n_tasks:]
        self.totals = totals
        table = table if table is not None else self._file_table(key, [])
        self._tables.pop(key, None)
        table_path = self.root / EPISODES_PATH.format(chunk_index=key[0], file_index=key[1])
        try:
            if len(table):
                self._tables[key] = table
                _atomic_write_table(table_path, table)
            else:                                      # the episode began a new file of the table
                table_path.unlink(missing_ok=True)
            data_path.unlink(missing_ok=True)
            self.write_meta(only_file=key)
        except (OSError, UserError):
            pass

    def _commit(self, meta, frames, outcome, status, pause, index, task, start, table, data_path, key) -> None:
        chunk, file = data_file(index)
        mchunk, mfile = key
        pause()
        _atomic_write_table(data_path, table)
        ep_stats = _episode_stats(table, pause)
        row = {"episode_index": index, "tasks": [task], "length": len(table), "data/chunk_index": chunk,
               "data/file_index": file, "dataset_from_index": start, "dataset_to_index": start + len(table),
               "meta/episodes/chunk_index": mchunk, "meta/episodes/file_index": mfile, **_stats_columns(ep_stats),
               "status": status, "outcome": outcome, "scene": meta["scene"], "pilot": meta["pilot"],
               "seed": meta["seed"], "guided": meta["guided"], "dmax": meta["dmax"],
               "telemetry_missed": meta.get("telemetry_missed"),
               "telemetry_longest_gap_s": meta.get("telemetry_longest_gap_s")}
        self.episodes.append(row)
        for name, d in ep_stats.items():
            pause()
            self.totals[name] = stats.aggregate([self.totals[name], d]) if name in self.totals else d
        # The episode table's file of this episode, kept as an arrow table and grown by one row.
        pause()
        before = self._tables[key] if key in self._tables else self._file_table(key, [])
        self._tables[key] = pa.concat_tables([before, pa.Table.from_pylist([row], schema=schema.EPISODE_SCHEMA)]
                                             ).combine_chunks()
        self.episodes[-1] = _slim(row)
        self.write_meta(only_file=key, pause=pause)

    @staticmethod
    def _file_table(key: tuple[int, int], episodes: list[dict]) -> pa.Table:
        """The table file `key` of full rows (with their statistics)."""
        rows = [e for e in episodes if _meta_key(e) == key]
        return pa.Table.from_pylist(rows, schema=schema.EPISODE_SCHEMA)

    def write_meta(self, only_file: tuple[int, int] | None = None, pause: Callable[[], None] = _no_pause) -> None:
        """Rewrite the metadata, info.json last; of the episode table only the file `only_file`
        (None: every file); pause() between the files."""
        if only_file is not None:
            tables = {only_file: self._tables[only_file]} if only_file in self._tables else {}
        else:
            tables = dict(sorted(self._tables.items()))
        for key, table in tables.items():
            pause()
            _atomic_write_table(self.root / EPISODES_PATH.format(chunk_index=key[0], file_index=key[1]), table)
        pause()
        _write_if_changed(self.root / TASKS_PATH, _parquet_bytes(_tasks_table(self.tasks)))
        pause()
        _atomic_write_json(self.root / "meta" / "stats.json", _stats_json(self.totals))
        pause()
        _write_if_changed(self.root / SIDECAR_PATH, _json_bytes({"layout": LAYOUT,
                                                                 "writer": f"crazy_safegil {__version__}",
                                                                 **self.provenance}))
        n = len(self.episodes)
        _atomic_write_json(self.root / "meta" / "info.json", {
            "codebase_version": schema.CODEBASE_VERSION, "fps": schema.FPS, "features": schema.features_json(),
            "total_episodes": n, "total_frames": self.episodes[-1]["dataset_to_index"] if self.episodes else 0,
            "total_tasks": len(self.tasks), "chunks_size": CHUNKS_SIZE, "data_files_size_in_mb": 100,
            "video_files_size_in_mb": 200, "data_path": DATA_PATH, "video_path": None,
            "robot_type": schema.ROBOT_TYPE, "splits": {"train": f"0:{n}"} if n else {},
        })


def _tasks_table(tasks: list[str]) -> pa.Table:
    """meta/tasks.parquet as LeRobot writes it with pandas: the task string is the index."""
    pandas_meta = {
        "index_columns": ["task"], "column_indexes": [{"name": None, "field_name": None,
                                                        "pandas_type": "unicode", "numpy_type": "object",
                                                        "metadata": {"encoding": "UTF-8"}}],
        "columns": [{"name": "task_index", "field_name": "task_index", "pandas_type": "int64",
                     "numpy_type": "int64", "metadata": None},
                    {"name": "task", "field_name": "task", "pandas_type": "unicode", "numpy_type": "object",
                     "metadata": None}],
        "creator": {"library": "pyarrow", "version": pa.__version__}, "pandas_version": "2.2.3",
    }
    t = pa.table({"task_index": pa.array(range(len(tasks)), pa.int64()), "task": pa.array(tasks, pa.string())})
    return t.replace_schema_metadata({b"pandas": json.dumps(pandas_meta).encode()})


def _aggregate_episodes(episodes: list[dict]) -> dict[str, dict[str, np.ndarray]]:
    out = {}
    for f in schema.FEATURES:
        per = [{s: np.asarray(e[f"stats/{f.name}/{s}"]) for s in schema.STAT_KEYS} for e in episodes]
        if per:
            out[f.name] = stats.aggregate(per)
    return out


def _stats_json(totals: dict[str, dict[str, np.ndarray]]) -> dict:
    """meta/stats.json; a feature with no finite value anywhere is left out."""
    return {f: {k: v.tolist() for k, v in d.items()} for f, d in totals.items() if d["count"][0] > 0}


def dataset_stats(episodes: list[dict]) -> dict:
    """meta/stats.json from the per-episode statistics (LeRobot's aggregation)."""
    return _stats_json(_aggregate_episodes(episodes))


# ---------------------------------------------------------------------- recovery and migration
def recover(root: str | Path, provenance: dict | None = None) -> list[int]:
    """Turn journals of episodes that never finished into episodes marked interrupted (refused,
    one line, while another process records into the folder: its journal is live)."""
    root = Path(root)
    if not (root / "journal").is_dir():
        return []
    with FolderLock(root):
        return _recover_locked(root, provenance)


JOURNAL_FIX = "the journal is damaged: move it out of the dataset's journal/ folder to go on without that episode"
# What a journal's meta line must hold (begin_episode writes it); "task" is optional.
JOURNAL_META = {"episode_index": int, "scene": str, "pilot": str, "seed": int, "guided": bool, "dmax": (int, float)}
_RECORDED = {f.name: f for f in schema.FEATURES}


def _read_journal(path: Path) -> tuple[dict | None, list[dict]]:
    """The meta and frames of an episode's journal, each line checked against what the writer
    writes (a line of the wrong type or shape is refused in one line: it must not become part of
    an episode). Only a last line that is not JSON is dropped: the process died writing it."""
    try:
        lines = path.read_bytes().decode("utf-8").splitlines()
    except UnicodeDecodeError:
        raise DatasetError(f"{path} is not a text file; {JOURNAL_FIX}") from None
    meta, frames = None, []
    for n, line in enumerate(lines, 1):
        where = f"{path} line {n}"
        try:
            obj = validate.parse_json(line, where, kind=None)
        except UserError as exc:
            if n == len(lines):
                break                                  # a torn last line: keep what came before
            raise DatasetError(f"{exc}; {JOURNAL_FIX}") from None
        if not isinstance(obj, dict):
            raise DatasetError(f"{where}: a frame must be a JSON object, got {line[:40]!r}; {JOURNAL_FIX}")
        if "meta" in obj:
            meta = _journal_meta(obj["meta"], where)
        else:
            frames.append(_journal_frame(obj, where))
    return meta, frames


def _journal_meta(meta, where: str) -> dict:
    if not isinstance(meta, dict):
        raise DatasetError(f"{where}: 'meta' must be an object; {JOURNAL_FIX}")
    for key, kind in JOURNAL_META.items():
        v = meta.get(key)
        if not isinstance(v, kind) or (kind is int and isinstance(v, bool)):
            raise DatasetError(f"{where}: meta {key!r} is {'missing' if v is None else f'{v!r}'}, "
                               f"not a {getattr(kind, '__name__', 'number')}; {JOURNAL_FIX}")
    if not isinstance(meta.get("task", ""), str):
        raise DatasetError(f"{where}: meta 'task' must be a string; {JOURNAL_FIX}")
    return meta


def _journal_frame(frame: dict, where: str) -> dict:
    for key, v in frame.items():
        f = _RECORDED.get({"timestamp": "time.firmware", schema.OLD_TOF: schema.TOF}.get(key, key))
        if f is None:
            continue                                   # not a column: never read
        values = v if isinstance(v, list) else [v]
        ok = len(values) == f.shape[0] and (isinstance(v, list) or f.shape == (1,))
        ok = ok and all(isinstance(x, (int, float)) and (f.name in schema.FLAGS or not isinstance(x, bool))
                        for x in values)
        if not ok:
            shape = "a number" if f.shape == (1,) else f"a list of {f.shape[0]} numbers"
            raise DatasetError(f"{where}: {key!r} must be {shape}, got {json.dumps(v)[:40]}; {JOURNAL_FIX}")
    return frame


def _recover_locked(root: Path, provenance: dict | None = None) -> list[int]:
    jdir = root / "journal"
    if not jdir.is_dir():
        return []
    if is_dataset(root):
        _migrate_locked(root)
        store = _Store.load(root)
    else:
        store = _Store(root, [], [], dict(provenance or {}))
    recovered, stale = [], False
    for path in sorted(jdir.glob("episode-*.jsonl")):
        meta, frames = _read_journal(path)
        if meta is not None and frames and _committed(store.episodes, meta):
            stale = True                  # its commit reached the episode table, then failed (and its undo)
        elif meta is not None and frames:
            meta["episode_index"] = len(store.episodes)
            store.commit(meta, frames, "interrupted", "interrupted")
            recovered.append(meta["episode_index"])
        path.unlink()
    if stale and not recovered:
        store.write_meta()                # the rest of that commit: stats and info.json
    return recovered


def _committed(episodes: list[dict], meta: dict) -> bool:
    """Whether the journal's episode is in the table already: a writer numbers its journal by the
    table's length, so an index below it with the same scene, pilot and seed is that episode."""
    i = meta.get("episode_index")
    return isinstance(i, int) and 0 <= i < len(episodes) and all(
        episodes[i].get(k) == meta.get(k) for k in ("scene", "pilot", "seed"))


def layout(root: str | Path) -> int:
    """LAYOUT (3): written by this code; 1 and 2: an older crazy_safegil recording (`migrate`
    upgrades it; 2 also when LeRobot edited or merged it); 0: a LeRobot v3.0 dataset without our
    sidecar (e.g. one LeRobot edited or merged)."""
    root = Path(root)
    info = read_info(root)
    # info.json is written last, by the old writer with its "writer" key, by `migrate` without.
    if str(info.get("writer", "")).startswith("crazy_safegil"):
        return 1
    feats = info.get("features") if isinstance(info.get("features"), dict) else {}
    if schema.OLD_TOF in feats or any(isinstance(feats.get(n), dict) and feats[n].get("dtype") == "bool"
                                      for n in schema.FLAGS):
        return 2
    return LAYOUT if (root / SIDECAR_PATH).is_file() else 0


def migrate(root: str | Path) -> bool:
    """Upgrade an older crazy_safegil recording in place to the current layout; False if there
    was nothing to do. Each file is replaced atomically (never half-written) and info.json, what
    says which layout the folder is in, goes last, so an interrupted migration leaves a dataset
    that this code reads and that migrates again. Refused while another process writes the folder."""
    root = Path(root)
    if layout(root) not in (1, 2):
        return False
    with FolderLock(root):
        return _migrate_locked(root)


def _migrate_locked(root: Path) -> bool:
    found = layout(root)
    if found == 2:
        _migrate_2_locked(root)
        return True
    if found != 1:
        return False
    info = read_info(root)
    old = read_episodes(root)
    tasks = [json.loads(line)["task"] for line in (root / LEGACY_TASKS_PATH).read_text().splitlines()
             if line.strip()] if (root / LEGACY_TASKS_PATH).is_file() else [DEFAULT_TASK]
    episodes, stale, start = [], [], 0
    for e in old:
        src = root / DATA_PATH.format(chunk_index=e["data/chunk_index"], file_index=e["data/file_index"])
        table = read_frames(root, [e])
        i = len(episodes)
        table = table.set_column(table.schema.get_field_index("episode_index"), "episode_index",
                                 pa.array(np.full(len(table), i), pa.int64()))
        table = table.set_column(table.schema.get_field_index("index"), "index",
                                 pa.array(np.arange(start, start + len(table)), pa.int64()))
        chunk, file = data_file(i)
        dst = root / DATA_PATH.format(chunk_index=chunk, file_index=file)
        _atomic_write_table(dst, table)
        if src != dst:
            stale.append(src)
        mchunk, mfile = _meta_file(i)
        episodes.append({**{k: e.get(k) for k in [f.name for f in schema.OUR_EPISODE_FIELDS]},
                         "episode_index": i, "tasks": e.get("tasks") or [tasks[0]], "length": len(table),
                         "data/chunk_index": chunk, "data/file_index": file, "dataset_from_index": start,
                         "dataset_to_index": start + len(table), "meta/episodes/chunk_index": mchunk,
                         "meta/episodes/file_index": mfile, **_stats_columns(_episode_stats(table))})
        start += len(table)
    _Store(root, episodes, tasks, {k: info[k] for k in ("guidance",) if k in info}).write_meta()
    for path in stale + [root / LEGACY_TASKS_PATH]:
        path.unlink(missing_ok=True)
    return True


def _migrate_2_locked(root: Path) -> None:
    """Layout 2 -> 3: observation.tof becomes observation.environment_state (its column, its
    stats/* columns, its stats.json and info.json entries) and the bool flags float32 0/1. Every
    other column and feature (one another tool added) is kept as it is. A file already converted
    (a migration interrupted before info.json) is left alone."""
    for path in sorted((root / "data").glob("chunk-*/file-*.parquet")):
        t = _read_parquet(path)
        new = _frames_to_layout_3(t)
        if new is not t:
            _atomic_write_table(path, new)
    old_stats, new_stats = f"stats/{schema.OLD_TOF}/", f"stats/{schema.TOF}/"
    for path in episode_files(root):
        t = _read_parquet(path)
        names = [new_stats + n[len(old_stats):] if n.startswith(old_stats) else n for n in t.column_names]
        if names != t.column_names:
            _atomic_write_table(path, t.rename_columns(names))
    stats_path = root / "meta" / "stats.json"
    if stats_path.is_file():
        totals = _load_meta_json(stats_path)
        if schema.OLD_TOF in totals:
            _atomic_write_json(stats_path, {schema.TOF if k == schema.OLD_TOF else k: v for k, v in totals.items()})
    side = root / SIDECAR_PATH
    if side.is_file():
        _atomic_write_json(side, {**_load_meta_json(side), "layout": LAYOUT})
    info = read_info(root)
    ours = schema.features_json()
    feats = {}
    for name, entry in info["features"].items():
        name = schema.TOF if name == schema.OLD_TOF else name
        feats[name] = ours[name] if name == schema.TOF or name in schema.FLAGS else entry
    _atomic_write_json(root / "meta" / "info.json", {**info, "features": feats})


def _frames_to_layout_3(t: pa.Table) -> pa.Table:
    """A data file's table with the ToF row renamed and the flags float32 (`t` itself if it has
    neither to change). The Hugging Face schema metadata of a file LeRobot wrote names the old
    columns: it is dropped (LeRobot takes the features from info.json)."""
    out = _renamed_tof(t)
    for name in schema.FLAGS:
        if name in out.column_names and pa.types.is_boolean(out.schema.field(name).type):
            out = out.set_column(out.schema.get_field_index(name), name, out.column(name).cast(pa.float32()))
    if out is t:
        return t
    meta = {k: v for k, v in (out.schema.metadata or {}).items() if k != b"huggingface"}
    return out.replace_schema_metadata(meta or None)


def _renamed_tof(t: pa.Table) -> pa.Table:
    """`t` with a layout-2 ToF row column (schema.OLD_TOF) named schema.TOF; `t` itself otherwise."""
    if schema.OLD_TOF in t.column_names and schema.TOF not in t.column_names:
        return t.rename_columns([schema.TOF if n == schema.OLD_TOF else n for n in t.column_names])
    return t


def _load_meta_json(path: Path):
    try:
        return validate.load_json(path)
    except UserError as exc:
        raise DatasetError(f"{exc}; the dataset is damaged") from None


# ---------------------------------------------------------------------- reading
def read_info(root: str | Path) -> dict:
    root = Path(root)
    path = root / "meta" / "info.json"
    if not path.is_file():
        raise DatasetError(f"{root} is not a dataset (no meta/info.json); record one with `safegil fly --out`")
    try:
        return validate.load_json(path)
    except UserError as exc:
        raise DatasetError(f"{exc}; the dataset is damaged") from None


def read_provenance(root: str | Path) -> dict:
    """What meta/safegil.json (or an older info.json) says about how the flights were flown."""
    root = Path(root)
    side = root / SIDECAR_PATH
    if side.is_file():
        try:
            side_meta = validate.load_json(side)
        except UserError as exc:
            raise DatasetError(f"{exc}; the dataset is damaged") from None
        return {k: v for k, v in side_meta.items() if k not in ("layout", "writer")}
    info = read_info(root)
    return {k: info[k] for k in ("guidance",) if k in info}


def read_tasks(root: str | Path) -> list[str]:
    """Task strings in task_index order."""
    root = Path(root)
    if (root / TASKS_PATH).is_file():
        t = _read_parquet(root / TASKS_PATH)
        order = np.argsort(t.column("task_index").to_numpy())
        return [t.column("task").to_pylist()[i] for i in order]
    if (root / LEGACY_TASKS_PATH).is_file():
        return [json.loads(line)["task"] for line in (root / LEGACY_TASKS_PATH).read_text().splitlines() if line]
    raise DatasetError(f"{root}: missing {TASKS_PATH}; the dataset is incomplete")


def _read_parquet(path: Path) -> pa.Table:
    try:
        return pq.read_table(path)
    except Exception as exc:  # noqa: BLE001 - any parquet failure is a corrupt file here
        raise DatasetError(f"{path} is not a readable parquet file ({exc})") from None


def episode_files(root: str | Path) -> list[Path]:
    return sorted((Path(root) / "meta" / "episodes").glob("chunk-*/file-*.parquet"))


# What reading frames needs of each episode row.
EPISODE_KEYS = ("episode_index", "length", "data/chunk_index", "data/file_index", "dataset_from_index",
                "dataset_to_index")


def read_episodes(root: str | Path, with_stats: bool = False) -> list[dict]:
    """The episode table in episode order. Our own columns that a LeRobot edit dropped read
    as None; the stats/* columns only with `with_stats`."""
    files = episode_files(root)
    if not files and read_info(root).get("total_episodes") == 0:
        return []                                   # a dataset closed before its first episode
    if not files:
        raise DatasetError(f"{root}: missing meta/episodes/chunk-000/file-000.parquet; the dataset is incomplete")
    rows = []
    for path in files:
        t = _read_parquet(path)
        missing = [n for n in EPISODE_KEYS if n not in t.column_names]
        if missing:
            raise DatasetError(f"{path} lacks the episode column(s) {', '.join(missing)}; the dataset is damaged")
        if not with_stats:
            t = t.select([n for n in t.column_names if not n.startswith("stats/")])
        rows += t.to_pylist()
    for r in rows:
        for f in schema.OUR_EPISODE_FIELDS:
            r.setdefault(f.name, None)
    return sorted(rows, key=lambda r: r["episode_index"])


def read_frames(root: str | Path, episodes: list[dict] | None = None) -> pa.Table:
    """All frames of the dataset (or of `episodes`), in episode order, as one table. Reads files
    with one episode (ours) or several (LeRobot's merge), and older files (see `upgrade_frames`)."""
    root = Path(root)
    episodes = read_episodes(root) if episodes is None else episodes
    wanted: dict[Path, set[int]] = {}
    for e in episodes:
        if e["length"]:
            path = root / DATA_PATH.format(chunk_index=e["data/chunk_index"], file_index=e["data/file_index"])
            wanted.setdefault(path, set()).add(e["episode_index"])
    parts: dict[int, pa.Table] = {}
    for path, indices in wanted.items():
        if not path.is_file():
            first = min(indices)
            raise DatasetError(f"{root}: episode {first} has no data file {path.relative_to(root)}")
        t = _read_parquet(path)
        missing = [n for n in schema.FRAME_SCHEMA.names if n not in t.column_names
                   and n not in ("time.firmware", "guidance.has_value")
                   and not (n == schema.TOF and schema.OLD_TOF in t.column_names)]
        if missing:
            raise DatasetError(f"{path} lacks the column {missing[0]!r}: not a crazy_safegil flight recording")
        t = upgrade_frames(t)
        ep = t.column("episode_index").to_numpy()
        for i in indices:
            parts[i] = t.filter(pa.array(ep == i)) if len(indices) > 1 or (ep != i).any() else t
    tables = [parts[e["episode_index"]] for e in episodes if e["episode_index"] in parts]
    if not tables:
        return schema.FRAME_SCHEMA.empty_table()
    return pa.concat_tables(tables)


def upgrade_frames(t: pa.Table) -> pa.Table:
    """A frame table in the current schema. Files of older recordings kept the firmware clock in
    `timestamp` (it moves to `time.firmware`; `timestamp` becomes frame_index / fps), NaN for
    an unknown guidance value (it becomes 0 with guidance.has_value 0), the ToF row as
    observation.tof and bool flags (layout 2: renamed and cast to float32 0/1)."""
    t = _renamed_tof(t)
    if "time.firmware" not in t.column_names:
        t = t.append_column("time.firmware", t.column("timestamp").cast(pa.float32()))
        nominal = t.column("frame_index").to_numpy().astype(np.float64) / schema.FPS
        t = t.set_column(t.schema.get_field_index("timestamp"), "timestamp", pa.array(nominal, pa.float32()))
    if "guidance.has_value" not in t.column_names:
        value = t.column("guidance.value").to_numpy(zero_copy_only=False).astype(np.float64)
        known = np.isfinite(value)
        t = t.set_column(t.schema.get_field_index("guidance.value"), "guidance.value",
                         pa.array(np.where(known, value, 0.0), pa.float32()))
        t = t.append_column("guidance.has_value", pa.array(known))
    try:
        return t.select(schema.FRAME_SCHEMA.names).cast(schema.FRAME_SCHEMA)
    except (pa.ArrowInvalid, pa.ArrowTypeError, pa.ArrowNotImplementedError) as exc:
        raise DatasetError(f"a data file has columns of the wrong type for the flight schema "
                           f"({str(exc).splitlines()[0]})") from None


def column(table: pa.Table, name: str) -> np.ndarray:
    """A column as a numpy array: [N] for scalars, [N, k] for fixed-size lists."""
    col = table.column(name).combine_chunks()
    if pa.types.is_fixed_size_list(col.type):
        k = col.type.list_size
        return col.flatten().to_numpy(zero_copy_only=False).reshape(-1, k)
    return col.to_numpy(zero_copy_only=False)


def known_value(table: pa.Table) -> np.ndarray:
    """guidance.value [N] with NaN where it is unknown (guidance.has_value 0), for numpy use."""
    return np.where(column(table, "guidance.has_value") != 0, column(table, "guidance.value"), np.nan)
