"""-q / -v on the commands whose output is long (issue 33 item 3): one pair of options, one meaning."""
from __future__ import annotations

import subprocess
import sys

import pytest

from crazy_safegil import cli
from crazy_safegil.progress import NORMAL, QUIET, VERBOSE, Lines

LONG_OUTPUT = ("fly", "reach", "study", "guidance build", "train")


def _parser(path: str):
    p = cli.build_parser(path.split()[0])
    for name in path.split():
        p = next(a for a in p._actions if a.__class__.__name__ == "_SubParsersAction").choices[name]
    return p


@pytest.mark.parametrize("path", LONG_OUTPUT)
def test_long_output_commands_take_q_and_v(path):
    flags = {o for a in _parser(path)._actions for o in a.option_strings}
    assert {"-q", "--quiet"} <= flags
    if path != "train":               # train's one progress bar has nothing more to show
        assert {"-v", "--verbose"} <= flags


def test_lines_show_a_tenth_of_a_counted_loop_by_default():
    shown = {v: [k for k in range(1, 41) if Lines(v).due(k, 40)] for v in (QUIET, NORMAL, VERBOSE)}
    assert shown[QUIET] == []
    assert shown[VERBOSE] == list(range(1, 41))
    assert shown[NORMAL] == [1, 4, 8, 12, 16, 20, 24, 28, 32, 36, 40]


def _build(tmp_path, *flags):
    r = subprocess.run([sys.executable, "-m", "crazy_safegil.cli", "guidance", "build", "--scene", "empty",
                        "--cell", "0.5", "--v-points", "5", "--levels", "2", "--samples", "2000", "--epochs", "20",
                        "--no-compile", "--out", str(tmp_path / "g"), "--force", *flags],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-2000:]
    return r


def test_guidance_build_prints_a_line_per_tenth_all_with_v_none_with_q(tmp_path):
    epochs = {flag: _build(tmp_path, *flag).stderr.count("distil epoch") for flag in ((), ("-v",), ("-q",))}
    assert epochs == {(): 11, ("-v",): 20, ("-q",): 0}
    assert "guidance for scene empty" in _build(tmp_path, "-q").stdout      # the result, even when quiet
