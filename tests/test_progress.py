"""Long-running commands' progress (issue 32 item 1): a rich bar on a terminal, one line per tenth
of the work otherwise (no carriage-return bar in a log or a pipe)."""
from __future__ import annotations

import io
import re

from test_dataset import record

import crazy_safegil.train.policy as P


class Terminal(io.StringIO):
    def isatty(self) -> bool:
        return True


def test_progress_bar_on_a_terminal_and_plain_lines_elsewhere():
    from crazy_safegil.progress import ProgressBar

    plain = io.StringIO()
    with ProgressBar("verifying", plain, unit="pages") as bar:
        for k in range(1, 41):
            bar(k, 40)
    lines = plain.getvalue().splitlines()
    assert "\r" not in plain.getvalue() and len(lines) == 11            # the start, then each tenth
    assert lines[0].startswith("verifying:   2% (1/40 pages")
    assert re.fullmatch(r"verifying:  10% \(4/40 pages, \d+ s\)", lines[1]) and "100% (40/40 pages" in lines[-1]
    tty = Terminal()
    with ProgressBar("training", tty) as bar:
        bar(50, 100)
        bar(100, 100)
    shown = re.sub(r"\x1b\[[0-9;?]*[A-Za-z]", "", tty.getvalue())
    assert "training" in shown and "━" in shown and "100/100 steps" in shown


def test_training_progress_in_a_log_is_lines(tmp_path):
    record(tmp_path / "ds", episodes=2, frames=30)
    log = io.StringIO()
    P.train_run([tmp_path / "ds"], tmp_path / "run", P.TrainConfig(steps=40, hidden=(4,), seed=0, val_frac=0.0),
                progress=log, plot=False)
    text = log.getvalue()
    assert "\r" not in text, text[:200]
    lines = text.splitlines()
    assert lines[-1].startswith("training: 100% (40/40 steps") and all(ln.startswith("training: ") for ln in lines)
