"""The grid solver against analytic answers and invariants (small grids, eager)."""
from __future__ import annotations

import math

import pytest
import torch

from crazy_safegil.course.domains import get_domain
from crazy_safegil.errors import UserError
from crazy_safegil.reach import sets
from crazy_safegil.reach.grid import Grid
from crazy_safegil.reach.solver import SolverSettings, solve
from crazy_safegil.reach.systems import make_system


def double_integrator(n: int, dbar: float, scheme: str = "eno2", integrator: str = "rk2"):
    grid = Grid.make((-0.5, -1.5), (3.0, 1.5), (n, n))
    sysm = make_system("double-integrator")
    sol = solve(sysm, grid, sets.HalfPlane((1.0,), 0.0, (0,)), [dbar],
                SolverSettings(scheme=scheme, integrator=integrator, tolerance=1e-4))
    x, v = grid.components()
    a = 1.0 - dbar
    exact = torch.where(v < 0, x - v ** 2 / (2 * a), x + 0 * v)
    return grid, sol, exact


@pytest.mark.parametrize("dbar", [0.0, 0.5])
def test_double_integrator_brt_matches_analytic(dbar):
    grid, sol, exact = double_integrator(61, dbar)
    assert sol.all_converged
    v = sol.values[0]
    # {v < 0 and x < v^2 / (2 (1 - dbar))}, compared away from its boundary
    far = exact.abs() > 2 * max(grid.spacing)
    assert torch.equal((v <= 0)[far], (exact <= 0)[far])
    assert (v - exact).abs().max() < 0.06


def test_double_integrator_error_falls_as_grid_refines():
    errs = []
    for n in (31, 61, 121):
        grid, sol, exact = double_integrator(n, 0.5)
        errs.append(float((sol.values[0] - exact).abs().mean()))
    assert errs[0] > errs[1] > errs[2]
    assert errs[2] < 0.5 * errs[0]


def test_pure_disturbance_grows_obstacle_by_dbar_T():
    # x' = d, |d| <= dbar: after T the failure interval |x| <= r grows to |x| <= r + dbar T
    grid = Grid.make((-3.0,), (3.0,), (241,))
    r, dbar, T = 0.5, 0.4, 1.5
    sol = solve(make_system("drift", dim=1), grid, sets.Box((-r,), (r,), (0,)), [dbar], SolverSettings(horizon=T))
    assert sol.horizon == pytest.approx(T)
    (x,) = grid.components()
    exact = torch.clamp(x.abs() - dbar * T, min=0) - r
    assert (sol.values[0] - exact).abs().max() < 0.03
    inside = x[sol.values[0] <= 0]
    assert inside.abs().max() == pytest.approx(r + dbar * T, abs=grid.spacing[0] + 1e-6)


def test_pure_disturbance_2d_box_grows_per_axis():
    grid = Grid.make((-2.0, -2.0), (2.0, 2.0), (81, 81))
    dbar, T = 0.5, 1.0
    sol = solve(make_system("drift", dim=2), grid, sets.Box((-0.5, -0.5), (0.5, 0.5)), [dbar],
                SolverSettings(horizon=T))
    x, y = grid.components()
    grown = sets.Box((-1.0, -1.0), (1.0, 1.0))((x, y))  # box grown by dbar T on each axis
    far = grown.abs() > 2 * grid.spacing[0]
    assert torch.equal((sol.values[0] <= 0)[far], (grown <= 0)[far])


@pytest.fixture(scope="module")
def dubins_small():
    scene = get_domain("dubins", "circle")
    grid = scene.grid((41, 41, 40))
    levels = [0.0, 0.2, 0.4, 0.6]
    sol = solve(make_system("dubins"), grid, scene.failure, levels, SolverSettings(horizon=2.5))
    return scene, grid, sol


def test_dubins_circle_rotational_symmetry(dubins_small):
    scene, grid, sol = dubins_small
    v = sol.values
    # rotate by 90 deg: V(-y, x, theta + pi/2) = V(x, y, theta). The grid maps onto itself,
    # so only float32 rounding (cos vs sin, which can flip an ENO stencil choice) differs.
    n, quarter = grid.shape[0], grid.shape[2] // 4
    i = torch.arange(n)
    rows = (n - 1 - i)[None, :].expand(n, n)   # index of -y_j on the x axis
    cols = i[:, None].expand(n, n)             # index of x_i on the y axis
    mapped = torch.roll(v[:, rows, cols, :], shifts=-quarter, dims=3)
    assert (v - mapped).abs().max() < 5e-3
    assert ((v <= 0) != (mapped <= 0)).float().mean() < 1e-4
    # and a continuous-rotation check: the BRT cross-section area is the same for every heading
    area = (v[-1] <= 0).float().sum(dim=(0, 1))
    assert (area.max() - area.min()) / area.mean() < 0.08


def test_value_below_failure_function(dubins_small):
    scene, grid, sol = dubins_small
    l = scene.failure(grid.components())
    assert (sol.values <= l.unsqueeze(0) + 1e-6).all()


def test_value_non_increasing_in_dbar(dubins_small):
    _, _, sol = dubins_small
    v = sol.values
    assert (v[1:] <= v[:-1] + 2e-3).all()
    vol = (v <= 0).float().mean(dim=(1, 2, 3))
    assert (vol[1:] >= vol[:-1]).all() and vol[-1] > vol[0]


def test_slices_are_independent_of_batching(dubins_small):
    scene, grid, sol = dubins_small
    alone = solve(make_system("dubins"), grid, scene.failure, [0.4], SolverSettings(horizon=2.5))
    # a slice alone takes its own CFL steps and clock, like in the batch: same numbers
    assert torch.allclose(alone.values[0], sol.values[2], atol=1e-5)


def test_converges_and_reports_horizon():
    scene = get_domain("dubins", "circle")
    sol = solve(make_system("dubins"), scene.grid((31, 31, 31)), scene.failure, [0.5],
                SolverSettings(tolerance=5e-3, window=0.5))
    assert sol.all_converged
    assert 2.0 < sol.horizon < 20.0
    assert sol.max_change < 5e-3


def test_unconverged_is_reported():
    scene = get_domain("dubins", "circle")
    sol = solve(make_system("dubins"), scene.grid((21, 21, 21)), scene.failure, [0.5],
                SolverSettings(tolerance=1e-9, max_horizon=1.0))
    assert not sol.all_converged
    assert sol.horizon == pytest.approx(1.0)


@pytest.mark.parametrize("scheme,integrator", [("first", "rk1"), ("eno2", "rk3"), ("weno3", "rk2"), ("weno5", "rk3")])
def test_other_schemes_agree(scheme, integrator):
    grid, sol, exact = double_integrator(61, 0.5, scheme, integrator)
    assert (sol.values[0] - exact).abs().mean() < 0.03


def test_crazyflie_planar_wall_is_analytic_per_axis():
    # failure x <= 0 in the planar model: the x-axis is a double integrator with
    # deceleration g tan(u_max - dmax), so the BRT is x < vx^2 / (2 g tan(u_max - dmax))
    sysm = make_system("crazyflie")
    grid = Grid.make((-0.2, -1.0, -2.0, -1.0), (1.5, 1.0, 2.0, 1.0), (35, 5, 33, 5))
    dbar = 0.4
    sol = solve(sysm, grid, sets.HalfPlane((1.0,), 0.0, (0,)), [dbar], SolverSettings(tolerance=1e-4))
    x, _, vx, _ = grid.components()
    a = sysm.g * math.tan(sysm.u_max[1] - dbar * sysm.d_scale[1])
    exact = torch.where(vx < 0, x - vx ** 2 / (2 * a), x + 0 * vx).expand(grid.shape)
    far = exact.abs() > 3 * max(grid.spacing[0], grid.spacing[2])
    assert torch.equal((sol.values[0] <= 0)[far], (exact <= 0)[far])


def test_device_generic_float64():
    grid, sol, exact = double_integrator(31, 0.5)
    g64 = solve(make_system("double-integrator"), grid, sets.HalfPlane((1.0,), 0.0, (0,)), [0.5],
                SolverSettings(scheme="eno2", dtype="float64", tolerance=1e-4))
    assert g64.values.dtype == torch.float64
    assert (g64.values[0].float() - sol.values[0]).abs().max() < 1e-3


def test_godunov_term_is_the_extremum_of_h_over_the_derivative_interval():
    from crazy_safegil.reach.solver import godunov_term

    gen = torch.Generator().manual_seed(0)
    left, right = torch.randn(2000, generator=gen), torch.randn(2000, generator=gen)
    a, c = torch.randn(2000, generator=gen), torch.randn(2000, generator=gen)
    t = torch.linspace(0, 1, 2001)[:, None]
    p = left + t * (right - left)                       # dense samples of [left, right]
    h = a * p + c * p.abs()
    brute = torch.where(left <= right, h.amax(0), h.amin(0))
    # dense sampling misses the kink at 0 by at most (|a| + |c|) x the sample spacing
    tol = (a.abs() + c.abs()) * (right - left).abs() / 2000 + 1e-6
    assert ((godunov_term(a, c, left, right) - brute).abs() <= tol).all()


def corridor(v_max: float, dissipation: str, boundary: str, n_v: int):
    """Double integrator between walls at x = +-1 (failure |x| >= 1), dbar 0.5: V is analytic,
    V = min(1 - |x|, 1 - sign(v) x - v^2 / (2 a)) with a = u_max - dmax = 0.5."""
    grid = Grid.make((-1.2, -v_max), (1.2, v_max), (49, n_v))
    walls = sets.Complement(sets.Box((-1.0,), (1.0,), (0,)))
    sol = solve(make_system("double-integrator"), grid, walls, [0.5],
                SolverSettings(scheme="weno3", dissipation=dissipation, boundary=boundary, tolerance=1e-4,
                               max_horizon=20.0))
    x, v = grid.components()
    exact = torch.minimum(1 - x.abs(), 1 - torch.sign(v) * x - v ** 2 / (2 * 0.5))
    return grid, sol, exact


def test_godunov_keeps_a_hovering_drone_at_its_clearance_where_lax_friedrichs_erodes_it():
    # At v = 0 the control (|u| <= 1) beats the disturbance (<= 0.5): the drone can hover, so
    # V = l. Lax-Friedrichs' dissipation lowers V at this smooth maximum along v every step.
    grid, god, exact = corridor(2.0, "godunov", "constant", 33)
    _, lf, _ = corridor(2.0, "global", "extrapolate", 33)
    x, v = grid.components()
    hover = (v.abs() < 1e-6) & (x.abs() < 0.9)
    hover = hover.expand(grid.shape)
    assert god.all_converged
    assert (god.values[0] - exact)[hover].abs().max() < 0.01
    assert (lf.values[0] - exact)[hover].min() < -0.05
    # where the drone stops inside the grid (beyond it the grid cannot know the wall's depth)
    envelope = (v.abs() <= 1.0).expand(grid.shape) & (exact > -0.15)
    assert (god.values[0] - exact)[envelope].abs().mean() < 0.01


def test_a_state_constraint_velocity_edge_does_not_reach_the_envelope():
    # No speed is a failure; the velocity grid's edge is a state constraint. Moving the edge from
    # 2 to 3 m/s must not change V where the drone flies (|v| <= 1).
    g2, s2, _ = corridor(2.0, "godunov", "constant", 33)
    g3, s3, _ = corridor(3.0, "godunov", "constant", 49)
    inner = slice(8, 41)                                   # the v in [-2, 2] points of the 3 m/s grid
    v2 = g2.axis(1)
    env = v2.abs() <= 1.0
    assert torch.allclose(g3.axis(1)[inner], v2)
    assert (s2.values[0][:, env] - s3.values[0][:, inner][:, env]).abs().max() < 0.01


def test_godunov_needs_a_separable_system():
    grid = Grid.make((-2.0, -2.0, -math.pi), (2.0, 2.0, math.pi), (9, 9, 9), periodic=(False, False, True))
    sysm = make_system("dubins")
    sysm.drift_skips_own_axis = False
    with pytest.raises(UserError, match="separable"):
        solve(sysm, grid, sets.Circle((0.0, 0.0), 0.5), [0.0], SolverSettings(dissipation="godunov", max_horizon=0.1))


def test_monotone_running_minimum_leaves_a_converging_solve_where_it_was():
    # SolverSettings.monotone keeps the running minimum of a level once it has settled: on a solve
    # that converges anyway it may not move the answer (nor the horizon it stops at).
    grid = Grid.make((-0.5, -1.5), (3.0, 1.5), (61, 61))
    runs = [solve(make_system("double-integrator"), grid, sets.HalfPlane((1.0,), 0.0, (0,)), [0.0, 0.5],
                  SolverSettings(scheme="weno3", tolerance=1e-4, monotone=m)) for m in (False, True)]
    plain, mono = runs
    assert mono.all_converged and mono.horizons == pytest.approx(plain.horizons)
    assert (mono.values - plain.values).abs().max() < 1e-4
