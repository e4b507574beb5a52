"""The demo's statistics pooled over pilots (crazy_safegil.demo.pooled) on synthetic runs with
known answers, including a pilot whose effect is reversed."""
from __future__ import annotations

import numpy as np
import pytest

from crazy_safegil.demo import pooled
from crazy_safegil.demo.config import EVAL_SCENES, UNSEEN, DemoConfig


def _runs(effect_by_pilot: dict, seeds: int = 6, bc_rate: float = 0.3, noise: float = 0.0, demos=(5,)):
    """SAFE-GIL's collision rate is BC's + the pilot's effect on every course; seed s adds a
    known offset so seeds differ."""
    runs = []
    for p, eff in effect_by_pilot.items():
        for s in range(seeds):
            off = noise * (s - (seeds - 1) / 2)
            for c in EVAL_SCENES:
                for k in demos:
                    for m, rate, d in (("bc", bc_rate + off, 0.0), ("safegil", bc_rate + eff + off, 0.3),
                                       ("bc+filter", 0.0, 0.0)):
                        runs.append({"pilot": p, "method": m, "course": c, "demos": k, "seed": s, "dmax": d,
                                     "trials": 40, "collision_rate": rate, "goal_rate": 1 - rate,
                                     "timeout_rate": 0.0, "time_to_goal_s": 8.0 + s})
    return runs


def test_the_pooled_cell_is_the_mean_of_the_pilots_means():
    a = np.array([[0.1, 0.3], [0.5, 0.7], [0.0, 0.2]])
    c = pooled.cell(a)
    assert c["per_pilot"] == pytest.approx([0.2, 0.6, 0.1])
    assert c["mean"] == pytest.approx(0.3) and c["lo"] <= 0.3 <= c["hi"]
    assert 0.0 <= c["lo"] and c["hi"] <= 0.7          # a mean of resampled values stays within them


def test_the_nested_bootstrap_resamples_pilots_then_seeds_within_them():
    ip, js = pooled.resample_indices(4, 3, replicates=2000, seed=1)
    assert ip.shape == (2000, 4) and js.shape == (2000, 4, 3)
    assert set(np.unique(ip)) == set(range(4)) and set(np.unique(js)) == set(range(3))
    # A pilot effect and no seed noise: every replicate is a mean of the drawn pilots' values, so
    # the spread comes from the pilots alone (seeds within a pilot are identical).
    a = np.repeat(np.array([[0.0], [1.0], [0.0], [1.0]]), 3, axis=1)
    m = pooled.resampled_means(a, (ip, js))
    assert set(np.round(m * 4).astype(int)) <= set(range(5)) and 0.4 < m.mean() < 0.6


def test_a_consistent_effect_reads_ahead_and_a_reversed_pilot_makes_it_unclear():
    same = pooled.reading(_runs({0: -0.2, 1: -0.15, 2: -0.25, 3: -0.2, 4: -0.1}, noise=0.02), EVAL_SCENES, UNSEEN, 5)
    for c in EVAL_SCENES:
        d = same["courses"][c]
        assert d["mean"] == pytest.approx(-0.18) and d["hi"] < 0 and d["verdict"] == "ahead"
    r = same["unseen_ratio"]
    assert r["mean"] == pytest.approx(0.12 / 0.3) and r["hi"] < 1 and r["verdict"] == "ahead"
    # One of five pilots with a reversed, larger effect: the mean is still below 0 but the
    # interval over pilots reaches above it, so the data cannot tell.
    mixed = pooled.reading(_runs({0: -0.2, 1: -0.15, 2: +0.5, 3: -0.2, 4: -0.1}, noise=0.02), EVAL_SCENES, UNSEEN, 5)
    d = mixed["courses"]["w22c"]
    assert d["mean"] == pytest.approx(-0.03) and d["lo"] < 0 < d["hi"] and d["verdict"] == "cannot tell"
    assert d["per_pilot"] == pytest.approx([-0.2, -0.15, 0.5, -0.2, -0.1])
    assert mixed["unseen_ratio"]["verdict"] == "cannot tell"
    worse = pooled.reading(_runs({p: +0.1 for p in range(5)}, noise=0.02), EVAL_SCENES, UNSEEN, 5)
    assert {d["verdict"] for d in worse["courses"].values()} == {"behind"}
    assert worse["unseen_ratio"]["lo"] > 1 and worse["unseen_ratio"]["verdict"] == "behind"
    assert "SAFE-GIL is behind BC" in pooled.sentence(worse)


def test_no_collisions_at_all_cannot_tell_and_prints_no_nan_ratio():
    read = pooled.reading(_runs({0: 0.0, 1: 0.0}, bc_rate=0.0), EVAL_SCENES, UNSEEN, 5)
    assert read["unseen_ratio"]["verdict"] == "cannot tell"
    assert "undefined (no collisions)" in pooled.sentence(read)


def test_a_gap_in_the_crossed_design_is_an_error_not_a_smaller_mean():
    runs = [r for r in _runs({0: -0.1, 1: -0.1}) if not (r["pilot"] == 1 and r["seed"] == 2 and r["method"] == "bc")]
    with pytest.raises(KeyError):
        pooled.rate_array(runs, "bc", "w22c", 5, pilots=[0, 1], seeds=list(range(6)))


def test_the_summary_tables_and_curve_pool_the_runs():
    cfg = DemoConfig(demos=(1, 5), table_demos=5, pilots=2, seeds=6)
    runs = _runs({0: -0.2, 1: +0.1}, demos=(1, 5))
    s = pooled.summary(runs, cfg)
    t = s["table"]["collision_rate"]
    assert t["safegil"]["w11"]["per_pilot"] == pytest.approx([0.1, 0.4])
    assert t["safegil"]["w11"]["mean"] == pytest.approx(np.mean(t["safegil"]["w11"]["per_pilot"]))
    assert s["curve"]["bc"][1]["mean"] == pytest.approx(0.3) and set(s["curve"]["safegil"]) == {1, 5}
    assert s["time_to_goal_s"]["bc"]["w22"] == pytest.approx(10.5)
    assert s["reading"]["sentence"].startswith("At 5 demonstrations")


def test_the_demo_flies_a_crossed_design_and_the_dmax_sweep_only_where_asked():
    from crazy_safegil.demo.stages import cells

    cfg = DemoConfig(demos=(1, 5), pilots=2, seeds=3, pilot_seed_base=7)
    flights = cells(cfg)
    assert len(flights) == len(set(flights))
    assert {c[0] for c in flights} == {7, 1007}
    table = [c for c in flights if c[3] == 5]
    assert len(table) == 2 * 3 * 3 * len(EVAL_SCENES)        # pilots x seeds x methods x courses
    curve = [c for c in flights if c[3] == 1]
    assert {(c[1], c[2]) for c in curve} == {(m, s) for m in ("BC", "SAFE-GIL") for s in UNSEEN}
    assert {c[5] for c in flights} == {0.0, 0.3}
    swept = cells(DemoConfig(demos=(1, 5), pilots=2, seeds=3, dmax_sweep=(0.1, 0.3, 0.5)))
    extra = set(swept) - set(cells(DemoConfig(demos=(1, 5), pilots=2, seeds=3)))
    assert {(c[1], c[3], c[5]) for c in extra} == {("SAFE-GIL", 5, 0.1), ("SAFE-GIL", 5, 0.5)}
    assert len(extra) == 2 * 2 * 3 * len(EVAL_SCENES)


def test_the_dmax_sweep_pools_safegil_at_each_dmax_and_the_report_shows_it(tmp_path):
    from crazy_safegil.demo.config import DemoResult
    from crazy_safegil.demo.report import sweep_markdown

    runs = _runs({0: -0.2, 1: -0.1})
    runs += [{**r, "dmax": 0.1, "collision_rate": 0.25} for r in runs if r["method"] == "safegil"]
    cfg = DemoConfig(demos=(5,), pilots=2, seeds=6, dmax_sweep=(0.1, 0.3))
    s = pooled.summary(runs, cfg)
    assert s["sweep"][0.1]["w11"]["mean"] == pytest.approx(0.25)
    assert s["sweep"][0.3]["w11"]["mean"] == pytest.approx(0.15)
    # the table is SAFE-GIL at the demo's dmax only
    assert s["table"]["collision_rate"]["safegil"]["w11"]["mean"] == pytest.approx(0.15)
    text = "\n".join(sweep_markdown(DemoResult(config={}, pooled=s)))
    assert "| 0.1 | 25 %" in text and "| 0.3 | 15 %" in text
