"""benchmarks/demo_targets.py: issue 31's targets read from a demo results.json (pooled over pilots)."""
from __future__ import annotations

import importlib.util
import json
from pathlib import Path

from crazy_safegil.demo.config import EVAL_SCENES

_SPEC = importlib.util.spec_from_file_location(
    "demo_targets", Path(__file__).resolve().parents[1] / "benchmarks" / "demo_targets.py")
T = importlib.util.module_from_spec(_SPEC)
_SPEC.loader.exec_module(T)


def _results(tmp_path, safegil_unseen):
    runs = []
    for pilot in (0, 1000, 2000):
        for seed in range(4):
            for course in EVAL_SCENES:
                unseen = course in ("w23", "w22c")
                rates = {"bc": 0.2 if unseen else 0.0, "safegil": safegil_unseen if unseen else 0.05,
                         "bc+filter": 0.0}
                for method, c in rates.items():
                    for demos in (2, 5):        # the table is read at table_demos only
                        rate = c + (0.3 if demos == 2 else 0.0) + 0.01 * seed + 0.002 * pilot / 1000
                        runs.append({"pilot": pilot, "method": method, "course": course, "demos": demos,
                                     "seed": seed, "dmax": 0.3 if method == "safegil" else 0.0, "trials": 40,
                                     "collision_rate": rate, "goal_rate": 1.0 - rate, "timeout_rate": 0.0,
                                     "time_to_goal_s": 9.0})
    path = tmp_path / "results.json"
    path.write_text(json.dumps({"runs": runs, "config": {"table_demos": 5, "demos": [2, 5], "dmax": 0.3}}))
    return path


def test_the_pooled_unseen_ratio_decides_the_one_half_target(tmp_path, capsys):
    assert T.main([str(_results(tmp_path, 0.02))]) == 0
    out = capsys.readouterr().out
    assert "holds: SAFE-GIL <= 1/2 of BC" in out and "3 pilots x 4 seeds" in out
    assert T.main([str(_results(tmp_path, 0.15))]) == 0
    out = capsys.readouterr().out
    # (0.15 + 0.015 + 0.002) / (0.2 + 0.015 + 0.002)
    assert "FAILS: SAFE-GIL <= 1/2 of BC" in out and "ratio 0.77 " in out


def test_a_missing_file_or_a_results_file_without_pilots_is_one_error_line(tmp_path, capsys):
    assert T.main([str(tmp_path / "none.json")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "run `safegil demo`" in err[0]
    old = tmp_path / "old.json"
    old.write_text(json.dumps({"runs": [{"method": "bc", "course": "w11", "demos": 8, "seed": 0}], "config": {}}))
    assert T.main([str(old)]) == 2
    assert len(capsys.readouterr().err.strip().splitlines()) == 1
