"""benchmarks/demo_targets.py: the issue-13 targets read from a demo results.json."""
from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import pytest

from crazy_safegil.demo.config import EVAL_SCENES

_SPEC = importlib.util.spec_from_file_location(
    "demo_targets", Path(__file__).resolve().parents[1] / "benchmarks" / "demo_targets.py")
T = importlib.util.module_from_spec(_SPEC)
_SPEC.loader.exec_module(T)


def _results(tmp_path, safegil_unseen):
    runs = []
    for seed in range(4):
        for course in EVAL_SCENES:
            unseen = course in ("w23", "w22c")
            rates = {"bc": 0.2 if unseen else 0.0, "safegil": safegil_unseen if unseen else 0.05, "bc+filter": 0.0}
            for method, c in rates.items():
                for demos in (2, 8):        # the table is read at the largest count only
                    runs.append({"method": method, "course": course, "demos": demos, "seed": seed, "trials": 40,
                                 "collision_rate": c + (0.3 if demos == 2 else 0.0) + 0.01 * seed,
                                 "goal_rate": 1.0 - c, "timeout_rate": 0.0})
    path = tmp_path / "results.json"
    path.write_text(json.dumps({"runs": runs}))
    return path


def test_the_unseen_ratio_decides_the_one_third_target(tmp_path, capsys):
    assert T.main([str(_results(tmp_path, 0.02)), "--draws", "200"]) == 0
    out = capsys.readouterr().out
    assert "holds: SAFE-GIL <= 1/3 of BC" in out and "FAILS" not in out
    assert T.main([str(_results(tmp_path, 0.10)), "--draws", "200"]) == 0
    out = capsys.readouterr().out
    assert "FAILS: SAFE-GIL <= 1/3 of BC" in out and "ratio 0.53 " in out   # (0.10 + 0.015) / (0.2 + 0.015)


def test_ratio_interval_brackets_the_ratio_of_means():
    r, lo, hi = T.ratio_interval([0.1, 0.2, 0.3], [0.4, 0.6, 0.8], draws=500)
    assert r == pytest.approx(1 / 3) and lo <= r <= hi


def test_a_missing_file_is_one_error_line(tmp_path, capsys):
    assert T.main([str(tmp_path / "none.json")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "run `safegil demo`" in err[0]
