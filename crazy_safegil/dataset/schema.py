"""The columns of a recorded flight dataset (LeRobotDataset v3.0 layout, one row per 100 Hz step).

The observation columns and the action follow the policy's input contract (observation.py).

Units: positions m, velocities m/s, angles deg, times s, ToF zones m. Every
array column is a fixed-size list of float32 so that readers get [N, k] arrays. No
column holds NaN: LeRobot's merge (through pandas) would turn it into a null that its
DataLoader cannot batch, so an unknown guidance value is 0 with guidance.has_value False.

`timestamp` is what LeRobot assumes it is, frame_index / fps (LeRobot's own recorder
writes it so, and its delta_timestamps select rows by it); the drone's clock is kept
beside it in `time.firmware`. docs/dataset.md says why.

The ToF row is `observation.environment_state`: the one non-image observation besides
`observation.state` that LeRobot's policies (ACT, diffusion) take as an input. The flags are
float32 0/1, not bool: rerun's LeRobot reader plots only float32/float64 scalars (it skips
bool, int8, uint8 and int64 columns).
"""
from __future__ import annotations

from dataclasses import dataclass

import pyarrow as pa

from crazy_safegil.dataset import observation

CODEBASE_VERSION = "v3.0"      # LeRobot's dataset format; ours is store.LAYOUT
ROBOT_TYPE = "crazyflie2.1+flow2+vl53l5cx-row"
FPS = 100

STATE_NAMES = list(observation.STATE_NAMES)
TOF_NAMES = list(observation.TOF_NAMES)
TOF = "observation.environment_state"
TOF_ZONE_NAMES = [f"tof_{n}_m" for n in TOF_NAMES]     # info.json names of its zones, unit in the name
# Before layout 3 (store.LAYOUT): the ToF row's column, and the flags stored as bool.
OLD_TOF = "observation.tof"
FLAGS = ("guidance.has_value", "flag.crashed", "flag.filter", "flag.link_lost")
ROLL_PITCH = list(observation.OUTPUTS)

# LeRobot adds these five to every dataset with exactly these entries (lerobot.utils.constants
# DEFAULT_FEATURES) and overwrites them when it edits one; written the same way here, a dataset
# stays mergeable with the datasets LeRobot derives from it.
BOOKKEEPING = ("timestamp", "frame_index", "episode_index", "index", "task_index")

# Per-feature statistics, as LeRobot 0.7 computes them (lerobot.datasets.compute_stats).
QUANTILES = (0.01, 0.10, 0.50, 0.90, 0.99)
QUANTILE_KEYS = tuple(f"q{round(q * 100):02d}" for q in QUANTILES)
STAT_KEYS = ("min", "max", "mean", "std", "count", *QUANTILE_KEYS)


@dataclass(frozen=True)
class Feature:
    name: str
    dtype: str                 # LeRobot dtype name: float32, int64
    shape: tuple[int, ...]
    names: list[str] | None
    unit: str
    doc: str

    def arrow_type(self) -> pa.DataType:
        base = {"float32": pa.float32(), "int64": pa.int64()}[self.dtype]
        return pa.list_(base, self.shape[0]) if self.shape != (1,) else base


FEATURES: tuple[Feature, ...] = (
    Feature("timestamp", "float32", (1,), None, "s", "frame_index / fps, as LeRobot assumes"),
    Feature("frame_index", "int64", (1,), None, "", "step within the episode"),
    Feature("episode_index", "int64", (1,), None, "", "episode"),
    Feature("index", "int64", (1,), None, "", "row over the whole dataset"),
    Feature("task_index", "int64", (1,), None, "", "row of meta/tasks.parquet"),
    Feature("time.firmware", "float32", (1,), None, "s",
            "the drone's clock (firmware log timestamp) since the episode's first frame"),
    Feature("observation.state", "float32", (len(STATE_NAMES),), STATE_NAMES, "m, m/s, deg",
            "flow-deck state estimate; pitch in the cflib user sense (positive = forward)"),
    Feature(TOF, "float32", (len(TOF_NAMES),), TOF_ZONE_NAMES, "m",
            f"{len(TOF_NAMES)}-zone ToF row, d0 leftmost; {observation.TOF_MAX_M:.1f} = nothing"),
    Feature("action", "float32", (2,), ROLL_PITCH, "deg", "the pilot's roll and pitch: the BC label"),
    Feature("guidance.d", "float32", (2,), ROLL_PITCH, "deg", "injected roll and pitch disturbance"),
    Feature("guidance.dbar", "float32", (1,), None, "", "disturbance level of this step, in [0, dmax]"),
    Feature("guidance.value", "float32", (1,), None, "m",
            "guidance value V(x; dbar); 0 when guidance.has_value is False"),
    Feature("guidance.has_value", "float32", (1,), ["has_value_1_else_0"], "0/1",
            "1: guidance.value holds V; 0: it does not (no guidance model was loaded)"),
    Feature("command.applied", "float32", (2,), ROLL_PITCH, "deg", "roll and pitch sent to the drone"),
    Feature("command.z", "float32", (1,), None, "m", "height setpoint sent"),
    Feature("loop.dt", "float32", (1,), None, "s", "wall-clock time since the previous frame (loop timing)"),
    Feature("flag.crashed", "float32", (1,), ["crashed_1_else_0"], "0/1", "1: the drone reported a crash"),
    Feature("flag.filter", "float32", (1,), ["filter_1_else_0"], "0/1",
            "1: the last-resort safety filter was engaged"),
    Feature("flag.link_lost", "float32", (1,), ["link_lost_1_else_0"], "0/1",
            "1: no telemetry within the link timeout"),
)
FEATURE_BY_NAME = {f.name: f for f in FEATURES}
FRAME_SCHEMA = pa.schema([pa.field(f.name, f.arrow_type()) for f in FEATURES])

# The episode table: LeRobot's columns, then one list column per feature and statistic
# ("stats/<feature>/<stat>", float64; count int64), then ours (kept by LeRobot's merge,
# dropped by its delete and split: readers treat them as optional).
EPISODE_FIELDS = [
    pa.field("episode_index", pa.int64()),
    pa.field("tasks", pa.list_(pa.string())),
    pa.field("length", pa.int64()),
    pa.field("data/chunk_index", pa.int64()),
    pa.field("data/file_index", pa.int64()),
    pa.field("dataset_from_index", pa.int64()),
    pa.field("dataset_to_index", pa.int64()),
    pa.field("meta/episodes/chunk_index", pa.int64()),
    pa.field("meta/episodes/file_index", pa.int64()),
]
STATS_FIELDS = [pa.field(f"stats/{f.name}/{s}", pa.list_(pa.int64() if s == "count" else pa.float64()))
                for f in FEATURES for s in STAT_KEYS]
OUR_EPISODE_FIELDS = [
    pa.field("status", pa.string()),          # complete | interrupted (recovered from the journal)
    pa.field("outcome", pa.string()),         # goal | crashed | timeout | stopped | link_lost | ...
    pa.field("scene", pa.string()),
    pa.field("pilot", pa.string()),
    pa.field("seed", pa.int64()),
    pa.field("guided", pa.bool_()),
    pa.field("dmax", pa.float32()),
    # Telemetry gaps (dataset/gaps.py): 100 Hz steps without a fresh state sample, and the longest
    # run of them (s). Null in episodes recorded before they were counted: unknown.
    pa.field("telemetry_missed", pa.int64()),
    pa.field("telemetry_longest_gap_s", pa.float64()),
]
EPISODE_SCHEMA = pa.schema(EPISODE_FIELDS + STATS_FIELDS + OUR_EPISODE_FIELDS)


def features_json() -> dict:
    """The `features` block of meta/info.json (ours carry a unit and a description)."""
    out = {}
    for f in FEATURES:
        out[f.name] = {"dtype": f.dtype, "shape": list(f.shape), "names": f.names}
        if f.name not in BOOKKEEPING:
            out[f.name].update(unit=f.unit, description=f.doc)
    return out
