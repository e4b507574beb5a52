"""Intervals and paired comparisons of the study's summaries."""
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from crazy_safegil.study.stats import mean_ci, paired, summarise, t_quantile


@pytest.mark.parametrize("df,t", [(1, 12.7062), (2, 4.3027), (3, 3.1824), (4, 2.7764), (9, 2.2622),
                                  (29, 2.0452), (100, 1.9840)])
def test_t_quantile_matches_tables(df, t):
    assert t_quantile(0.975, df) == pytest.approx(t, abs=1e-4)


def test_t_quantile_other_levels():
    assert t_quantile(0.95, 9) == pytest.approx(1.8331, abs=1e-4)
    assert t_quantile(0.995, 4) == pytest.approx(4.6041, abs=1e-4)
    with pytest.raises(ValueError):
        t_quantile(0.3, 5)


def test_mean_ci_known_values():
    m, lo, hi = mean_ci([0.1, 0.2, 0.3, 0.4])
    half = 3.1824 * np.std([0.1, 0.2, 0.3, 0.4], ddof=1) / 2
    assert m == pytest.approx(0.25) and lo == pytest.approx(0.25 - half, abs=1e-4)
    assert hi == pytest.approx(0.25 + half, abs=1e-4)
    assert mean_ci([]) == (None, None, None)
    assert mean_ci([0.5]) == (0.5, 0.5, 0.5)
    assert mean_ci([None, 0.2, 0.2]) == (0.2, 0.2, 0.2)


@settings(max_examples=30, deadline=None)
@given(st.lists(st.floats(0, 1), min_size=2, max_size=30))
def test_interval_contains_the_mean(vals):
    m, lo, hi = mean_ci(vals)
    assert lo <= m + 1e-12 and m <= hi + 1e-12


def test_interval_covers_the_true_mean_about_95_percent():
    rng = np.random.default_rng(0)
    hits = sum(lo <= 0.3 <= hi for lo, hi in (mean_ci(rng.normal(0.3, 0.1, 10))[1:] for _ in range(2000)))
    assert 0.93 <= hits / 2000 <= 0.97


def _runs():
    out = []
    for base in (1, 2):
        for seed in range(3):
            out.append({"method": "bc", "demos": 5, "seed_base": base, "seed": seed,
                        "collision_rate": 0.4 + 0.1 * base})
            out.append({"method": "safegil", "demos": 5, "seed_base": base, "seed": seed,
                        "collision_rate": 0.1 * base + (0.3 if seed == 0 else 0.0)})
    return out


def test_summary_by_base_and_paired():
    rows = {r["method"]: r for r in summarise(_runs())}
    assert rows["bc"]["n"] == 6 and rows["bc"]["seed_bases"] == [1, 2]
    assert rows["bc"]["collision_rate_by_base"] == pytest.approx([0.5, 0.6])
    assert rows["bc"]["collision_rate_mean"] == pytest.approx(0.55)
    p = paired(_runs(), "safegil", "bc")[0]
    assert p["pairs"] == 6 and p["demos"] == 5
    assert p["a_mean"] == pytest.approx(0.25) and p["b_mean"] == pytest.approx(0.55)
    assert p["ratio"] == pytest.approx(0.25 / 0.55) and p["diff"] == pytest.approx(-0.3)
    assert p["a_lower"] == 6 and p["diff_lo"] <= -0.3 <= p["diff_hi"]


def test_demo_table_gives_the_pooled_cell_its_interval_clipped_to_rates_and_a_row_per_pilot():
    from crazy_safegil.demo import pooled
    from crazy_safegil.demo.config import EVAL_SCENES, DemoConfig, DemoResult
    from crazy_safegil.demo.report import table_markdown

    # pilot 0's seeds collide 0.1, 0.2, 0.3 (mean 0.2), pilot 7's 0.6 each: pooled 0.4
    runs = [{"pilot": p, "method": m, "course": c, "demos": 5, "seed": s, "dmax": 0.3 if m == "safegil" else 0.0,
             "trials": 40, "collision_rate": (0.1 * (s + 1) if p == 0 else 0.6), "goal_rate": 0.0,
             "timeout_rate": 0.0, "time_to_goal_s": None}
            for p in (0, 7) for m in ("bc", "safegil") for c in EVAL_SCENES for s in range(3)]
    res = DemoResult(config={}, pooled=pooled.summary(runs, DemoConfig(demos=(5,), pilots=2, seeds=3)))
    rows = table_markdown(res).splitlines()
    assert rows[2].startswith("| **BC** | pooled | **40 %** [")
    assert rows[3].count("| 20 %") == len(EVAL_SCENES) and rows[4].count("| 60 %") == len(EVAL_SCENES)
    lo = res.pooled["table"]["collision_rate"]["bc"]["w11"]["lo"]
    assert 0.1 <= lo < 0.4          # resampled means stay within the runs' rates


def test_study_table_clips_a_rates_interval_to_what_a_rate_can_be():
    from crazy_safegil.study.report import _ci

    row = {"collision_rate_mean": 0.98, "collision_rate_lo": 0.96, "collision_rate_hi": 1.01,
           "cost_mean": 1.0, "cost_lo": -0.5, "cost_hi": 2.5}
    assert _ci(row, "collision_rate") == "0.98 [0.96, 1.00]"
    assert _ci(row, "cost") == "1.00 [0.00, 2.50]"         # a cost (a sum of distances) is never negative
