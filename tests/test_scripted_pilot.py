"""The scripted pilot's route knowledge: the per-cell carrot table is the steepest-descent walk."""
from __future__ import annotations

import numpy as np

from crazy_safegil.course.body import DRONE_RADIUS_M
from crazy_safegil.course.scene import load_scene
from crazy_safegil.teleop.scripted import CostToGo, PilotStyle


def walk(route: CostToGo, xy, steps: int) -> tuple[int, int]:
    """The walk the table stands for, step by step: to the first strictly cheaper neighbour that
    beats all before it in (-1, -1) .. (1, 1) order; stop at a minimum."""
    i, j = route.cell(xy)
    for _ in range(steps):
        best = (route.cost[i, j], i, j)
        for di in (-1, 0, 1):
            for dj in (-1, 0, 1):
                a, b = i + di, j + dj
                if 0 <= a < route.shape[0] and 0 <= b < route.shape[1] and route.cost[a, b] < best[0]:
                    best = (route.cost[a, b], a, b)
        if best[1:] == (i, j):
            break
        i, j = best[1], best[2]
    return i, j


def test_carrot_table_is_the_steepest_descent_walk():
    rng = np.random.default_rng(0)
    for name in ("w22", "w23"):
        scene = load_scene(name)
        route = CostToGo(scene, PilotStyle(), DRONE_RADIUS_M)
        lo, hi = np.array(scene.arena_lo_m) - 0.2, np.array(scene.arena_hi_m) + 0.2   # outside too: clamped
        for xy in lo + (hi - lo) * rng.random((500, 2)):
            for distance in (0.05, 0.4, 1.0):
                i, j = walk(route, xy, max(1, int(distance / route.res)))
                assert np.array_equal(route.carrot(xy, distance), route.lo + route.res * np.array([i, j], float))
    # Inside a blocked cylinder the cost is infinite everywhere around: the walk stays put.
    c = scene.cylinders[0]
    assert np.allclose(route.carrot((c.x_m, c.y_m), 0.4), route.lo + route.res * np.array(route.cell((c.x_m, c.y_m))))


def test_the_route_leads_into_the_goal_box_not_to_its_edge():
    """Outside the goal box, near its edge, the pilot's carrot lies well inside the box: it flies
    in, rather than hovering at (and, pushed by the disturbance, circling) the nearest edge point."""
    scene = load_scene("w11")
    style = PilotStyle()
    route = CostToGo(scene, style, DRONE_RADIUS_M)
    (lx, ly), (hx, hy) = scene.goal_lo_m, scene.goal_hi_m
    inset = 0.1                  # well inside: the route's end (0.15 m in by default, to a 5 cm cell)
    # where the guided w11 demonstrations circled: around the box's (-x, -y) corner, and before its -x face
    for xy in ((lx - 0.1, ly - 0.1), (lx - 0.15, ly + 0.05), (lx + 0.05, ly - 0.15), (lx - 0.2, 0.0)):
        cx, cy = route.carrot(xy, style.lookahead_m)
        assert lx + inset <= cx <= hx - inset and ly + inset <= cy <= hy - inset, (xy, (cx, cy))


def test_command_and_intent_are_command_then_intent():
    # The teleop step asks for both with one desired-velocity look-up (kept with each seen state):
    # the same numbers as command() then intent(), step by step, reaction delay and noise included.
    from crazy_safegil.teleop.scripted import ScriptedPilot

    scene = load_scene("w22")
    both, apart = ScriptedPilot(scene, seed=4), ScriptedPilot(scene, seed=4)
    rng = np.random.default_rng(1)
    lo, hi = np.array(scene.arena_lo_m), np.array(scene.arena_hi_m)
    for _ in range(300):
        x, y = (lo + (hi - lo) * rng.random(2)).tolist()
        vx, vy = rng.uniform(-1, 1, 2).tolist()
        assert both.command_and_intent(x, y, vx, vy) == (apart.command(x, y, vx, vy), apart.intent(x, y, vx, vy))


def test_desired_velocity_is_the_numpy_reference():
    # desired_velocity runs on Python floats (a C-array table look-up, libm's hypot through abs() of a
    # complex): the numbers of the numpy formulation, carrot() and np.hypot, bit for bit.
    from crazy_safegil.teleop.scripted import ScriptedPilot

    scene = load_scene("w22")
    pilot = ScriptedPilot(scene)
    rng = np.random.default_rng(2)
    lo, hi = np.array(scene.arena_lo_m), np.array(scene.arena_hi_m)
    for x, y in (lo + (hi - lo) * rng.random((2000, 2))).tolist() + [tuple(scene.goal_center_m)]:
        c = pilot.route.carrot((x, y), pilot.style.lookahead_m)
        dx, dy = c[0] - x, c[1] - y
        dist = np.hypot(dx, dy)
        gx, gy = scene.goal_center_m[0] - x, scene.goal_center_m[1] - y
        to_goal = np.hypot(gx, gy)
        if dist < 1e-6 or pilot.route.cost[pilot.route.cell((x, y))] == 0:
            dx, dy, dist = gx, gy, to_goal + 1e-6
        s = pilot.style
        speed = min(s.cruise_m_s, np.sqrt(2 * s.brake_m_s2 * to_goal), s.hold_gain_per_s * to_goal)
        ref = (float(dx / dist * speed), float(dy / dist * speed))
        assert pilot.desired_velocity(x, y) == ref, (x, y)


def test_the_pilots_of_the_population_differ_within_their_stated_ranges():
    from crazy_safegil.teleop.scripted import PILOT_RANGES

    styles = [PilotStyle.drawn(seed) for seed in range(0, 20_000, 1000)]
    assert PilotStyle.drawn(3000) == styles[3]                     # a seed is one pilot
    for name, (lo, hi) in PILOT_RANGES.items():
        v = np.array([getattr(st, name) for st in styles])
        assert (lo <= v).all() and (v <= hi).all(), name
        assert v.max() - v.min() > 0.5 * (hi - lo), name           # the draws span the range
    assert len({st.reaction_s for st in styles}) == len(styles)


def test_a_scripted_demonstration_ends_stopped_inside_the_goal_box(tmp_path):
    # The goal is a stop in the box (course.geometry.reached_goal): the pilot brakes there, and the
    # episode ends once it has held inside at walking pace; the recorded last half second shows it.
    from crazy_safegil.course.frames import VX, VY, X, Y
    from crazy_safegil.course.geometry import GOAL_HOLD_S, GOAL_STOP_M_S, in_goal_at
    from crazy_safegil.dataset import store
    from crazy_safegil.teleop.app import FlyConfig
    from crazy_safegil.teleop.pilots import make_pilot
    from crazy_safegil.teleop.session import fly

    scene = load_scene("w11")
    style = PilotStyle.drawn(4000)           # a brisk one: cruise 0.64 m/s, the slowest reaction
    out = tmp_path / "ds"
    session = fly("sim://w11?seed=3&lockstep=1&id=goal-stop", FlyConfig(scene=scene, dmax=0.0, episodes=1, seed=3),
                  make_pilot("scripted", scene, 3, None, style=style), out, forget_sim=True)
    assert [e.outcome for e in session.episodes] == ["goal"]
    st = store.column(store.read_frames(out), "observation.state")
    last = st[-int(GOAL_HOLD_S / 0.01):]
    assert in_goal_at(last[:, X], last[:, Y], scene).all()
    speed = np.hypot(last[:, VX], last[:, VY])        # the flow-deck estimate (the ending uses the truth)
    assert np.median(speed) <= GOAL_STOP_M_S and speed.max() <= GOAL_STOP_M_S + 0.1
    # it flew in at speed first: the box was not reached by creeping
    assert np.hypot(st[:, VX], st[:, VY]).max() > 0.5
