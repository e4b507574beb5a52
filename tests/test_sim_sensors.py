"""Sensors of the simulator against hand-computed geometry and seeded noise."""

import math

import numpy as np
import pytest

from crazy_safegil.course.frames import tof_zone_angles_rad
from crazy_safegil.course.geometry import clearance_m
from crazy_safegil.course.scene import Scene, load_scene
from crazy_safegil.sim import dynamics as dyn
from crazy_safegil.sim.dynamics import ROLL, DroneParams, X, Z
from crazy_safegil.sim.sensors import (
    Battery,
    FlowDeckEstimator,
    SensorNoise,
    tof_row_mm,
    zrange_mm,
)

W = math.radians(45.0) / 8  # zone width


def _scene(cyls, lo=(-10.0, -10.0), hi=(10.0, 10.0)):
    d = load_scene("empty").to_dict()
    d.update(arena_lo_m=list(lo), arena_hi_m=list(hi), start_lo_m=[-0.1, -0.1], start_hi_m=[0.1, 0.1],
             goal_lo_m=[4.0, -0.5], goal_hi_m=[4.5, 0.5],
             cylinders=[{"x_m": x, "y_m": y, "radius_m": r} for x, y, r in cyls])
    return Scene.from_dict(d, name="t")


def _ray_circle(gamma, d, r):
    """Distance along a ray at angle gamma from the direction to a circle's centre at distance d."""
    disc = r * r - (d * math.sin(gamma)) ** 2
    return d * math.cos(gamma) - math.sqrt(disc) if disc >= 0 else math.inf


def test_zone_layout():
    off = tof_zone_angles_rad()
    assert off[0] == pytest.approx(math.radians(22.5) - W / 2)  # zone 0 leftmost (+y, counter-clockwise)
    assert off[7] == pytest.approx(-math.radians(22.5) + W / 2)
    assert np.all(np.diff(off) < 0)


def test_tof_cylinder_ahead_hand_computed():
    sc = _scene([(1.0, 0.0, 0.2)])
    s = dyn.initial_state([[0.0, 0.0]], 0.5)
    row = tof_row_mm(s, sc)
    assert row.dtype == np.uint16 and row.shape == (1, 8)
    # zones 3 and 4 contain the centre direction: nearest point at 1.0 - 0.2 m
    assert row[0, 3] == 800 and row[0, 4] == 800
    # zones 2 and 5: nearest ray is their inner edge, one zone width off the centre direction
    e = _ray_circle(W, 1.0, 0.2)
    assert row[0, 2] == round(e * 1000) == row[0, 5]
    assert 800 < row[0, 2] < 900
    # zones 1, 6: edge at 2 W off: sin(11.25 deg) = 0.195 < 0.2 -> grazing hit
    e2 = _ray_circle(2 * W, 1.0, 0.2)
    assert row[0, 1] == round(e2 * 1000) == row[0, 6]
    # zones 0, 7: 3 W = 16.9 deg off: sin = 0.29 > 0.2 -> miss; the walls are 10 m away -> max
    assert row[0, 0] == 4000 and row[0, 7] == 4000


def test_tof_left_right_ordering_and_heading():
    sc = _scene([(1.0, 0.35, 0.1)])  # to the left (+y) of the nose
    row = tof_row_mm(dyn.initial_state([[0.0, 0.0]], 0.5), sc)[0]
    assert row[:4].min() < 4000 and np.all(row[4:] == 4000)
    sc = _scene([(0.0, 1.0, 0.2)])  # facing +y (yaw 90 deg) the same geometry as straight ahead
    row = tof_row_mm(dyn.initial_state([[0.0, 0.0]], 0.5, math.pi / 2), sc)[0]
    assert row[3] == 800 and row[4] == 800 and row[0] == 4000
    sc = _scene([(-1.0, 0.0, 0.2)])  # behind: unseen
    assert np.all(tof_row_mm(dyn.initial_state([[0.0, 0.0]], 0.5), sc) == 4000)


def test_tof_walls_and_nothing_in_range():
    sc = load_scene("empty")  # x up to 5.0 m
    s = dyn.initial_state([[3.0, 0.0], [0.0, 0.0]], 0.5)
    row = tof_row_mm(s, sc)
    # wall 2 m ahead: zones 3, 4 touch the normal; zone k's nearest ray is its inner edge
    for k in range(8):
        g = abs(tof_zone_angles_rad()[k]) - W / 2
        assert row[0, k] == round(2000 / math.cos(g))
    assert row[0, 3] == 2000 and row[0, 0] == round(2000 / math.cos(3 * W))
    # at the origin the front wall is 5 m away (beyond range); the outer edges of zones 0 and 7
    # (22.5 deg off the nose) reach the side walls 1.5 m away at 1.5 / sin(22.5 deg) = 3.92 m
    assert np.all(row[1, 1:7] == 4000)
    assert row[1, 0] == row[1, 7] == round(1500 / math.sin(math.radians(22.5)))
    assert np.all(tof_row_mm(s, _scene([])) == 4000)  # nothing within 4 m
    # facing the side wall 1.5 m away at yaw -90 deg
    s = dyn.initial_state([[0.0, 0.0]], 0.5, -math.pi / 2)
    assert tof_row_mm(s, sc)[0, 4] == 1500


def test_tof_noise_seeded():
    sc = load_scene("w22")
    s = dyn.initial_state(np.zeros((50, 2)), 0.5, np.linspace(-0.5, 0.5, 50))
    nz = SensorNoise()
    a = tof_row_mm(s, sc, nz, np.random.default_rng(3))
    b = tof_row_mm(s, sc, nz, np.random.default_rng(3))
    c = tof_row_mm(s, sc, nz, np.random.default_rng(4))
    exact = tof_row_mm(s, sc)
    assert np.array_equal(a, b) and not np.array_equal(a, c)
    valid = exact < 4000
    assert np.all(a[~valid] == 4000)
    diff = a[valid].astype(float) - exact[valid]
    assert 3 < diff.std() < 20


def test_zrange():
    s = dyn.initial_state([[0, 0], [0, 0], [0, 0], [0, 0]], [0.5, 0.5, 5.0, 0.0])
    s[1, ROLL] = 0.3
    r = zrange_mm(s)
    assert r.dtype == np.uint16
    assert r.tolist() == [500, round(500 / math.cos(0.3)), 4000, 0]
    rn = zrange_mm(s, SensorNoise(), np.random.default_rng(0))
    assert abs(int(rn[0]) - 500) < 20 and rn[2] == 4000


def test_estimator_exact_and_seeded_drift():
    s = dyn.initial_state(np.zeros((2000, 2)), 0.5)
    ex = FlowDeckEstimator(2000, SensorNoise.none(), 0)
    assert np.array_equal(ex.estimate(s, 0.01), s)
    nz = SensorNoise()
    a, b = FlowDeckEstimator(2000, nz, 5), FlowDeckEstimator(2000, nz, 5)
    for _ in range(100):  # 1 s
        ea, eb = a.estimate(s, 0.01), b.estimate(s, 0.01)
    assert np.array_equal(ea, eb)
    drift = ea[:, X] - s[:, X]
    assert drift.std() == pytest.approx(nz.pos_drift_m_per_sqrt_s * 1.0, rel=0.1)  # random walk: sigma sqrt(t)
    assert (ea[:, Z] - s[:, Z]).std() == pytest.approx(nz.zrange_noise_mm * 1e-3, rel=0.1)
    a.reset()
    assert np.all(a.drift_m == 0)


def test_battery():
    p = DroneParams()
    b = Battery(3, p)
    hover = p.hover_pwm()
    v0 = b.vbat_v(np.array([0.0, hover, 60000.0]))
    assert v0[0] == pytest.approx(4.2 - 0.12 * 0.08)
    assert v0[0] > v0[1] > v0[2] > 3.6  # sag with thrust
    assert b.current_a(hover) == pytest.approx(2.14, abs=0.01)
    for _ in range(400):  # 400 s of hover: nearly empty at ~7 min
        b.step(np.full(3, hover), 1.0)
    assert 0.0 < b.soc[0] < 0.15
    for _ in range(60):
        b.step(np.full(3, hover), 1.0)
    assert b.soc[0] == 0.0 and b.vbat_v(hover)[0] < 3.0


def _brute_row_mm(s, sc, m=401):
    """Dense sub-ray cast (m rays per zone, edges included): the reference for tof_row_mm."""
    out = np.zeros((s.shape[0], 8))
    (lx, ly), (hx, hy) = sc.arena_lo_m, sc.arena_hi_m
    for i, (px, py, yaw) in enumerate(s[:, [X, 1, 8]]):
        for k, o in enumerate(tof_zone_angles_rad()):
            th = yaw + o + np.linspace(-W / 2, W / 2, m)
            ux, uy = np.cos(th), np.sin(th)
            with np.errstate(divide="ignore"):
                tx = np.where(ux > 0, (hx - px) / ux, np.where(ux < 0, (lx - px) / ux, np.inf))
                ty = np.where(uy > 0, (hy - py) / uy, np.where(uy < 0, (ly - py) / uy, np.inf))
            t = np.minimum(tx, ty)
            for c in sc.cylinders:
                wx, wy = c.x_m - px, c.y_m - py
                b = ux * wx + uy * wy
                disc = b * b - (wx * wx + wy * wy - c.radius_m ** 2)
                tc = np.where((disc >= 0) & (b > 0), b - np.sqrt(np.maximum(disc, 0)), np.inf)
                t = np.minimum(t, tc)
            out[i, k] = min(t.min() * 1000, 4000)
    return out


@pytest.mark.parametrize("name", ["w22", "w23"])
def test_tof_exact_equals_dense_subrays(name):
    sc = load_scene(name)
    rng = np.random.default_rng(2)
    n = 60
    xy = np.column_stack((rng.uniform(-0.3, 4.8, n), rng.uniform(-1.3, 1.3, n)))
    s = dyn.initial_state(xy, 0.5, rng.uniform(-math.pi, math.pi, n))
    s = s[clearance_m(xy, sc, 0.0) > 0]  # outside the cylinders
    row = tof_row_mm(s, sc).astype(float)
    ref = _brute_row_mm(s, sc)
    assert np.all(np.abs(row - ref) <= 1.5), np.abs(row - ref).max()
    assert (row < 4000).mean() > 0.5
