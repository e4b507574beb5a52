"""The policy's input contract: what a flight records and what an onboard policy reads.

One definition, from which the dataset's observation columns (schema.py), the recorder (the
teleop app), training (crazy_safegil.train.policy), export (ONNX, the C code and its generated
policy.h: cgen.py) and the simulated onboard app derive.

Sources
-------
A policy sees a subset of 20 raw *sources*: the flow-deck state estimate x, y, z (m),
vx, vy, vz (m/s), roll, pitch, yaw (deg; pitch in the cflib user sense, positive =
forward), the 8-zone ToF row d0..d7 (m, d0 leftmost, clipped to [0, 4], 4 = nothing) and
the ToF memory seen_m, seen_ux, seen_uy: the nearest obstacle the row has seen in the last
4 s, its distance (m) and the world-frame unit vector towards the hits around it, the obstacle it
lies on (crazy_safegil.dataset.tofmemory).
Layout and sign conventions: crazy_safegil.course.frames. They reach a policy two ways:
- from a dataset: `observation.state` (user-sense pitch) and `observation.environment_state` (the
  ToF row, m), the memory
  replayed over each episode from its first frame: raw_from_dataset;
- on board: the `stateEstimate` log (pitch nose up positive) and `tofrow` (mm), the memory kept
  by the app from step to step: raw_from_log, mirrored by policy_features() of the generated C.

The default features: ``y, vx, vy, d0..d7, seen_m, seen_ux, seen_uy`` (14 inputs), and why:
- no x: the obstacles of every course sit at fixed x, so a policy given x learns "dodge
  at x = 1.5 m" instead of "dodge what the ToF sees", and fails on a layout it has not
  seen (w23, w22c). The ToF row carries where the obstacles are.
- y stays: the goal box and the arena walls are at fixed y in every scene (goal centred
  on y = 0, walls outside the ToF's 45 deg view), so y is the one absolute coordinate that
  generalises: it brings the drone back to the centre line after a dodge.
- vx, vy: the pilot tracks a speed; without them BC cannot damp.
- the memory: the row sees 45 deg ahead, so the cylinders a drone passes between are out of
  its view for the last few tenths of a metre; without memory the policies met them blind
  (see tofmemory's docstring for the measurement).
- no roll/pitch: the estimated attitude is the previous command, tracked within a few
  tens of ms; given it, BC learns to copy its last output (the "copycat" shortcut) and
  ignores the sensors.
- no z, vz, yaw: height is held by the firmware and yaw stays 0 in these flights; they
  carry no signal, only noise.
Any other subset is one ``--features`` away (``x,y,vx,vy,tof``, ``y,vx,vy,tof``, ``state,tof,seen`` ...).

Outputs: roll and pitch (deg) in the cflib ``send_setpoint`` sense (positive pitch =
forward, positive roll = towards -y), the dataset's ``action`` column.
"""
from __future__ import annotations

import re
import zlib
from pathlib import Path

import numpy as np

from crazy_safegil.course import frames
from crazy_safegil.course.frames import STATE_DIM, STATE_NAMES, TOF_MAX_M, TOF_NAMES, TOF_ZONES
from crazy_safegil.dataset import tofmemory
from crazy_safegil.errors import UserError

MEMORY_NAMES = tofmemory.FEATURES
SOURCES = STATE_NAMES + TOF_NAMES + MEMORY_NAMES
SOURCE_DOC = {
    "x": ("m", "stateEstimate.x, world frame, forward"),
    "y": ("m", "stateEstimate.y, world frame, left positive"),
    "z": ("m", "stateEstimate.z, height"),
    "vx": ("m/s", "stateEstimate.vx, world frame"),
    "vy": ("m/s", "stateEstimate.vy, world frame"),
    "vz": ("m/s", "stateEstimate.vz"),
    "roll": ("deg", "stateEstimate.roll (positive = moving to -y, as cflib roll)"),
    "pitch": ("deg", "cflib user pitch, positive = nose down = forward; = -stateEstimate.pitch"),
    "yaw": ("deg", "stateEstimate.yaw"),
    **{f"d{i}": ("m", f"ToF zone {i} ({'leftmost' if i == 0 else 'rightmost' if i == 7 else 'from the left'}), "
                      f"tofrow.d{i} / 1000, clipped to [0, {TOF_MAX_M:g}]; {TOF_MAX_M:g} = nothing")
       for i in range(TOF_ZONES)},
    "seen_m": ("m", f"ToF memory: distance to the nearest hit of the last {tofmemory.MEMORY_S:g} s, "
                    f"{TOF_MAX_M:g} = none (dataset.tofmemory)"),
    "seen_ux": ("1", f"ToF memory: world-frame x of the unit vector to the kept hits within "
                     f"{tofmemory.CLUSTER_M:g} m of that one, 0 = none"),
    "seen_uy": ("1", "ToF memory: world-frame y of that unit vector, 0 = none"),
}
GROUPS = {"tof": TOF_NAMES, "seen": MEMORY_NAMES, "state": STATE_NAMES, "pos": ("x", "y", "z"),
          "vel": ("vx", "vy", "vz"), "att": ("roll", "pitch", "yaw")}
DEFAULT_FEATURES = ("y", "vx", "vy") + GROUPS["tof"] + GROUPS["seen"]
OUTPUTS = ("roll", "pitch")
OUTPUTS_DOC = "cflib send_setpoint sense: positive pitch = forward, positive roll = towards -y"

_PITCH = STATE_NAMES.index("pitch")


class FeatureError(UserError):
    """A feature list that names no known source."""


def parse_features(spec: str | list | tuple | None) -> tuple[str, ...]:
    """'y,vx,vy,tof' -> ('y', 'vx', 'vy', 'd0', ..., 'd7'). Groups: tof, seen, state, pos, vel, att."""
    if spec is None:
        return DEFAULT_FEATURES
    items = [s.strip() for s in spec.split(",")] if isinstance(spec, str) else [str(s) for s in spec]
    out: list[str] = []
    for it in items:
        if not it:
            continue
        names = GROUPS.get(it, (it,))
        for n in names:
            if n not in SOURCES:
                raise FeatureError(f"unknown feature {it!r}; choose from {', '.join(SOURCES)} "
                                   f"or the groups {', '.join(GROUPS)}")
            if n in out:
                raise FeatureError(f"feature {n!r} is listed twice in {spec!r}")
            out.append(n)
    if not out:
        raise FeatureError("no features given; e.g. --features y,vx,vy,tof")
    return tuple(out)


def source_index(features) -> list[int]:
    return [SOURCES.index(f) for f in features]


def input_layout_id(features) -> int:
    """CRC-32 of a policy's input layout: the log variables its app reads (stateEstimate, tofrow),
    the sources built from them and the features, in order. The generated policy.h states it
    (POLICY_INPUT_LAYOUT), the firmware app exposes it (parameter safegil.layout), so a drone
    carrying another policy's inputs is told from the one a pilot means to fly (`safegil preflight
    --policy`)."""
    text = ";".join((",".join(frames.STATE_LOG_VARS + frames.TOF_LOG_VARS), ",".join(SOURCES),
                     ",".join(parse_features(list(features)))))
    return zlib.crc32(text.encode()) & 0xFFFFFFFF


def policy_c_identity(c_dir) -> dict:
    """What an exported policy C folder (`safegil export RUN --c DIR`) was made for, read from its
    policy.h: {'layout': POLICY_INPUT_LAYOUT, 'inputs': POLICY_INPUT_DIM}. UserError when the folder
    has no policy.h or an export of an older version (no layout)."""
    h = Path(c_dir) / "policy.h"
    if not h.is_file():
        raise UserError(f"{c_dir} has no policy.h: write it with `safegil export RUN --c {c_dir}`")
    text = h.read_text(errors="replace")
    layout = re.search(r"^#define POLICY_INPUT_LAYOUT 0x([0-9a-f]{8})u$", text, re.M)
    inputs = re.search(r"^#define POLICY_INPUT_DIM (\d+)$", text, re.M)
    if layout is None or inputs is None:
        raise UserError(f"{h} states no POLICY_INPUT_LAYOUT (exported by an older safegil): re-export it with "
                        f"`safegil export RUN --c {c_dir}`")
    return {"layout": int(layout.group(1), 16), "inputs": int(inputs.group(1))}


def raw_from_dataset(state: np.ndarray, tof_m: np.ndarray, episode: np.ndarray | None = None) -> np.ndarray:
    """Dataset columns (observation.state [N,9] user sense, observation.environment_state [N,8] m) -> sources
    [N,20].
    episode [N]: the frames' episode ids (each episode in frame order; None: one episode), over
    which the ToF memory is replayed from each episode's first frame."""
    s = np.asarray(state, np.float32).reshape(-1, STATE_DIM)
    t = np.clip(np.asarray(tof_m, np.float32).reshape(-1, TOF_ZONES), 0.0, TOF_MAX_M)
    ep = np.zeros(len(s), np.int64) if episode is None else np.asarray(episode)
    mem = tofmemory.episodes_features(s[:, frames.X], s[:, frames.Y], s[:, frames.YAW], t, ep)
    return np.concatenate([s, t, mem], axis=1)


def raw_from_log(state_log: np.ndarray, tof_mm: np.ndarray, memory: tofmemory.ToFMemory | None = None
                 ) -> np.ndarray:
    """What the onboard app reads (stateEstimate in the firmware's log sense: pitch positive = nose up;
    tofrow in mm) -> sources [N,20]. Mirrors policy_features() of the generated C. memory: the
    drones' ToF memory, advanced by this call (one call per 10 ms step); None: the memory
    sources are NaN, so a policy that reads them falls back to level hover."""
    s = np.array(state_log, dtype=np.float32, copy=True).reshape(-1, STATE_DIM)
    s[:, _PITCH] = frames.user_pitch(s[:, _PITCH])
    t = np.minimum(np.asarray(tof_mm, dtype=np.float32).reshape(-1, TOF_ZONES) * np.float32(0.001),
                   np.float32(TOF_MAX_M))
    if memory is None:
        mem = np.full((len(s), len(MEMORY_NAMES)), np.nan, np.float32)
    else:
        mem = memory.step(s[:, frames.X], s[:, frames.Y], s[:, frames.YAW], t)
    return np.concatenate([s, t, mem], axis=1)


def record_from_log(values: dict) -> tuple[list[float], list[float]]:
    """One telemetry sample (log variable name -> value: stateEstimate.*, tofrow.d*) -> the dataset's
    (observation.state with user-sense pitch, observation.environment_state in m)."""
    state = [values[v] for v in frames.STATE_LOG_VARS]
    state[_PITCH] = frames.user_pitch(state[_PITCH])
    return state, [values[v] / 1000.0 for v in frames.TOF_LOG_VARS]
