"""The exported policy as the simulator's onboard app (crazy_safegil.sim.onboard), C or torch.

`OnboardPolicyApp` runs the C `policy_command` (features -> forward -> cap -> validity) and
answers (roll, wire pitch, z) for the height-hold attitude setpoint, as
firmware_policy/src/policy_app.c does on the drone; a fallback (invalid input or output) is level
hover at the set height, as on the app. The same object flies one simulated Firmware
(`Firmware.set_app`, sim://, UDP) and the N drones of the batched evaluation
(`evaluate.fly_batch`), both through the simulator's one onboard-app loop.

`PolicyAppGroup` steps many OnboardPolicyApps side by side in one batch with one C call per step
(host.PolicySet), each app's drones getting bit for bit what the app alone gives them: how the
batched evaluation (evaluate.SideBySide) flies many exported policies on one course.

`TorchPolicyApp` is the trained torch model behind the same interface (the numpy mirror of
policy_features), so the two can be compared trial by trial.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from crazy_safegil.course import frames
from crazy_safegil.course.body import MAX_TILT_DEG
from crazy_safegil.course.frames import STATE_DIM
from crazy_safegil.dataset.observation import raw_from_log, source_index
from crazy_safegil.dataset.tofmemory import ToFMemory
from crazy_safegil.export.host import CPolicy, PolicySet
from crazy_safegil.sim.crtp import UINT8, UINT32
from crazy_safegil.sim.onboard import AppCommand, AppInputs, OnboardApp
from crazy_safegil.sim.services import ParamVar

DEFAULT_MAX_ANGLE_DEG = 15.0
PARAM_GROUP = "safegil"          # firmware_policy/src/policy_app.c's parameter group


class OnboardPolicyApp(OnboardApp):
    """The C policy on board. `enabled = False` hands control back to the radio."""
    name = "c"

    def __init__(self, policy: CPolicy | str | Path, z_m: float, max_angle_deg: float = DEFAULT_MAX_ANGLE_DEG,
                 enabled: bool = True):
        self.policy = policy if isinstance(policy, CPolicy) else CPolicy(policy)
        self.policy.forget()        # a new app starts new flights: empty ToF memories, as TorchPolicyApp's
        self.z_m = float(z_m)
        self.max_angle_deg = float(max_angle_deg)
        self.enabled = enabled
        self.steps = 0          # calls
        self.fallbacks = 0      # drone-steps on the fallback

    def step(self, inputs: AppInputs) -> AppCommand | None:
        if not self.enabled:
            self.policy.forget()            # as the firmware app: the ToF memory restarts when enabled
            return None
        roll, wire_pitch, valid, _ = self.policy.command(inputs.state, inputs.tof_mm, self.max_angle_deg)
        self.steps += 1
        self.fallbacks += valid.size - int(np.count_nonzero(valid))
        return AppCommand(roll.astype(np.float64), wire_pitch.astype(np.float64), self.z_m, valid)

    def params(self) -> list[ParamVar]:
        """policy_app.c's group safegil: enable (0: the radio flies), and read-only, from the compiled
        C, layout (POLICY_INPUT_LAYOUT) and inputs (POLICY_INPUT_DIM). The app's maxAngle and height
        are this object's max_angle_deg and z_m, not parameters."""
        def set_enable(v):
            self.enabled = int(v) != 0

        return [ParamVar(PARAM_GROUP, "enable", UINT8, lambda: int(self.enabled), set_enable, default=0),
                ParamVar(PARAM_GROUP, "layout", UINT32, lambda: self.policy.layout),
                ParamVar(PARAM_GROUP, "inputs", UINT8, lambda: self.policy.n_in)]


class PolicyAppGroup:
    """OnboardPolicyApps side by side: apps[k] answers for counts[k] drones from row rows[k] of a
    batch of n_rows drones, all of them with one C call per step (host.PolicySet). `step` does for
    each app what its own `step` would (the same commands, ToF memories, steps and fallbacks
    counted; a disabled app forgets its memories and leaves its drones to the radio) and writes
    the answers into the caller's arrays. Apps must be plain OnboardPolicyApps (`plain`), each
    with its own CPolicy."""

    def __init__(self, apps: list[OnboardPolicyApp], rows, counts, n_rows: int):
        if not all(self.plain(a) for a in apps):
            raise TypeError("PolicyAppGroup takes OnboardPolicyApp instances (not subclasses)")
        self.apps = list(apps)
        self.rows, self.counts = np.asarray(rows, np.int64), np.asarray(counts, np.int64)
        self.set = PolicySet([a.policy for a in self.apps], self.rows, self.counts, n_rows)
        self.n_rows = int(n_rows)
        self._asked_key = None
        self._z_key = None
        self._z_rows = np.zeros(self.n_rows)
        self._mask = np.zeros(self.n_rows, bool)
        self._bad = np.zeros(self.n_rows + 1, np.int64)

    @staticmethod
    def plain(app) -> bool:
        """An app whose step is OnboardPolicyApp's own (a subclass may step otherwise)."""
        return type(app) is OnboardPolicyApp

    def step(self, inputs: AppInputs, asked, roll_deg, wire_pitch_deg, z_m, valid) -> list[bool]:
        """One step of the apps with asked[k] true, on the whole batch's inputs: their drones' rows
        of the [n_rows] arrays roll_deg, wire_pitch_deg, z_m (float64) and valid (bool) are set;
        other rows are left alone. Returns, per app, whether it answered (False: not asked, or
        disabled: control left to the radio)."""
        answered = [bool(k) and a.enabled for k, a in zip(asked, self.apps)]
        for k, a in enumerate(self.apps):
            if asked[k] and not a.enabled:
                a.step(inputs)                      # forgets its memories, answers None
        if not any(answered):
            return answered
        key = tuple(answered)
        if key != self._asked_key:                  # the drones answered for: changes only as flights end
            self._asked_key = key
            self._mask[:] = False
            for k, on in enumerate(answered):
                if on:
                    self._mask[self.rows[k]:self.rows[k] + self.counts[k]] = True
            self._all = bool(self._mask.all())
        zs = [a.z_m for a in self.apps]
        if zs != self._z_key:
            self._z_key = zs
            self._z_rows[:] = 0.0
            for k, z in enumerate(zs):
                self._z_rows[self.rows[k]:self.rows[k] + self.counts[k]] = z
        cmd, ok, _ = self.set.command(inputs.state, inputs.tof_mm, [a.max_angle_deg for a in self.apps], answered)
        m = slice(None) if self._all else self._mask
        roll_deg[m] = cmd[m, 0]
        wire_pitch_deg[m] = cmd[m, 1]
        z_m[m] = self._z_rows[m]
        valid[m] = ok[m] != 0
        np.cumsum(ok == 0, out=self._bad[1:])
        fallbacks = self._bad[self.rows + self.counts] - self._bad[self.rows]
        for k, a in enumerate(self.apps):
            if answered[k]:
                a.steps += 1
                a.fallbacks += int(fallbacks[k])
        return answered


def attach(target, c_dir, z_m: float | None = None, max_angle_deg: float = DEFAULT_MAX_ANGLE_DEG
           ) -> OnboardPolicyApp:
    """Run the C policy in DIR on board: target a simulated Firmware (`link.get_drone(uri).fw`: the
    app flies at once) or a simulated drone (`link.get_drone(uri)`, before a client connects: as
    flashed, its safegil parameters in the drone's table and the app off until safegil.enable = 1,
    as the firmware's)."""
    fw = getattr(target, "fw", target)
    flashed = hasattr(target, "install_app")
    app = OnboardPolicyApp(c_dir, fw.scene.flight_height_m if z_m is None else z_m, max_angle_deg,
                           enabled=not flashed)
    if flashed:
        target.install_app(app)
    else:
        fw.set_app(app)
    return app


class TorchPolicyApp(OnboardApp):
    name = "torch"

    def __init__(self, model, features, z_m: float, max_angle_deg: float = DEFAULT_MAX_ANGLE_DEG):
        self.model = model.eval()
        self.idx = source_index(features)
        self.memory = None      # the drones' ToF memory, started at the first step (as the C's)
        self.z_m = float(z_m)
        self.max_angle_deg = float(max_angle_deg)

    def step(self, inputs: AppInputs) -> AppCommand:
        n = np.asarray(inputs.state).reshape(-1, STATE_DIM).shape[0]
        if self.memory is None or self.memory.n != n:
            self.memory = ToFMemory(n)
        x = self.sources(inputs)[:, self.idx]
        threads = torch.get_num_threads()
        torch.set_num_threads(1)       # tiny batches: extra threads only spin (40x slower on a busy machine)
        try:
            with torch.no_grad():
                out = self.model(torch.from_numpy(np.ascontiguousarray(x))).numpy().astype(np.float64)
        finally:
            torch.set_num_threads(threads)
        valid = np.isfinite(out).all(1) & np.isfinite(x).all(1)
        cap = min(max(self.max_angle_deg, 0.0), MAX_TILT_DEG)
        out = np.where(valid[:, None], np.clip(np.nan_to_num(out), -cap, cap), 0.0)
        return AppCommand(out[:, 0], frames.wire_pitch(out[:, 1]), self.z_m, valid)

    def sources(self, inputs: AppInputs) -> np.ndarray:
        """The 20 sources (observation.SOURCES) of this step, the memory advanced; a diagnostic
        subclass may replace some (benchmarks/demo_inputs.py)."""
        return raw_from_log(inputs.state, inputs.tof_mm, self.memory)
