"""The guidance runtime seen as Algorithm 1's value model, in the teleop app's units (deg).

Algorithm 1 (`crazy_safegil.collect.safegil`) asks a value model for
`value(x, dbar)` and `optimal_disturbance(x, dbar)` on states x = (x, y, vx, vy)
(m, m/s). Both come from one network evaluation per step: the adapter keeps the
last result, since Algorithm 1 asks for the two one after the other on the same
state. Non-finite input or network output gives zero disturbance and NaN value (counted by the runtime).
"""
from __future__ import annotations

import math
from array import array
from types import SimpleNamespace

import numpy as np

from crazy_safegil.course import frames
from crazy_safegil.guidance.runtime import GuidanceRuntime, push_gradient


class RuntimeValueModel:
    def __init__(self, runtime: GuidanceRuntime, safe_angle_deg: float | None = None):
        """safe_angle_deg: the lean of the safe control (`optimal_control`); default the guidance
        problem's command bound u_max_deg."""
        self.runtime = runtime
        self.levels = (0.0, runtime.dbar_max)
        # Algorithm 1 clips |d| to dbar x d_scale: here in degrees, the units of the pilot's command.
        self.system = SimpleNamespace(d_scale=(runtime.d_scale_deg, runtime.d_scale_deg))
        self.safe_angle_deg = float(runtime.meta["config"]["u_max_deg"] if safe_angle_deg is None else safe_angle_deg)
        self._key = None
        self._result = None

    def _evaluate(self, x, dbar):
        if np.size(x) == 4 and np.size(dbar) == 1:
            return self._evaluate_one(x, dbar)
        x = np.asarray(x, dtype=np.float32).reshape(-1, 4)
        b = np.broadcast_to(np.asarray(dbar, dtype=np.float32).reshape(-1), (x.shape[0],))
        key = (x.tobytes(), b.tobytes())
        if key != self._key:
            ok = np.isfinite(x).all(1) & np.isfinite(b)
            d = np.zeros((x.shape[0], 2), dtype=np.float32)
            v = np.full(x.shape[0], np.nan, dtype=np.float32)
            if ok.any():
                d[ok], v[ok] = self.runtime.disturbance_batch(x[ok], b[ok])
                # A network output that is not finite at this state: no disturbance, V unknown (NaN),
                # counted; the pilot's command is flown as it is.
                bad = ~(np.isfinite(d).all(1) & np.isfinite(v))
                d[bad], v[bad] = 0.0, np.nan
                self.runtime.invalid_inputs += int((bad & ok).sum())
            self.runtime.invalid_inputs += int((~ok).sum())
            self.runtime.clamped_inputs += int((ok & ((x < self.runtime.lo) | (x > self.runtime.hi)).any(1)).sum())
            self._key, self._result = key, (d, v)
        return self._result

    def _evaluate_one(self, x, dbar):
        """_evaluate of one state given as arrays: evaluate_one's floats as [1, 2] and [1] float32."""
        d_roll, d_pitch, v = self.evaluate_one(np.asarray(x, dtype=np.float32).reshape(4).tolist(),
                                               np.asarray(dbar, dtype=np.float32).item())
        return np.array([[d_roll, d_pitch]], dtype=np.float32), np.array([v], dtype=np.float32)

    def evaluate_one(self, x, dbar: float) -> tuple[float, float, float]:
        """(d_roll deg, d_pitch deg, V m) at one state x = (x, y, vx, vy) (m, m/s) and dbar, as Python
        floats rounded to float32: the numbers optimal_disturbance and value give for it (the 100 Hz
        loop's path, collect.safegil.guided_action_one; numpy's per-call cost on [1, n] arrays is
        several times the network's, see GuidanceRuntime.disturbance_one)."""
        # The network's float32 inputs, rounded as numpy's astype rounds (a C cast).
        inputs = array("f", (*x, dbar))
        key = inputs.tobytes()                 # bytes: a NaN state is the same state again
        if key == self._key:
            return self._result
        rt = self.runtime
        *state, b = inputs.tolist()
        d_roll = d_pitch = 0.0
        v = math.nan
        if all(math.isfinite(s) for s in (*state, b)):
            d_roll, d_pitch, v = rt.disturbance_one(*state, b)
            if not all(math.isfinite(s) for s in (d_roll, d_pitch, v)):
                d_roll = d_pitch = 0.0
                v = math.nan
                rt.invalid_inputs += 1
            rt.clamped_inputs += any(s < lo or s > hi for s, lo, hi in zip(state, rt.lo_list, rt.hi_list))
        else:
            rt.invalid_inputs += 1
        self._key = key
        self._result = tuple(array("f", (d_roll, d_pitch, v)).tolist())    # float32, as the array path stores them
        return self._result

    def optimal_disturbance(self, x, dbar):
        """[B, 2] (roll, pitch) in deg, cflib send_setpoint sense."""
        return self._evaluate(x, dbar)[0]

    def value(self, x, dbar):
        """[B] V in m."""
        return self._evaluate(x, dbar)[1]

    def optimal_control(self, x, dbar):
        """argmax_u <grad V, f>: the full lean (safe_angle_deg) away from failure, [B, 2] (roll, pitch)
        in deg, cflib send_setpoint sense; the safety filter's safe control."""
        rt = self.runtime
        x = np.asarray(x, dtype=np.float32).reshape(-1, 4)
        b = np.broadcast_to(np.asarray(dbar, dtype=np.float32).reshape(-1), (x.shape[0],))
        inputs = np.concatenate([np.clip(x, rt.lo, rt.hi), np.clip(b, 0.0, rt.dbar_max)[:, None]], 1)
        _, g = rt.evaluate(inputs)
        # Accelerate up the value gradient: the disturbance's rule (guidance.runtime) with the sign turned.
        push = push_gradient(g)
        roll, pitch = frames.lean_towards(np.sign(push[:, 0]), np.sign(push[:, 1]), self.safe_angle_deg)
        return np.stack([roll, pitch], 1)
