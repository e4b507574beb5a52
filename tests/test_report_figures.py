"""The study's, the demo's and the guidance plot's figures drawn from small hand-made results (no
simulation, no training), checked through matplotlib's objects: units on the axes, rate axes within
[0, 1] (or 0-100 %), integer demonstration ticks, legends naming the methods that ran, and only
the figures whose methods ran written."""
from __future__ import annotations

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402

from crazy_safegil.course.scene import load_scene  # noqa: E402
from crazy_safegil.demo import pooled  # noqa: E402
from crazy_safegil.demo import report as demo_report  # noqa: E402
from crazy_safegil.demo.config import EVAL_SCENES, DemoConfig, DemoResult  # noqa: E402
from crazy_safegil.guidance.plot import slices_figure  # noqa: E402
from crazy_safegil.study import report as study_report  # noqa: E402
from crazy_safegil.study.stats import paired, summarise  # noqa: E402

DEMOS = (1, 3, 10)


def study_result(methods=("bc", "safegil"), system="dubins") -> dict:
    """Three seeds of each method whose collision rates spread so widely that a t-interval over
    them crosses 0 and 1 (what made the old axis run from -0.8 to 2.0), and costs whose interval crosses 0."""
    runs = []
    for m in methods:
        for k in DEMOS:
            for s, c in enumerate((0.0, 0.9, 0.1) if m == "bc" else (0.0, 0.05, 0.05)):
                runs.append({"method": m, "seed_base": 0, "demos": k, "seed": s, "dmax": 0.4, "trials": 20,
                             "collision_rate": c, "goal_rate": 1.0 - c, "timeout_rate": 0.0, "left_area_rate": None,
                             "cost": (0.5, 9.0, 1.0)[s] + 0.1 * k, "filter_rate": 0.0, "data_value_mean": 1.0,
                             "data_value_hist": list(np.arange(50) % 7 + (m == "safegil"))})
    comparisons = [(a, b) for a, b in (("safegil", "bc"), ("safegil", "gaussian")) if {a, b} <= set(methods)]
    noise = {"units": "control units", "safegil": "|d*| = dbar", "gaussian": "N(0, 0.1^2)", "uniform": "U(-0.4, 0.4)",
             "dart": "N(0, Sigma)", "dagger": "3 rounds", "filter": "V <= 0.1: safe control"}
    return {"config": {"system": system, "observation": {"observation": "state"}, "dmax": 0.4, "seeds": 3,
                       "seed_bases": [0], "eval_states": 20, "demos": list(DEMOS), "noise": noise},
            "execution": {"machine": {"cpu": "test", "cores": 1, "torch": "-"}, "backend": "serial", "jobs": 1},
            "timing": {"total_s": 1.0, "tasks": 1, "value_s": 0.0},
            "runs": runs, "summary": summarise(runs),
            "paired": [p for a, b in comparisons for metric in ("collision_rate", "goal_rate", "cost")
                       for p in paired(runs, a, b, metric)],
            "ablation": []}


def demo_result() -> DemoResult:
    """Two pilots' synthetic runs (as tests/test_demo_pooled.py makes them) and, per course and
    method, three straight flights from the start box: a goal, a crash at x = 2 m, a time-out."""
    cfg = DemoConfig(demos=(1, 2, 3), table_demos=2, pilots=2, seeds=2)
    runs = []
    for p in (0, 1):
        for s in range(2):
            for c in EVAL_SCENES:
                for k in cfg.demos:
                    for m, rate, d in (("bc", 0.3 + 0.1 * s, 0.0), ("safegil", 0.1 + 0.1 * p, cfg.dmax),
                                       ("bc+filter", 0.0, 0.0)):
                        runs.append({"pilot": p, "method": m, "course": c, "demos": k, "seed": s, "dmax": d,
                                     "trials": 10, "collision_rate": rate, "goal_rate": 1 - rate,
                                     "timeout_rate": 0.0, "time_to_goal_s": 8.0})
    t = np.linspace(0, 1, 30)[:, None]
    xy = np.stack([np.concatenate([t * 4.0, 0 * t], 1), np.concatenate([np.minimum(t * 4.0, 2.0), 0.3 + 0 * t], 1),
                   np.concatenate([t * 1.0, -0.3 + 0 * t], 1)], 1)        # [T, 3 flights, 2]
    traj = {s: {label: {"xy": xy.tolist(), "outcome": ["goal", "crash", "timeout"]}
                for label in ("BC", "SAFE-GIL", "BC + filter")} for s in EVAL_SCENES}
    return DemoResult(config={}, runs=runs, pooled=pooled.summary(runs, cfg), trajectories=traj,
                      data_values={"bc": list(np.linspace(-0.3, 1.5, 200)),
                                   "safegil": list(np.linspace(0.0, 1.8, 200))})


def _legend(ax_or_fig) -> list[str]:
    leg = ax_or_fig.get_legend() if hasattr(ax_or_fig, "get_legend") else ax_or_fig.legends[0]
    return [t.get_text() for t in leg.get_texts()]


def test_study_writes_only_the_figures_of_the_methods_that_ran(tmp_path):
    res = study_result(("bc", "safegil"))
    files = study_report.write(res, tmp_path / "results.json", "safegil study dubins --methods bc,safegil")
    pngs = sorted(f.name for f in files if f.suffix == ".png")
    assert pngs == ["fig_safety.png", "fig_values.png"]
    assert not (tmp_path / "fig_noise.png").exists() and not (tmp_path / "fig_dagger.png").exists()
    # a group figure draws only what ran
    res3 = study_result(("bc", "safegil", "gaussian"))
    fig = study_report.curves_figure(res3, study_report.GROUPS["fig_noise.png"])
    assert _legend(fig.axes[0]) == ["bc", "safegil", "gaussian"]
    plt.close(fig)


@pytest.mark.parametrize("system", ["dubins", "taxi"])
def test_study_curves_clip_rates_to_0_1_and_label_their_units(system):
    fig = study_report.curves_figure(study_result(system=system), ["bc", "safegil"])
    rate, cost = fig.axes
    lo, hi = rate.get_ylim()
    assert 0.0 <= lo and hi <= 1.0 and hi - lo > 0.5
    for coll in rate.collections:                       # the 95 % bands stay within the axis
        ys = np.concatenate([p.vertices[:, 1] for p in coll.get_paths()])
        assert ys.min() >= 0.0 and ys.max() <= 1.0
    assert cost.get_ylim()[0] == 0.0                    # a cost (a sum of distances) is never negative
    for coll in cost.collections:
        assert np.concatenate([p.vertices[:, 1] for p in coll.get_paths()]).min() >= 0.0
    assert "better" in rate.get_ylabel() and "better" in cost.get_ylabel()
    assert ("(m²)" if system == "taxi" else "m·steps)") in cost.get_ylabel()       # a unit
    for ax in (rate, cost):
        assert ax.get_xlabel() == "demonstrations"
        assert [float(v) for v in ax.get_xticks()] == list(DEMOS)
        assert [t.get_text() for t in ax.get_xticklabels()] == [str(k) for k in DEMOS]
    assert _legend(rate) == ["bc", "safegil"]
    plt.close(fig)


def test_study_value_histogram_names_units_and_the_methods_that_ran():
    fig = study_report.value_hist_figure(study_result(("bc", "safegil")))
    ax = fig.axes[0]
    assert "(m)" in ax.get_xlabel() and "1/m" in ax.get_ylabel()
    assert _legend(ax) == ["bc", "safegil"]
    plt.close(fig)


def test_study_table_says_which_way_is_better_and_the_footnote_names_only_what_ran():
    md = study_report.markdown(study_result(("bc", "safegil")), "safegil study dubins")
    assert "a lower |" not in md
    head = next(line for line in md.splitlines() if line.startswith("| comparison"))
    assert "a better" in head
    rows = [line for line in md.splitlines() if line.startswith("| safegil vs bc |")]
    goal = [r for r in rows if "goal_rate (higher is better)" in r]
    # SAFE-GIL's goal rate is higher in 2 of 3 pairs (one tie), lower in none
    assert len(goal) == len(DEMOS) and all(r.endswith("| 2/3 |") for r in goal)
    assert all(r.split("|")[7].strip() == "+0.30 [-0.88, +1.00]" for r in goal)      # within [-1, 1]
    assert any("collision_rate (lower is better)" in r for r in rows)
    assert any("cost (lower is better)" in r for r in rows)
    foot = next(line for line in md.splitlines() if line.startswith("Noise magnitudes"))
    for absent in ("gaussian", "uniform", "dart", "dagger", "filter"):
        assert absent not in foot
    assert "safegil" in foot


def test_demo_trajectories_have_units_crash_marks_and_no_red_method():
    res = demo_result()
    fig = demo_report.trajectories_figure(res)
    axes = fig.axes
    assert len(axes) == 3 * len(EVAL_SCENES)
    for ax in axes:
        assert ax.get_xlabel() == "x (m)" and ax.get_ylabel() == "y (m)"
        crash = [ln for ln in ax.lines if ln.get_label() == "crash"]
        assert len(crash) == 1 and np.allclose(crash[0].get_xydata(), [[2.0, 0.3]])   # the crashed flight's end
    colours = {matplotlib.colors.to_hex(ln.get_color()) for ax in axes for ln in ax.lines if ln.get_label() != "crash"}
    assert matplotlib.colors.to_hex("tab:red") not in colours
    labels = _legend(fig)
    assert labels[:3] == ["BC", "SAFE-GIL", "BC + filter"] and "crash" in labels
    plt.close(fig)


def test_demo_curve_has_integer_ticks_and_a_rate_axis_within_0_100():
    fig = demo_report.collisions_figure(demo_result())
    ax = fig.axes[0]
    ticks = [float(v) for v in ax.get_xticks()]
    assert ticks == [1.0, 2.0, 3.0] and all(t.get_text() in ("1", "2", "3") for t in ax.get_xticklabels())
    assert ax.get_ylim() == (0.0, 100.0)                # the whole rate range: figures compare
    assert "(%)" in ax.get_ylabel() and _legend(ax) == ["BC", "SAFE-GIL"]
    plt.close(fig)


def test_demo_value_distribution_has_a_density_label():
    fig = demo_report.value_distribution_figure(demo_result())
    ax = fig.axes[0]
    assert ax.get_ylabel() == "density (1/m)" and "(m)" in ax.get_xlabel()
    assert len(_legend(ax)) == 2
    plt.close(fig)


def test_guidance_slices_share_one_colour_scale_and_draw_start_goal_and_a_legend():
    scene = load_scene("w22").to_dict()
    xs, ys = np.linspace(-0.5, 5.0, 40), np.linspace(-1.5, 1.5, 22)
    gx, gy = np.meshgrid(xs, ys)
    v_grid = np.hypot(gx - 1.5, gy) - 0.5            # the net's range differs from the grid's
    v_net = 2.0 * v_grid + 0.3
    d_net = np.stack([np.sign(gy).ravel(), np.sign(gx - 1.5).ravel()], 1)
    fig = slices_figure(gx, gy, v_grid, v_net, d_net, scene, 0.3, (0.5, 0.0))
    grid_ax, net_ax = fig.axes[:2]
    (cs_grid, *_), (cs_net, *_) = grid_ax.collections, net_ax.collections
    assert list(cs_grid.levels) == list(cs_net.levels)
    assert cs_grid.norm.vmin == cs_net.norm.vmin and cs_grid.norm.vmax == cs_net.norm.vmax
    assert cs_grid.norm.vmin <= v_grid.min() and cs_grid.norm.vmax >= v_net.max()
    assert len(fig.axes) == 3                           # one colour bar for both panels
    for ax in (grid_ax, net_ax):
        assert ax.get_xlabel() == "x (m)" and ax.get_ylabel() == "y (m)"
        boxes = [p for p in ax.patches if isinstance(p, matplotlib.patches.Rectangle)]
        assert len(boxes) == 2                          # start and goal
    labels = _legend(fig)
    assert any("V = 0" in t for t in labels) and any("d*" in t for t in labels)
    assert "start" in labels and "goal" in labels
    plt.close(fig)
