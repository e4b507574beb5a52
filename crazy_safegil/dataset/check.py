"""Summarise and validate a recorded dataset (`safegil data info` / `safegil data check`).

`validate` checks what LeRobot 0.7 relies on when it loads, edits or merges a v3.0 dataset
(info.json keys, meta/tasks.parquet, the episode table's file pointers and per-episode
statistics, stats.json with quantiles, contiguous indices, timestamp = frame_index / fps, no
data file that no episode owns), then the flight invariants of this project. A feature that
another tool added (LeRobot's add_features, say) is reported by `extra_features`, not checked
and not a problem.
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from crazy_safegil.course.body import MAX_TILT_DEG
from crazy_safegil.dataset import gaps, schema, store
from crazy_safegil.errors import UserError
from crazy_safegil.validate import load_json

MAX_ANGLE_DEG = MAX_TILT_DEG  # no recorded roll/pitch command lies beyond the firmware's tilt limit

# meta/info.json as LeRobot's DatasetInfo declares it; any other key is ignored with a warning.
INFO_KEYS = {"codebase_version": str, "fps": int, "features": dict, "total_episodes": int, "total_frames": int,
             "total_tasks": int, "chunks_size": int, "data_files_size_in_mb": int, "video_files_size_in_mb": int,
             "data_path": str, "video_path": (str, type(None)), "robot_type": (str, type(None)), "splits": dict}
INFO_OPTIONAL = {"storage_format", "tools"}
TIMESTAMP_TOLERANCE_S = 1e-4       # LeRobotDataset's default tolerance_s
LATE_FRAME_S = 1.5 / schema.FPS    # a firmware-clock gap this long means a telemetry sample was missed


def summary(root: str | Path) -> dict:
    info = store.read_info(root)
    eps = store.read_episodes(root)
    table = store.read_frames(root, eps)
    guided = np.repeat([bool(e["guided"]) for e in eps], [e["length"] for e in eps]) if eps else np.zeros(0, bool)
    value = store.known_value(table) if len(table) else np.zeros(0)
    fw, ts, ep = (store.column(table, n) for n in ("time.firmware", "timestamp", "episode_index"))
    same_ep = ep[1:] == ep[:-1]
    out = {
        "episodes": len(eps), "frames": int(info["total_frames"]), "fps": info["fps"],
        "duration_s": int(info["total_frames"]) / info["fps"],
        "outcomes": {}, "scenes": sorted({e["scene"] or "?" for e in eps}),
        "pilots": sorted({e["pilot"] or "?" for e in eps}),
        "guided_episodes": sum(bool(e["guided"]) for e in eps),
        "interrupted_episodes": sum(e["status"] == "interrupted" for e in eps),
        "late_frames": int((np.diff(fw)[same_ep] > LATE_FRAME_S).sum()) if len(fw) else 0,
        "max_clock_drift_ms": float(np.nanmax(np.abs(fw - ts)) * 1000) if len(fw) else 0.0,
        "layout": store.layout(root),
        "extra_features": extra_feature_names(root),
    }
    for e in eps:
        out["outcomes"][e["outcome"] or "?"] = out["outcomes"].get(e["outcome"] or "?", 0) + 1
    for name, mask in (("guided", guided), ("unguided", ~guided)):
        v = value[mask] if len(value) else value
        v = v[np.isfinite(v)]
        out[f"mean_value_{name}_m"] = float(v.mean()) if len(v) else None
    return out


def validate(root: str | Path) -> list[str]:
    """Every problem found, as one line each; empty when the dataset is sound."""
    root = Path(root)
    try:
        info = store.read_info(root)
        eps = store.read_episodes(root, with_stats=True)
        tasks = store.read_tasks(root)
    except store.DatasetError as exc:
        return [str(exc)]
    found = store.layout(root)
    if found in (1, 2):
        why = ("that LeRobot cannot load" if found == 1 else
               f"(the ToF row as {schema.OLD_TOF}, which LeRobot's policies do not take as an input)")
        return [f"{root} is an older crazy_safegil recording {why}; "
                f"`safegil data migrate {root}` upgrades it in place"]
    problems = _check_info(info, eps)
    problems += _check_tasks(root, tasks, info)
    problems += _check_episode_table(root, eps, info)
    problems += _check_stats(root, eps)
    owned = set()
    start = 0
    d_scale = store.read_provenance(root).get("guidance", {}).get("d_scale_deg")
    for i, e in enumerate(eps):
        where = f"episode {e['episode_index']}"
        if e["episode_index"] != i:
            problems.append(f"{where}: out of order (position {i})")
        if e["dataset_from_index"] != start or e["dataset_to_index"] != start + e["length"]:
            problems.append(f"{where}: dataset index range does not follow the previous episode")
        start += e["length"]
        if not e["length"]:
            problems.append(f"{where}: no frames (LeRobot cannot load an empty episode)")
            continue
        owned.add(root / store.DATA_PATH.format(chunk_index=e["data/chunk_index"], file_index=e["data/file_index"]))
        try:
            t = store.read_frames(root, [e])
        except store.DatasetError as exc:
            problems.append(str(exc))
            continue
        if len(t) != e["length"]:
            problems.append(f"{where}: {len(t)} frames on disk, {e['length']} in the episode table")
            continue
        problems += [f"{where}: {p}" for p in _check_frames(t, e, len(tasks), d_scale)]
    for path in sorted((root / "data").glob("*/*.parquet")):
        if path not in owned:
            problems.append(f"{path.relative_to(root)} belongs to no episode (LeRobot would load its rows)")
    if (root / "journal").is_dir() and any((root / "journal").glob("episode-*.jsonl")):
        problems.append("an interrupted episode awaits recovery in journal/ (the next writer, or "
                        "`safegil data check --recover`, turns it into an episode marked interrupted)")
    return problems


def extra_features(root: str | Path) -> list[str]:
    """One line per feature of meta/info.json that is not a flight recording column: one another
    tool added (LeRobot's add_features). Not a problem: LeRobot loads, edits and trains on it."""
    return [f"extra feature {name!r} (added by another tool), not checked" for name in extra_feature_names(root)]


def extra_feature_names(root: str | Path) -> list[str]:
    """The names of extra_features, sorted."""
    try:
        feats = store.read_info(root).get("features")
        if store.layout(root) in (1, 2):
            return []                   # its old columns are not extra: validate says to migrate it
    except store.DatasetError:
        return []                       # validate reports it
    feats = feats if isinstance(feats, dict) else {}
    return sorted(set(feats) - set(schema.FEATURE_BY_NAME))


def gap_report(root: str | Path) -> list[str]:
    """One line per episode whose telemetry gaps exceed dataset/gaps.py's thresholds: a note, not a
    problem (the dataset is sound; `safegil train --skip-gappy` leaves such episodes out)."""
    try:
        eps = store.read_episodes(root)
    except store.DatasetError:
        return []                       # validate reports it
    return [f"episode {e['episode_index']}: {why}" for e in eps if (why := gaps.episode_gap_problem(e))]


def _check_info(info: dict, eps: list[dict]) -> list[str]:
    out = []
    for key, kind in INFO_KEYS.items():
        if key not in info:
            out.append(f"meta/info.json: {key!r} missing")
        elif not isinstance(info[key], kind):
            out.append(f"meta/info.json: {key!r} is {info[key]!r}")
    unknown = sorted(set(info) - set(INFO_KEYS) - INFO_OPTIONAL)
    if unknown:
        out.append(f"meta/info.json: unknown keys {unknown} (LeRobot warns about them on every load)")
    if info.get("codebase_version") != schema.CODEBASE_VERSION:
        out.append(f"meta/info.json: codebase_version {info.get('codebase_version')!r}, "
                   f"expected {schema.CODEBASE_VERSION}")
    if info.get("fps") != schema.FPS:
        out.append(f"meta/info.json: fps {info.get('fps')!r}, expected {schema.FPS} (the app's 100 Hz loop)")
    if info.get("data_path") != store.DATA_PATH:
        out.append(f"meta/info.json: data_path {info.get('data_path')!r}, expected {store.DATA_PATH!r}")
    feats = info.get("features", {}) if isinstance(info.get("features"), dict) else {}
    expected = schema.features_json()
    for name, want in expected.items():
        have = feats.get(name)
        if have is None:
            out.append(f"meta/info.json: feature {name!r} missing")
        elif (have.get("dtype"), list(have.get("shape", []))) != (want["dtype"], want["shape"]):
            out.append(f"meta/info.json: feature {name!r} is {have.get('dtype')} {have.get('shape')}, "
                       f"expected {want['dtype']} {want['shape']}")
    if info.get("total_episodes") != len(eps):
        out.append(f"meta/info.json says {info.get('total_episodes')} episodes, the episode table has {len(eps)}")
    if info.get("total_frames") != sum(e["length"] for e in eps):
        out.append("meta/info.json total_frames does not match the episode lengths")
    if eps and info.get("splits") != {"train": f"0:{len(eps)}"}:
        out.append(f"meta/info.json: splits {info.get('splits')!r}, expected {{'train': '0:{len(eps)}'}}")
    return out


def _check_tasks(root: Path, tasks: list[str], info: dict) -> list[str]:
    path = root / store.TASKS_PATH
    if not path.is_file():
        return [f"{store.TASKS_PATH} missing (LeRobot v3.0 keeps the tasks there)"]
    out = []
    meta = pq.read_schema(path).metadata or {}
    index = json.loads(meta.get(b"pandas", b"{}")).get("index_columns")
    if index != ["task"]:
        out.append(f"{store.TASKS_PATH}: the task string is not the table's index (LeRobot looks tasks up by it)")
    t = pq.read_table(path)
    if not pa.types.is_int64(t.schema.field("task_index").type) or \
            sorted(t.column("task_index").to_pylist()) != list(range(len(t))):
        out.append(f"{store.TASKS_PATH}: task_index is not an int64 0..{len(t) - 1}")
    if len(set(tasks)) != len(tasks):
        out.append(f"{store.TASKS_PATH}: a task string appears twice")
    if info.get("total_tasks") != len(tasks):
        out.append(f"meta/info.json says {info.get('total_tasks')} tasks, {store.TASKS_PATH} has {len(tasks)}")
    return out


def _check_episode_table(root: Path, eps: list[dict], info: dict) -> list[str]:
    out = []
    required = [f.name for f in schema.EPISODE_FIELDS] + [f.name for f in schema.STATS_FIELDS]
    chunks = info.get("chunks_size") or store.CHUNKS_SIZE
    for path in store.episode_files(root):
        names = set(pq.read_schema(path).names)
        missing = [n for n in required if n not in names]
        if missing:
            out.append(f"{path.relative_to(root)}: column {missing[0]!r} missing"
                       + (f" and {len(missing) - 1} more" if len(missing) > 1 else ""))
            return out
        for r in pq.read_table(path, columns=["episode_index", "meta/episodes/chunk_index",
                                              "meta/episodes/file_index"]).to_pylist():
            at = store.EPISODES_PATH.format(chunk_index=r["meta/episodes/chunk_index"],
                                            file_index=r["meta/episodes/file_index"])
            if root / at != path:
                out.append(f"episode {r['episode_index']}: meta/episodes/* point at {at}, "
                           f"the row is in {path.relative_to(root)}")
    for e in eps:
        if not (0 <= e["data/file_index"] < chunks and e["data/chunk_index"] >= 0):
            out.append(f"episode {e['episode_index']}: data file index {e['data/file_index']} "
                       f"outside 0..{chunks - 1} (chunks_size)")
        if e["tasks"] is None or not e["tasks"]:
            out.append(f"episode {e['episode_index']}: no task")
        for f in schema.FEATURES:
            k = f.shape[0]
            for s in schema.STAT_KEYS:
                v = e.get(f"stats/{f.name}/{s}")
                if v is None or len(v) != (1 if s == "count" else k):
                    out.append(f"episode {e['episode_index']}: stats/{f.name}/{s} is not a list of "
                               f"{1 if s == 'count' else k}")
                    break
    return out


def _check_stats(root: Path, eps: list[dict]) -> list[str]:
    try:
        have = load_json(root / "meta" / "stats.json", "meta/stats.json")
    except UserError as exc:
        return [f"meta/stats.json unreadable ({exc})"]
    out = []
    expected = store.dataset_stats(eps) if not any(e.get("stats/index/count") is None for e in eps) else {}
    for name, want in expected.items():
        got = have.get(name)
        if got is None:
            out.append(f"meta/stats.json: feature {name!r} missing")
            continue
        for key in schema.STAT_KEYS:
            if key not in got:
                out.append(f"meta/stats.json: {name!r} lacks {key!r}")
            # LeRobot's merge keeps the sources' pre-merge statistics of index and episode_index.
            elif name not in schema.BOOKKEEPING and not np.allclose(got[key], want[key], rtol=1e-6, atol=1e-9):
                out.append(f"meta/stats.json: {name!r} {key} disagrees with the episodes' statistics")
    return out


def _check_frames(t, e: dict, num_tasks: int, d_scale: float | None) -> list[str]:
    out = []
    n = len(t)
    if (store.column(t, "episode_index") != e["episode_index"]).any():
        out.append("rows of another episode in its file")
    fi = store.column(t, "frame_index")
    if (fi != np.arange(n)).any():
        out.append(f"frame_index is not 0..{n - 1}")
    if (store.column(t, "index") != np.arange(e["dataset_from_index"], e["dataset_to_index"])).any():
        out.append("global index does not match its range")
    if np.abs(store.column(t, "timestamp") - fi / schema.FPS).max() > TIMESTAMP_TOLERANCE_S:
        out.append(f"timestamp is not frame_index / {schema.FPS} (LeRobot selects rows by it)")
    task = store.column(t, "task_index")
    if ((task < 0) | (task >= num_tasks)).any():
        out.append("task_index outside meta/tasks.parquet")
    fw = store.column(t, "time.firmware")
    if n > 1 and (np.diff(fw) < 0).any():
        out.append("time.firmware goes backwards")
    for f in schema.FEATURES:
        if f.dtype == "float32" and not np.isfinite(store.column(t, f.name)).all():
            out.append(f"non-finite values in {f.name} (LeRobot's merge turns NaN into nulls)")
        elif f.name in schema.FLAGS and not np.isin(store.column(t, f.name), (0.0, 1.0)).all():
            out.append(f"{f.name} holds values other than 0 and 1")
    for name in ("action", "command.applied"):
        worst = float(np.nanmax(np.abs(store.column(t, name)), initial=0.0))
        if worst > MAX_ANGLE_DEG:
            out.append(f"{name} reaches {worst:.3g} deg, beyond the {MAX_ANGLE_DEG:g} deg any Crazyflie command "
                       f"can lean")
    d, dbar = store.column(t, "guidance.d"), store.column(t, "guidance.dbar")
    if d_scale is not None and (np.abs(d) > dbar[:, None] * d_scale + 1e-3).any():
        out.append(f"|guidance.d| exceeds dbar x {d_scale} deg")
    if e["dmax"] is not None and ((dbar > e["dmax"] + 1e-6).any() or (dbar < 0).any()):
        out.append(f"guidance.dbar outside [0, dmax = {e['dmax']}]")
    return out
