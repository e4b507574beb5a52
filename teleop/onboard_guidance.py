"""SAFE-GIL's disturbance computed by the drone itself (the app's on-board guidance,
firmware_policy/src/guide_app.c, or its simulation, crazy_safegil.guidance.onboard), seen as
Algorithm 1's disturbance source: the host sends the pilot's command and records the d*, dbar and
V the drone logged (`safeguide` log group), so a recording has the same columns as one with the
host's guidance.

Before flying, the drone's firmware must carry on-board guidance for this course and this input
layout (read-only parameters safeguide.scene and safeguide.layout); otherwise one UserError says
so. `set_enabled` switches safeguide.enable, only on a change (a parameter write per change, none
per step); the app keeps it on only while flying an episode with guidance on.
"""
from __future__ import annotations

import math

import numpy as np

from crazy_safegil.errors import UserError
from crazy_safegil.guidance.onboard import GROUP, scene_id, state_layout_id

LOG_VARS = tuple(f"{GROUP}.{n}" for n in ("dRoll", "dPitch", "dbar", "value"))


def check_drone_guidance(cf, scene, timeout_s: float = 5.0) -> tuple[int, int]:
    """The (scene id, input layout id) of the guidance the connected drone carries, read from its
    parameters safeguide.scene and safeguide.layout; UserError when it has none, or one made for
    another course than `scene` or another input layout than this version's."""
    toc = cf.param.toc.toc
    if GROUP not in toc or not {"enable", "dmax", "seed", "scene", "layout"} <= set(toc[GROUP]):
        raise UserError("the drone's firmware has no on-board guidance (no safeguide parameters): build it with "
                        "`tools/build_firmware.sh CRAZYFLIE_BASE POLICY_C GUIDANCE_C` and flash it")
    got_scene, got_layout = (int(cf.param.get_value(f"{GROUP}.{n}", timeout=timeout_s)) for n in ("scene", "layout"))
    want = scene_id(scene.content_hash())
    if got_scene != want:
        raise UserError(f"the drone's on-board guidance was built for another course (safeguide.scene "
                        f"0x{got_scene:08x}, '{scene.name}' is 0x{want:08x}): export and flash the guidance of "
                        f"'{scene.name}'")
    if got_layout != state_layout_id():
        raise UserError(f"the drone's on-board guidance reads another input layout (0x{got_layout:08x}, this "
                        f"version's is 0x{state_layout_id():08x}): re-export and flash it")
    return got_scene, got_layout


class DroneGuidance:
    """The drone's own guidance as a `collect.safegil.DisturbanceSource` (d in deg, user sense)."""

    name = "safegil-onboard"
    LOG_VARS = LOG_VARS

    def __init__(self, cf, scene, dmax: float, dbar_max: float, seed: int = 1):
        check_drone_guidance(cf, scene)
        if not 0.0 <= dmax <= dbar_max:
            raise UserError(f"--dmax {dmax} is outside [0, {dbar_max:g}] of the on-board guidance")
        self.cf = cf
        self.dmax = float(dmax)
        cf.param.set_value(f"{GROUP}.dmax", self.dmax)
        cf.param.set_value(f"{GROUP}.seed", int(seed) & 0xFFFFFFFF)
        self.enabled = None
        self.set_enabled(False)
        self.telemetry = None            # the app's Telemetry, which logs LOG_VARS

    def set_enabled(self, on: bool) -> None:
        if on != self.enabled:
            self.cf.param.set_value(f"{GROUP}.enable", int(on))
            self.enabled = on

    def sample(self, x, action, rng):
        """(d [1, 2], dbar [1], V [1]) as the drone logged them last; nothing (d = 0) when not finite."""
        obs = self.telemetry.snapshot() if self.telemetry is not None else {}
        d = np.array([[obs.get(LOG_VARS[0], 0.0), obs.get(LOG_VARS[1], 0.0)]], dtype=np.float64)
        dbar = np.array([obs.get(LOG_VARS[2], 0.0)], dtype=np.float64)
        v = np.array([obs.get(LOG_VARS[3], math.nan)], dtype=np.float64)
        if not (np.isfinite(d).all() and np.isfinite(dbar).all()):
            d[:], dbar[:] = 0.0, 0.0
        return np.repeat(d, x.shape[0], 0), np.repeat(dbar, x.shape[0]), np.repeat(v, x.shape[0])


QUANTILES = (0.05, 0.25, 0.5, 0.75, 0.95)


def ks_statistic(a, b) -> float:
    """Two-sample Kolmogorov-Smirnov statistic: the largest gap between the empirical CDFs of a and b."""
    a, b = np.sort(np.asarray(a, np.float64)), np.sort(np.asarray(b, np.float64))
    pooled = np.concatenate([a, b])
    return float(np.abs(np.searchsorted(a, pooled, "right") / a.size - np.searchsorted(b, pooled, "right") / b.size)
                 .max())


def compare_recorded_values(on_board, host) -> dict:
    """V (m) recorded by two datasets (the drone's own guidance vs the host's): sizes, quantiles of each,
    the two-sample KS statistic and its 5 % critical value (1.36 sqrt((n + m) / (n m)))."""
    from crazy_safegil.dataset import store

    v = [store.column(store.read_frames(d), "guidance.value").reshape(-1) for d in (on_board, host)]
    v = [x[np.isfinite(x)] for x in v]
    n, m = (x.size for x in v)
    return {"frames": [n, m], "quantiles": list(QUANTILES),
            "on_board_m": np.quantile(v[0], QUANTILES).tolist(), "host_m": np.quantile(v[1], QUANTILES).tolist(),
            "ks": ks_statistic(*v), "ks_critical_5pct": 1.36 * math.sqrt((n + m) / (n * m))}
