"""Rigid body, inner loops, firmware control laws and collisions of the simulator (analytic checks)."""

import math
from dataclasses import replace

import numpy as np
import pytest

from crazy_safegil.course.geometry import CEILING, CYLINDER, FLOOR, NONE, WALL, clearance_m, collisions, in_goal
from crazy_safegil.course.scene import load_scene
from crazy_safegil.sim import dynamics as dyn
from crazy_safegil.sim.control import HeightHoldGains, HoverVelocityGains, height_hold, hover_velocity
from crazy_safegil.sim.dynamics import PITCH, ROLL, VX, VY, VZ, YAW, DroneParams, X, Y, Z

P = DroneParams()
G = P.gravity_m_s2
DT = 0.002


def _pwm_for_force(p, force_n):
    f = force_n / p.n_motors - p.thrust_c
    return (-p.thrust_b + math.sqrt(p.thrust_b ** 2 + 4 * p.thrust_a * f)) / (2 * p.thrust_a)


def _run(state, roll, pitch, yawrate, thrust, p, steps, dt=DT):
    a = lambda v: np.full(state.shape[0], float(v))  # noqa: E731
    for _ in range(steps):
        state = dyn.step(state, a(roll), a(pitch), a(yawrate), a(thrust), p, dt)
    return state


def test_params_sane():
    assert 0.032 <= P.mass_kg <= 0.034
    assert 35000 < P.hover_pwm() < 48000
    assert float(P.thrust_n(P.hover_pwm())) == pytest.approx(P.mass_kg * G, rel=1e-12)
    assert float(P.thrust_n(0)) == 0.0
    assert 1.4 < float(P.thrust_n(60000)) / (P.mass_kg * G) < 2.2


def test_hover_equilibrium():
    s = dyn.initial_state([[0.0, 0.0]], 0.5)
    s = _run(s, 0, 0, 0, P.hover_pwm(), P, 1000)  # 2 s
    assert abs(s[0, Z] - 0.5) < 1e-9 and abs(s[0, VZ]) < 1e-9
    assert np.all(s[0, [X, Y, VX, VY, ROLL, PITCH, YAW]] == 0.0)


def test_free_fall_semi_implicit_euler():
    p = replace(P, drag_z_n_per_m_s=0.0)
    s = dyn.initial_state([[0.0, 0.0]], 2.0)
    n = 250  # 0.5 s
    s = _run(s, 0, 0, 0, 0.0, p, n)
    assert s[0, VZ] == pytest.approx(-G * n * DT, rel=1e-12)
    assert s[0, Z] == pytest.approx(2.0 - G * DT * DT * n * (n + 1) / 2, rel=1e-12)  # ~ 2 - g t^2 / 2
    assert s[0, Z] == pytest.approx(2.0 - 0.5 * G * 0.5 ** 2, abs=0.01)


@pytest.mark.parametrize("yaw", [0.0, 0.7, math.pi / 2])
def test_sign_conventions_and_tan_relation(yaw):
    p = replace(P, drag_xy_n_per_m_s=0.0, drag_z_n_per_m_s=0.0)
    ang = 0.2
    for roll, pitch in ((0.0, ang), (ang, 0.0)):
        s = dyn.initial_state([[0.0, 0.0]], 1.0, yaw)
        s[0, ROLL], s[0, PITCH] = roll, pitch  # attitude already at the setpoint: no transient
        thrust = _pwm_for_force(p, p.mass_kg * G / (math.cos(roll) * math.cos(pitch)))
        t = 0.5
        s = _run(s, roll, pitch, 0.0, thrust, p, int(t / DT))
        assert abs(s[0, VZ]) < 1e-6
        vfwd = math.cos(yaw) * s[0, VX] + math.sin(yaw) * s[0, VY]
        vleft = -math.sin(yaw) * s[0, VX] + math.cos(yaw) * s[0, VY]
        if pitch:  # positive pitch -> forward, vx' = g tan(pitch)
            assert vfwd / t == pytest.approx(G * math.tan(pitch), rel=1e-6)
            assert abs(vleft) < 1e-9
        else:  # positive roll -> -y (body), vy' = -g tan(roll)
            assert vleft / t == pytest.approx(-G * math.tan(roll), rel=1e-6)
            assert abs(vfwd) < 1e-9


def test_first_order_attitude_and_limits():
    s = dyn.initial_state([[0.0, 0.0]], 1.0)
    n_tau = int(round(P.tau_att_s / DT))
    s1 = _run(s, 0.1, -0.05, 0.0, P.hover_pwm(), P, n_tau)
    frac = 1 - math.exp(-n_tau * DT / P.tau_att_s)     # the exact discrete lag: tau need not be n DT
    assert s1[0, ROLL] == pytest.approx(0.1 * frac, rel=1e-9)
    assert s1[0, PITCH] == pytest.approx(-0.05 * frac, rel=1e-9)
    # beyond the tilt limit, 16 tau, from high enough not to reach the floor tilted meanwhile
    s2 = _run(dyn.initial_state([[0.0, 0.0]], 5.0), 1.0, -1.0, 0.0, P.hover_pwm(), P, 1000)
    assert s2[0, ROLL] == pytest.approx(P.max_tilt_rad, abs=1e-5)
    assert s2[0, PITCH] == pytest.approx(-P.max_tilt_rad, abs=1e-5)
    assert s2[0, ROLL] <= P.max_tilt_rad
    slow = replace(P, max_tilt_rate_rad_s=1.0)
    s3 = _run(s, 0.3, 0.0, 0.0, P.hover_pwm(), slow, 10)
    assert s3[0, ROLL] == pytest.approx(10 * DT * 1.0)
    s4 = _run(s, 0, 0, 1.0, P.hover_pwm(), P, 500)  # yaw follows the rate, wrapped to [-pi, pi)
    assert s4[0, YAW] == pytest.approx(1.0)
    s5 = _run(s, 0, 0, 4.0, P.hover_pwm(), P, 500)
    assert s5[0, YAW] == pytest.approx(4.0 - 2 * math.pi)


def test_floor_rest_landing_and_impact():
    s = dyn.initial_state([[0.3, 0.2]], 0.0)
    r = _run(s, 0.2, 0.2, 0.0, 20000.0, P, 200)  # below hover: stays put
    assert np.all(r[0, [Z, VX, VY, VZ, ROLL, PITCH]] == 0.0) and r[0, X] == 0.3 and r[0, Y] == 0.2
    assert collisions(r, load_scene("empty"), P.radius_m)[0] == NONE
    up = _run(s, 0.0, 0.0, 0.0, 50000.0, P, 100)  # takes off
    assert up[0, Z] > 0.05
    slow = dyn.initial_state([[0.0, 0.0]], 0.001)
    slow[0, VZ] = -0.5
    land = _run(slow, 0, 0, 0, 0.0, P, 5)
    assert land[0, Z] == 0.0 and land[0, VZ] == 0.0
    assert collisions(land, load_scene("empty"), P.radius_m)[0] == NONE
    hard = dyn.initial_state([[0.0, 0.0]], 0.001)
    hard[0, VZ] = -2.0
    hit = _run(hard, 0, 0, 0, 0.0, P, 1)
    assert hit[0, Z] == 0.0 and hit[0, VZ] < -1.0
    assert collisions(hit, load_scene("empty"), P.radius_m)[0] == FLOOR


def _random_states(rng, n):
    s = np.zeros((n, 9))
    s[:, X:Y + 1] = rng.uniform(-1, 3, (n, 2))
    s[:, Z] = np.where(rng.random(n) < 0.3, rng.choice([0.0, 1e-4, 2e-3], n), rng.uniform(0, 1.5, n))
    s[:, VX:VZ + 1] = rng.normal(0, 1.0, (n, 3))
    s[:, ROLL:PITCH + 1] = rng.uniform(-1.0, 1.0, (n, 2))
    s[:, YAW] = rng.uniform(-4, 4, n)
    cmd = (rng.uniform(-0.8, 0.8, n), rng.uniform(-0.8, 0.8, n), rng.uniform(-5, 5, n),
           np.where(rng.random(n) < 0.2, 0.0, rng.uniform(-1000, 70000, n)))
    return s, cmd


def test_fast_path_n1_identical_to_batched_path():
    rng = np.random.default_rng(7)
    for dt in (0.001, 0.002):
        s, (r, p, yr, th) = _random_states(rng, 400)
        for it in range(3):
            batch = dyn.step(s, r, p, yr, th, P, dt)
            single = np.concatenate([dyn.step(s[i:i + 1], r[i:i + 1], p[i:i + 1], yr[i:i + 1], th[i:i + 1], P, dt)
                                     for i in range(s.shape[0])])
            assert np.array_equal(batch, single), np.argwhere(batch != single)[:5]
            # also the batched path taken with a batch of one
            one = dyn._step_n(s[3:4], r[3:4], p[3:4], yr[3:4], th[3:4], P, dt)
            assert np.array_equal(one, single[3:4])
            s = batch


def test_step_is_pure_at_n1():
    """The step returns a new state and leaves its input alone (its speed is measured by
    benchmarks/sim_lockstep.py, not here: a timed test fails on a loaded machine)."""
    s = dyn.initial_state([[0.0, 0.0]], 0.5)
    keep = s.copy()
    a = np.zeros(1)
    th = np.array([P.hover_pwm()])
    out = dyn.step(s, a, a, a, th, P, DT)
    assert np.array_equal(s, keep) and out is not s


def test_height_hold_reaches_target_without_steady_state_error():
    for base in (HeightHoldGains().thrust_base, HeightHoldGains().thrust_base - 4000.0):
        g = replace(HeightHoldGains(), thrust_base=base)
        s = dyn.initial_state([[0.0, 0.0], [0.0, 1.0]], [0.3, 0.9])
        integ = np.zeros(2)
        zt = np.array([0.5, 0.5])
        for _ in range(2000):  # 20 s (the vz integrator unwinds with a ~2 s time constant, as in the firmware)
            thrust, integ = height_hold(s[:, Z], s[:, VZ], zt, integ, g, 0.01)
            for _ in range(5):
                s = dyn.step(s, np.zeros(2), np.zeros(2), np.zeros(2), thrust, P, DT)
        assert np.all(np.abs(s[:, Z] - 0.5) < 1e-4), s[:, Z]
        assert np.all(np.abs(s[:, VZ]) < 1e-4)
        assert np.all(thrust == pytest.approx(P.hover_pwm(), rel=1e-3))


def test_height_hold_limits():
    g = HeightHoldGains()
    th, integ = height_hold(np.array([0.0]), np.array([1.0]), np.array([5.0]), np.zeros(1), g, 0.01)
    # vz setpoint clipped to vz_max = 1.1 (the firmware's 1 m/s x 1.1): err = 0.1,
    # out = kp_vz * 0.1 + ki_vz * 0.001
    assert th[0] == pytest.approx(g.thrust_base + g.thrust_scale * (g.kp_vz * 0.1 + g.ki_vz * 0.001))
    assert integ[0] == pytest.approx(0.001)
    th, _ = height_hold(np.array([0.0]), np.array([-10.0]), np.array([5.0]), np.zeros(1), g, 0.01)
    assert th[0] == g.thrust_max
    th, _ = height_hold(np.array([5.0]), np.array([10.0]), np.array([0.0]), np.zeros(1), g, 0.01)
    assert th[0] == g.thrust_min


def test_hover_velocity_signs_and_tracking():
    gv = HoverVelocityGains()
    roll, pitch, _ = hover_velocity(np.zeros(2), np.zeros(2), np.array([0.5, 0.0]), np.array([0.0, 0.5]),
                                    np.zeros((2, 2)), gv, 0.01)
    assert pitch[0] > 0 and roll[0] == 0  # forward velocity wanted -> positive pitch
    assert roll[1] < 0 and pitch[1] == 0  # leftward (+y) wanted -> negative roll
    g = HeightHoldGains()
    for yaw in (0.0, 1.2):
        s = dyn.initial_state([[0.0, 0.0]], 0.5, yaw)
        ih, ixy = np.zeros(1), np.zeros((1, 2))
        for _ in range(500):
            vbx, vby = dyn.world_to_body_xy(s[:, VX], s[:, VY], s[:, YAW])
            r, p, ixy = hover_velocity(vbx, vby, np.array([0.4]), np.array([-0.2]), ixy, gv, 0.01)
            th, ih = height_hold(s[:, Z], s[:, VZ], np.array([0.5]), ih, g, 0.01)
            for _ in range(5):
                s = dyn.step(s, r, p, np.zeros(1), th, P, DT)
        vbx, vby = dyn.world_to_body_xy(s[:, VX], s[:, VY], s[:, YAW])
        # drag leaves a few cm/s that the small firmware-like ki removes slowly
        assert vbx[0] == pytest.approx(0.4, abs=0.03) and vby[0] == pytest.approx(-0.2, abs=0.03)


def test_collisions_each_kind():
    sc = load_scene("w11")
    c = sc.cylinders[0]
    rad = P.radius_m
    s = dyn.initial_state([[c.x_m - c.radius_m - rad + 0.01, c.y_m],   # touching the cylinder
                           [c.x_m - c.radius_m - rad - 0.01, c.y_m],   # just clear
                           [sc.arena_hi_m[0] - 0.02, 0.0],             # wall
                           [0.0, sc.arena_lo_m[1] + 0.03],             # wall
                           [0.0, 0.0], [0.0, 0.0], [0.0, 0.0], [0.5, 0.0]], 0.5)
    s[4, Z] = sc.ceiling_m - 0.01  # ceiling
    s[5, Z], s[5, VZ] = 0.0, -1.5  # floor impact, fast
    s[6, Z], s[6, ROLL] = 0.0, math.radians(50)  # floor touch, tilted
    s[7, Z] = 0.0  # resting
    codes = collisions(s, sc, rad)
    assert codes.dtype == np.int8
    assert codes.tolist() == [CYLINDER, NONE, WALL, WALL, CEILING, FLOOR, FLOOR, NONE]


def test_clearance_and_goal():
    sc = load_scene("w11")
    c0, c1 = sc.cylinders
    xy = np.array([[c0.x_m - 1.0, c0.y_m], [c0.x_m, c0.y_m + c0.radius_m + 0.5]])
    cl = clearance_m(xy, sc, 0.06)
    assert cl[0] == pytest.approx(1.0 - c0.radius_m - 0.06)
    d1 = math.hypot(xy[1, 0] - c1.x_m, xy[1, 1] - c1.y_m) - c1.radius_m
    assert cl[1] == pytest.approx(min(0.5, d1) - 0.06)
    assert np.all(np.isinf(clearance_m(xy, load_scene("empty"), 0.06)))
    g = in_goal(np.array([[4.0, 0.0], [3.0, 0.0], [sc.goal_hi_m[0], sc.goal_lo_m[1]]]), sc)
    assert g.tolist() == [True, False, True]


def test_collisions_fast_path_n1_identical():
    rng = np.random.default_rng(11)
    for name in ("empty", "w11", "w23"):
        sc = load_scene(name)
        s, _ = _random_states(rng, 3000)
        s[:, X] = rng.uniform(-0.7, 5.2, 3000)
        s[:, Y] = rng.uniform(-1.7, 1.7, 3000)
        s[:, Z] = np.where(rng.random(3000) < 0.3, 0.0, rng.uniform(-0.1, 2.1, 3000))
        batch = collisions(s, sc, P.radius_m)
        single = np.concatenate([collisions(s[i:i + 1], sc, P.radius_m) for i in range(3000)])
        assert single.dtype == np.int8 and np.array_equal(batch, single)
        assert set(np.unique(batch)) >= ({0, 2, 3, 4} | ({1} if sc.cylinders else set()))


def test_each_reboot_sets_the_drone_down_elsewhere_in_the_start_box():
    from crazy_safegil.sim.firmware import Firmware

    scene = load_scene("w22")

    def starts(seed):
        fw = Firmware(scene, seed=seed)
        out = [tuple(fw.state_values[:2])]
        for _ in range(4):
            fw.reset(keep_time=True)
            out.append(tuple(fw.state_values[:2]))
        return out

    a = starts(3)
    assert a == starts(3)                               # the same session again
    assert len(set(a)) == len(a)                        # every boot somewhere else
    lo, hi = np.array(scene.start_lo_m), np.array(scene.start_hi_m)
    assert all(((lo <= p) & (p <= hi)).all() for p in np.array(a))
    fw = Firmware(scene, seed=3)
    fw.reset(keep_time=True)
    fw.reset(seed=3)                                    # a new seed is a new drone: its first boot
    assert tuple(fw.state_values[:2]) == a[0]
