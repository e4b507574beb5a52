"""`safegil sim-eval`: many trials of a policy flying a scene in the batched simulator.

Each trial starts hovering at the scene's flight height at a start position drawn from the
scene's start box with its own seed (seed_base + trial), so trial k is the same flight for every
policy. The policy is an onboard app (export/onboard.py) flown through the simulator's one
onboard-app loop (crazy_safegil.sim.onboard.run_app, the loop `Firmware` runs for sim://): per
10 ms control period, as on the drone, it reads the flow-deck estimate (firmware log convention)
and the ToF row (refreshed at 15 Hz, held in between, like the VL53L5CX), and its roll / wire
pitch go to the height-hold attitude setpoint. A trial ends at the first collision (crash), on
stopping in the goal box (goal: course.geometry.reached_goal, inside at <= 0.2 m/s for 0.5 s), or
at max_time_s (timeout). The closest approach is the smallest
drone-to-cylinder surface distance before the trial ended.
"""
from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from crazy_safegil.course.frames import VX, VY, X, Y
from crazy_safegil.course.geometry import CODE_NAMES, goal_held_s, reached_goal, stopped_in_goal
from crazy_safegil.course.scene import Scene
from crazy_safegil.export.onboard import PolicyAppGroup
from crazy_safegil.sim.batch import CONTROL_DT_S, open_batch
from crazy_safegil.sim.onboard import AppCommand, AppInputs, OnboardApp, run_app
from crazy_safegil.sim.sensors import SensorNoise


def start_positions(scene: Scene, trials: int, seed_base: int) -> np.ndarray:
    lo, hi = np.asarray(scene.start_lo_m, float), np.asarray(scene.start_hi_m, float)
    return np.array([lo + (hi - lo) * np.random.default_rng(seed_base + k).random(2) for k in range(trials)])


@dataclass
class EvalResult:
    scene: str
    trials: int
    seed_base: int
    outcome: list          # "goal" | "crash" | "timeout" per trial
    crash_kind: list       # collision name or None
    closest_m: np.ndarray  # per trial
    time_s: np.ndarray     # per trial, when it ended
    fallbacks: int
    xy: np.ndarray | None = None   # [T, N, 2] trajectories when kept
    time_to_goal_s: np.ndarray | None = None   # per trial: when the stop that reached the goal began (NaN: none)
    loops: str = "python"  # the flight code that flew: "python" or "firmware <checkout key>" (sim.batch)

    def rate(self, what: str) -> float:
        return sum(o == what for o in self.outcome) / max(1, self.trials)

    def summary(self) -> dict:
        c = self.closest_m[np.isfinite(self.closest_m)]
        return {
            "scene": self.scene, "trials": self.trials, "seed_base": self.seed_base,
            "collision_rate": self.rate("crash"), "goal_rate": self.rate("goal"),
            "timeout_rate": self.rate("timeout"),
            "collisions": {k: sum(1 for x in self.crash_kind if x == k) for k in sorted({x for x in self.crash_kind
                                                                                       if x})},
            "closest_approach_m": {"min": float(c.min()) if len(c) else None,
                                   "median": float(np.median(c)) if len(c) else None,
                                   "mean": float(c.mean()) if len(c) else None,
                                   "per_trial": [None if not np.isfinite(v) else round(float(v), 4)
                                                 for v in self.closest_m]},
            "outcome": self.outcome, "time_s": [round(float(t), 2) for t in self.time_s],
            "time_to_goal_s": None if self.time_to_goal_s is None else
            [None if not np.isfinite(t) else round(float(t), 2) for t in self.time_to_goal_s],
            "fallback_steps": self.fallbacks, "loops": self.loops,
        }


def fly_batch(app: OnboardApp, scene: Scene, trials: int, seed_base: int = 0, max_time_s: float = 20.0,
              noise_scale: float = 1.0, keep_xy: bool = False, firmware=None) -> EvalResult:
    """Fly `trials` drones at once with `app` on board (an OnboardApp answering for all N; one that
    leaves control to the radio is flown as level hover at the flight height)."""
    return fly_batch_many([app], scene, trials, seed_base, max_time_s, noise_scale, keep_xy, firmware=firmware)[0]


class SideBySide(OnboardApp):
    """Apps side by side in one batch made of copies of n drones: app p answers for widths[p]
    consecutive copies (default one each). An app that leaves control to the radio flies level
    hover at hover_z_m. (An app of width > 1 may itself be a SideBySide, e.g. under one filter.)

    The plain OnboardPolicyApps among the apps step together with one C call per step
    (onboard.PolicyAppGroup; each gets what it would alone), the others one by one;
    `one_call = False` (on the class or an instance) steps every app by itself, as before."""

    one_call = True

    def __init__(self, apps: list, n: int, hover_z_m: float, widths: list[int] | None = None):
        self.apps, self.n, self.hover_z_m = list(apps), int(n), float(hover_z_m)
        self.widths = [1] * len(self.apps) if widths is None else [int(w) for w in widths]
        edges = np.cumsum([0, *self.widths])
        self.copy_slices = [slice(int(a), int(b)) for a, b in zip(edges[:-1], edges[1:])]
        # An app whose flights have all ended is not asked again (fly_batch_many sets this; what
        # its drones do afterwards changes no result).
        self.active = [True] * len(self.apps)
        self._group = None          # (PolicyAppGroup, its apps' indices), made at the first grouped step

    def step(self, inputs: AppInputs) -> AppCommand:
        total = self.copy_slices[-1].stop * self.n if self.apps else 0
        if not self.one_call or np.shape(inputs.state)[0] != total:
            return self._step_each(inputs)
        if self._group is None:
            self._group = self._make_group(total)
        group, grouped = self._group
        roll, pitch, z, valid = np.empty(total), np.empty(total), np.empty(total), np.empty(total, bool)
        answered = group.step(inputs, [self.active[i] for i in grouped], roll, pitch, z, valid) if grouped else []
        for i, ok in zip(grouped, answered):
            if not ok:                         # not asked, or control left to the radio: level hover
                self._put(i, AppCommand(0.0, 0.0, self.hover_z_m, True), roll, pitch, z, valid)
        in_group = set(grouped)
        for i, (app, cs, active) in enumerate(zip(self.apps, self.copy_slices, self.active)):
            if i in in_group:
                continue
            self._put(i, self._ask(app, cs, active, inputs), roll, pitch, z, valid)
        return AppCommand(roll, pitch, z, valid)

    def _make_group(self, total: int):
        grouped, seen = [], set()
        for i, app in enumerate(self.apps):
            if PolicyAppGroup.plain(app) and id(app.policy) not in seen:    # one CPolicy, one set of memories
                seen.add(id(app.policy))
                grouped.append(i)
        if not grouped:
            return None, []
        cs = [self.copy_slices[i] for i in grouped]
        return PolicyAppGroup([self.apps[i] for i in grouped], [c.start * self.n for c in cs],
                              [(c.stop - c.start) * self.n for c in cs], total), grouped

    def _put(self, i: int, out: AppCommand, roll, pitch, z, valid) -> None:
        sl = slice(self.copy_slices[i].start * self.n, self.copy_slices[i].stop * self.n)
        roll[sl], pitch[sl], z[sl] = (np.asarray(v, np.float64) for v in out[:3])
        valid[sl] = np.asarray(out[3], bool)

    def _ask(self, app, cs: slice, active: bool, inputs: AppInputs) -> AppCommand:
        """What one app commands its copies (cs) this step; level hover when it is not asked."""
        sl = slice(cs.start * self.n, cs.stop * self.n)
        out = app.step(AppInputs(inputs.t_s, inputs.state[sl], inputs.tof_mm[sl])) if active else None
        if out is None:                    # control left to the radio: level hover, not a fallback
            return AppCommand(0.0, 0.0, self.hover_z_m, True)
        return out if isinstance(out, AppCommand) else AppCommand(*out)

    def _step_each(self, inputs: AppInputs) -> AppCommand:
        parts = []
        for app, cs, active in zip(self.apps, self.copy_slices, self.active):
            width = (cs.stop - cs.start) * self.n
            out = self._ask(app, cs, active, inputs)
            parts.append([np.broadcast_to(np.asarray(v, np.float64 if k < 3 else bool), (width,))
                          for k, v in enumerate(out)])
        return AppCommand(*(np.concatenate(col) for col in zip(*parts)))


def fly_batch_many(apps: list, scene: Scene, trials: int, seed_base: int = 0, max_time_s: float = 20.0,
                   noise_scale: float = 1.0, keep_xy: bool = False, widths: list[int] | None = None,
                   firmware=None) -> list[EvalResult]:
    """fly_batch of many policies in one batch (BatchSim copies): app p answers for widths[p]
    policies' `trials` drones each (default 1; see SideBySide), and each policy's result is the
    one fly_batch gives it alone (the same starts, the same sensor noise), at a fraction of the
    cost. One EvalResult per policy, in order.

    firmware: a crazyflie-firmware checkout (default $CRAZY_SAFEGIL_FIRMWARE; neither: the Python
    models): the drones fly the firmware's controller and Kalman (sim.batch.FirmwareBatchSim), the
    apps' C the same; a drone whose flight ended is no longer stepped there."""
    if trials < 1:
        raise ValueError("trials must be >= 1")
    base = SensorNoise()
    noise = SensorNoise(*(getattr(base, f) * noise_scale for f in base.__dataclass_fields__))
    hover_z = scene.flight_height_m
    n = trials
    app = apps[0] if len(apps) == 1 and not widths else SideBySide(apps, n, hover_z, widths)
    copies = sum(app.widths) if isinstance(app, SideBySide) else 1
    sim = open_batch(scene, n * copies, firmware=firmware, noise=noise, seed=seed_base, copies=copies)
    sim.reset(np.tile(start_positions(scene, trials, seed_base), (copies, 1)), airborne=True)
    total = n * copies
    done = np.zeros(total, bool)
    outcome = ["timeout"] * total
    kind: list = [None] * total
    closest = np.full(total, np.inf)
    t_end = np.full(total, max_time_s)
    fallbacks = np.zeros(total, np.int64)
    held = np.zeros(total)                 # s stopped in the goal box without a break
    t_goal = np.full(total, np.nan)
    # A copy's flights are over at the step its last drone ended (fly_batch alone stops there).
    steps_flown = np.zeros(copies, np.int64)
    xy = [] if keep_xy else None
    steps = int(round(max_time_s / CONTROL_DT_S))
    for step in range(steps):
        copy_done = done.reshape(copies, n).all(1)
        if copies > 1:
            app.active = [not copy_done[cs].all() for cs in app.copy_slices]
        sp = run_app(app, sim.t_s, sim.estimate(), sim.held_tof_row_mm(), hover_z)
        if sp is None:
            sim.step(0.0, 0.0, hover_z)
        else:
            fallbacks += sp.fallback & ~done
            sim.step(sp.roll_rad, sp.pitch_rad, sp.z_m)
        steps_flown[~copy_done] = step + 1
        live = ~done
        closest[live] = np.minimum(closest[live], sim.clearance_m()[live])
        if keep_xy:
            xy.append(sim.state[:, 0:2].copy())
        crashed = sim.crashed & live
        st = sim.state
        held = goal_held_s(held, stopped_in_goal(st[:, X], st[:, Y], st[:, VX], st[:, VY], scene), CONTROL_DT_S)
        goal = reached_goal(held) & live & ~crashed
        for i in np.nonzero(crashed)[0]:
            outcome[i], kind[i], t_end[i] = "crash", CODE_NAMES.get(int(sim.crash_code[i]), "?"), sim.t_s
        for i in np.nonzero(goal)[0]:
            outcome[i], t_end[i] = "goal", sim.t_s
            t_goal[i] = sim.t_s - held[i]      # when the stop that reached the goal began
        done |= crashed | goal
        if done.all():
            break
        sim.retire(done)
    out = []
    for p in range(copies):
        sl = slice(p * n, (p + 1) * n)
        out.append(EvalResult(scene.name, n, seed_base, outcome[sl], kind[sl], closest[sl], t_end[sl],
                              int(fallbacks[sl].sum()),
                              np.array(xy[:steps_flown[p]])[:, sl] if keep_xy else None, t_goal[sl], sim.loops))
    return out


def write_json(result: EvalResult, path, extra: dict | None = None) -> dict:
    summary = {**(extra or {}), **result.summary()}
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    tmp = p.with_name(f".{p.name}.tmp")
    tmp.write_text(json.dumps(summary, indent=2, allow_nan=False) + "\n")
    tmp.replace(p)
    return summary
