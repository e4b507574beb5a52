"""The ToF memory input (crazy_safegil.dataset.tofmemory): its geometry, its 4 s window, the offline
replay against the online one, the generated C against numpy, and what it shows the policy that the
ToF row alone does not (a cylinder beside the drone)."""
from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from crazy_safegil.course import frames
from crazy_safegil.course.scene import load_scene
from crazy_safegil.dataset import tofmemory as M
from crazy_safegil.dataset.observation import DEFAULT_FEATURES, raw_from_dataset, raw_from_log, source_index
from crazy_safegil.export.host import CPolicy
from crazy_safegil.export.writer import export_model
from crazy_safegil.sim.sensors import tof_row_mm
from crazy_safegil.train.policy import PolicyMLP

NONE = [4.0] * 8


def step(mem, x, y, yaw, tof):
    return mem.step(np.array([x]), np.array([y]), np.array([yaw]), np.array([tof], np.float32))[0]


def test_one_hit_gives_its_distance_and_direction_in_the_world_frame():
    a0 = frames.tof_zone_angles_rad()[0]
    assert a0 == pytest.approx(math.radians(45 / 2 - 45 / 16))            # d0 leftmost
    for yaw in (0.0, 90.0, -135.0, 720.0 + 30.0):
        mem = M.ToFMemory()
        got = step(mem, 1.0, -2.0, yaw, [1.5] + NONE[1:])
        a = math.radians(yaw) + a0
        assert got == pytest.approx([1.5, math.cos(a), math.sin(a)], abs=1e-5)
    assert step(M.ToFMemory(), 0.0, 0.0, 0.0, NONE).tolist() == list(M.NOTHING)


def test_a_hit_stays_where_it_was_seen_for_the_memory_s_and_only_sampled_rows_are_kept():
    mem = M.ToFMemory()
    step(mem, 0.0, 0.0, 0.0, [4.0] * 3 + [1.0, 1.0] + [4.0] * 3)      # two centre zones see ~1 m ahead
    span = M.SLOTS * M.SAMPLE_EVERY
    for k in range(1, span):
        got = step(mem, 0.0, 0.5 * k / span, 0.0, NONE)                 # sliding sideways, seeing nothing
    hit = np.array([math.cos(frames.tof_zone_angles_rad()[3]), math.sin(frames.tof_zone_angles_rad()[3])])
    y = 0.5 * (span - 1) / span
    assert got[0] == pytest.approx(np.hypot(hit[0], hit[1] - y), abs=1e-5)   # the nearer of the two hits
    assert got[2] < 0                                                    # the hit is now behind-left... to -y
    assert step(mem, 0.0, 0.5, 0.0, NONE).tolist() == list(M.NOTHING)   # step SLOTS x SAMPLE_EVERY overwrites slot 0
    mem = M.ToFMemory()
    step(mem, 0.0, 0.0, 0.0, NONE)
    assert step(mem, 0.0, 0.0, 0.0, [1.0] * 8).tolist() == list(M.NOTHING)   # step 1 is not sampled


def test_a_non_finite_state_gives_nan_inputs_and_stores_nothing():
    mem = M.ToFMemory()
    assert np.isnan(step(mem, np.nan, 0.0, 0.0, [1.0] * 8)).all()
    for _ in range(M.SAMPLE_EVERY - 1):
        step(mem, 0.0, 0.0, 0.0, NONE)
    assert step(mem, 0.0, 0.0, 0.0, NONE).tolist() == list(M.NOTHING)
    assert np.isnan(step(M.ToFMemory(), 0.0, 0.0, np.inf, [1.0] * 8)).all()


def _random_flights(rng, t, n):
    """State logs [t, n, 9] (deg, log pitch) and ToF rows [t, n, 8] (mm) of wandering drones."""
    state = np.zeros((t, n, 9), np.float32)
    state[..., frames.X] = np.cumsum(rng.normal(0.007, 0.004, (t, n)), 0)
    state[..., frames.Y] = np.cumsum(rng.normal(0.0, 0.004, (t, n)), 0)
    state[..., frames.YAW] = rng.uniform(-180, 180, n)[None] + np.cumsum(rng.normal(0, 0.5, (t, n)), 0)
    tof = rng.integers(1, 4600, (t, n, 8)).astype(np.float64)
    tof[rng.random((t, n, 8)) < 0.4] = 4000
    return state, tof


def test_the_offline_replay_of_an_episode_is_the_online_memory():
    rng = np.random.default_rng(3)
    t, n = 450, 4
    state, tof = _random_flights(rng, t, n)
    mem = M.ToFMemory(n)
    online = np.stack([raw_from_log(state[k], tof[k], mem)[:, 17:] for k in range(t)], 1)      # [n, t, 3]
    ds_state = state.transpose(1, 0, 2).reshape(-1, 9).copy()
    ds_state[:, frames.PITCH] = frames.user_pitch(ds_state[:, frames.PITCH])
    ds_tof = (np.minimum(tof, 4000) * np.float32(0.001)).astype(np.float32).transpose(1, 0, 2).reshape(-1, 8)
    offline = raw_from_dataset(ds_state, ds_tof, np.repeat(np.arange(n), t))[:, 17:]
    np.testing.assert_allclose(offline, online.reshape(-1, 3), atol=1e-5)
    assert (online[..., 0] < 4.0).mean() > 0.5 and np.unique(online[..., 0]).size > 100


def test_the_offline_replay_forgets_a_hit_when_the_online_memory_does():
    """Issue 30: an offline replay that never forgot a hit passed the suite (in the random flights
    above a newer hit is always nearer). One hit at the first step, then nothing in range: both
    memories show it through step SLOTS x SAMPLE_EVERY - 1 (MEMORY_S less one step) and forget it
    at the next, in each of two episodes replayed together."""
    span = M.SLOTS * M.SAMPLE_EVERY
    assert span * 0.01 == pytest.approx(M.MEMORY_S) == pytest.approx(4.0)
    t = span + 3 * M.SAMPLE_EVERY
    x, y, yaw = np.zeros(t), np.linspace(0.0, 0.3, t), np.zeros(t)      # drifting sideways, facing +x
    tof = np.full((t, 8), 4.0, np.float32)
    tof[0, 3:5] = 1.0                                                    # seen once, at step 0
    mem = M.ToFMemory()
    online = np.stack([step(mem, x[k], y[k], yaw[k], tof[k]) for k in range(t)])
    offline = M.episode_features(x, y, yaw, tof)
    np.testing.assert_allclose(offline, online, atol=1e-6)
    assert (offline[:span, 0] < 1.2).all(), "the hit was forgotten early"
    assert (offline[span:] == np.array(M.NOTHING, np.float32)).all(), "the hit outlived the memory time"
    two = M.episodes_features(np.tile(x, 2), np.tile(y, 2), np.tile(yaw, 2), np.tile(tof, (2, 1)),
                              np.repeat([7, 8], t))
    np.testing.assert_allclose(two, np.tile(online, (2, 1)), atol=1e-6)


def test_the_generated_c_computes_the_same_inputs(tmp_path):
    torch.manual_seed(0)
    export_model(PolicyMLP(len(DEFAULT_FEATURES), (16, 16)).eval(), DEFAULT_FEATURES, None, tmp_path / "c")
    c = CPolicy(tmp_path / "c")
    rng = np.random.default_rng(5)
    t, n = 260, 6
    state, tof = _random_flights(rng, t, n)
    state[100, 2, frames.Y] = np.nan                    # one bad estimate: NaN inputs, its slot emptied
    idx = source_index(DEFAULT_FEATURES)
    mem = M.ToFMemory(n)
    worst, moved = 0.0, 0.0
    for k in range(t):
        feats = raw_from_log(state[k], tof[k], mem)[:, idx]
        _, _, valid, out = c.command(state[k], tof[k], 15.0)
        assert valid.tolist() == np.isfinite(feats).all(1).tolist()
        ok = valid
        worst = max(worst, float(np.abs(out[ok] - c.forward(feats[ok])).max()))
        blind = feats.copy()
        blind[:, -3:] = M.NOTHING
        moved = max(moved, float(np.abs(out[ok] - c.forward(blind[ok])).max()))
    assert worst < 1e-4 and moved > 0.1                 # the same inputs, and the memory ones matter
    c.reset(n)                                          # a new flight: the memory starts empty again
    _, _, _, first = c.command(state[0], np.full((n, 8), 4000), 15.0)
    blind = raw_from_log(state[0], np.full((n, 8), 4000), M.ToFMemory(n))[:, idx]
    np.testing.assert_allclose(first, c.forward(blind), atol=1e-5)


def test_a_policy_that_does_not_read_the_memory_leaves_it_out_of_its_c(tmp_path, arm_gcc):
    from crazy_safegil.export.cross import cross_compile

    tof_only = ("y", "vx", "vy") + tuple(f"d{k}" for k in range(8))
    torch.manual_seed(1)
    for name, feats in (("mem", DEFAULT_FEATURES), ("tof", tof_only)):
        export_model(PolicyMLP(len(feats), (16, 16)).eval(), feats, None, tmp_path / name)
    assert "#define POLICY_USES_MEMORY 1" in (tmp_path / "mem" / "policy.h").read_text()
    assert "#define POLICY_USES_MEMORY 0" in (tmp_path / "tof" / "policy.h").read_text()
    c = CPolicy(tmp_path / "tof")                       # builds with -Wall -Wextra -Werror: nothing unused
    state, tof = _random_flights(np.random.default_rng(7), 30, 4)
    idx = source_index(tof_only)
    for k in range(30):
        _, _, valid, out = c.command(state[k], tof[k], 15.0)
        feats = raw_from_log(state[k], tof[k])[:, idx]
        assert valid.all()
        np.testing.assert_allclose(out, c.forward(feats), atol=1e-5)
    # The memory step's code (scan, sin/cos, sqrt, zone tables) is gone from the Cortex-M4 image.
    sizes = {n: cross_compile(tmp_path / n, tmp_path / f"arm-{n}")["flash_bytes"] for n in ("mem", "tof")}
    assert sizes["mem"] - sizes["tof"] > 500


def test_the_memory_shows_the_cylinder_beside_the_drone_that_the_row_no_longer_sees():
    scene = load_scene("w22c")                          # cylinders at (1.8, +-0.47), r 0.165 m
    cyl = np.array([[c.x_m, c.y_m] for c in scene.cylinders])
    mem = M.ToFMemory()
    got = None
    for k in range(120):                                # 0.5 m/s along y = -0.1 from x = 1.2 to 1.8
        s = np.zeros((1, 9))
        s[0, [frames.X, frames.Y, frames.Z]] = [1.2 + 0.005 * k, -0.1, 0.5]
        tof = tof_row_mm(s, scene) / 1000.0
        got = mem.step(s[:, frames.X], s[:, frames.Y], s[:, frames.YAW], tof)[0]
    assert tof[0].min() > 0.7                            # at x = 1.8 the row sees only the next row, ahead
    clearance = np.hypot(*(cyl - [1.795, -0.1]).T).min() - 0.165
    assert clearance - 0.03 < got[0] < clearance + 0.03  # the nearest remembered hit: that close
    assert got[2] < -0.8                                 # ... on the lower cylinder, beside the drone (-y)


def test_the_direction_aims_at_the_hits_around_the_nearest_one_and_no_farther():
    """seen_ux, seen_uy: the unit vector to the sum of the kept hits within CLUSTER_M of the nearest
    (one obstacle's seen face); hits of an obstacle beyond it do not turn it."""
    a = frames.tof_zone_angles_rad()
    r = 1.0
    row = [4.0] * 8
    row[2], row[3] = r, r                                # two zones on one obstacle, 1 m off
    row[7] = r + 0.05                                    # the rightmost zone: another obstacle
    got = step(M.ToFMemory(), 0.0, 0.0, 0.0, row)
    pts = r * np.stack([np.cos(a[[2, 3]]), np.sin(a[[2, 3]])], 1)
    far = (r + 0.05) * np.array([np.cos(a[7]), np.sin(a[7])])
    assert np.hypot(*(pts[0] - far)) > M.CLUSTER_M > np.hypot(*(pts[0] - pts[1]))
    aim = pts.sum(0) / np.hypot(*pts.sum(0))
    assert got == pytest.approx([r, aim[0], aim[1]], abs=1e-5)
    # the nearest hit's own direction would differ: zone 2 and 3 are 5.6 deg apart
    assert math.degrees(math.acos(float(np.clip(aim @ pts[0] / r, -1, 1)))) > 2.0
    # once the obstacle is behind the drone, the sum of its face turns backward
    mem = M.ToFMemory()
    step(mem, 0.0, 0.0, 0.0, row)
    for _ in range(M.SAMPLE_EVERY):
        got = step(mem, 1.0, 0.4, 0.0, [4.0] * 8)         # now beside-past the obstacle, seeing nothing
    assert got[1] < 0 and got[2] < 0
