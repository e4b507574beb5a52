"""The exported C policy as the simulator's onboard app, and the controllers the batched evaluation flies.

`OnboardPolicyApp` plugs into `Firmware.set_app` (one drone: sim://, UDP): at 100 Hz it reads the
app inputs (stateEstimate in the firmware's log convention, the ToF row in mm), runs the C
`policy_command` (features -> forward -> cap -> validity) and returns (roll, wire pitch, z) for
the height-hold attitude setpoint, as firmware_policy/src/policy_app.c does on the drone. A
fallback (invalid input or output) returns level hover at the set height, as the app does.

`CController` / `TorchController` map batches (state_log [N, 9], tof_mm [N, 8]) to
(roll_deg, wire_pitch_deg, valid), for `evaluate.fly_batch`: the C one through the same
policy_command, the torch one through the numpy mirror of policy_features, so the two can be
compared trial by trial.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from crazy_safegil.export.host import CPolicy
from crazy_safegil.train.policy import raw_from_log, source_index

DEFAULT_MAX_ANGLE_DEG = 15.0


class OnboardPolicyApp:
    """The C policy flying a simulated Firmware. `enabled = False` hands control back to the radio."""

    def __init__(self, policy: CPolicy | str | Path, z_m: float, max_angle_deg: float = DEFAULT_MAX_ANGLE_DEG,
                 enabled: bool = True):
        self.policy = policy if isinstance(policy, CPolicy) else CPolicy(policy)
        self.z_m = float(z_m)
        self.max_angle_deg = float(max_angle_deg)
        self.enabled = enabled
        self.steps = 0
        self.fallbacks = 0
        self.last: dict | None = None

    def step(self, inputs):
        if not self.enabled:
            return None
        roll, wire_pitch, valid, out = self.policy.command(np.asarray(inputs.state, np.float32)[None],
                                                           np.asarray(inputs.tof_mm)[None], self.max_angle_deg)
        self.steps += 1
        ok = bool(valid[0])
        self.fallbacks += int(not ok)
        self.last = {"t_s": inputs.t_s, "roll_deg": float(roll[0]), "wire_pitch_deg": float(wire_pitch[0]),
                     "valid": ok, "out": out[0].tolist()}
        return float(roll[0]), float(wire_pitch[0]), self.z_m


def attach(fw, c_dir, z_m: float | None = None, max_angle_deg: float = DEFAULT_MAX_ANGLE_DEG) -> OnboardPolicyApp:
    """Run the C policy in DIR on board a simulated Firmware (e.g. `link.get_drone(uri).fw`)."""
    app = OnboardPolicyApp(c_dir, fw.scene.flight_height_m if z_m is None else z_m, max_angle_deg)
    fw.set_app(app)
    return app


class CController:
    name = "c"

    def __init__(self, policy: CPolicy | str | Path, max_angle_deg: float = DEFAULT_MAX_ANGLE_DEG):
        self.policy = policy if isinstance(policy, CPolicy) else CPolicy(policy)
        self.max_angle_deg = float(max_angle_deg)

    def __call__(self, state_log, tof_mm):
        roll, wp, valid, _ = self.policy.command(state_log, tof_mm, self.max_angle_deg)
        return roll.astype(np.float64), wp.astype(np.float64), valid


class TorchController:
    name = "torch"

    def __init__(self, model, features, max_angle_deg: float = DEFAULT_MAX_ANGLE_DEG):
        self.model = model.eval()
        self.idx = source_index(features)
        self.max_angle_deg = float(max_angle_deg)

    def __call__(self, state_log, tof_mm):
        x = raw_from_log(state_log, tof_mm)[:, self.idx]
        threads = torch.get_num_threads()
        torch.set_num_threads(1)       # tiny batches: extra threads only spin (40x slower on a busy machine)
        try:
            with torch.no_grad():
                out = self.model(torch.from_numpy(np.ascontiguousarray(x))).numpy().astype(np.float64)
        finally:
            torch.set_num_threads(threads)
        valid = np.isfinite(out).all(1) & np.isfinite(x).all(1)
        cap = min(max(self.max_angle_deg, 0.0), 30.0)
        out = np.where(valid[:, None], np.clip(np.nan_to_num(out), -cap, cap), 0.0)
        return out[:, 0], -out[:, 1], valid
