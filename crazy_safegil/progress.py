"""The progress of a long-running command (training, flash verification): a rich progress bar when
its stream is a terminal, else one plain line per tenth of the work (a log or a pipe gets a few
lines, not a carriage-return bar)."""
from __future__ import annotations

import sys
import time

PLAIN_STEPS = 10           # the plain form prints a line at its first call and at every tenth of the total


class ProgressBar:
    """`with ProgressBar("training", unit="steps") as bar: bar(done, total)`, from one thread."""

    def __init__(self, label: str, stream=None, unit: str = "steps"):
        from rich.console import Console

        self.label, self.unit = label, unit
        self.console = Console(file=stream if stream is not None else sys.stderr)
        self._rich = None
        self._task = None
        self._shown = -1                 # the last tenth printed (plain form)
        self._t0 = time.monotonic()

    def __enter__(self) -> "ProgressBar":
        self._t0 = time.monotonic()
        if self.console.is_terminal:
            from rich.progress import (
                BarColumn,
                MofNCompleteColumn,
                Progress,
                TaskProgressColumn,
                TimeElapsedColumn,
                TimeRemainingColumn,
            )

            self._rich = Progress("[progress.description]{task.description}", BarColumn(), TaskProgressColumn(),
                                  MofNCompleteColumn(), self.unit, TimeElapsedColumn(), TimeRemainingColumn(),
                                  console=self.console)
            self._rich.start()
            self._task = self._rich.add_task(self.label, total=None)
        return self

    def __call__(self, done: int, total: int) -> None:
        if self._rich is not None:
            self._rich.update(self._task, completed=done, total=total)
            return
        tenth = PLAIN_STEPS * done // total if total > 0 else PLAIN_STEPS
        if tenth != self._shown:
            self._shown = tenth
            self.console.file.write(f"{self.label}: {100 * done // max(total, 1):3d}% ({done}/{total} {self.unit}, "
                                    f"{time.monotonic() - self._t0:.0f} s)\n")
            self.console.file.flush()

    def __exit__(self, *exc) -> None:
        if self._rich is not None:
            self._rich.stop()
            self._rich = None
