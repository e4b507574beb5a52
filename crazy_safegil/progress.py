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


# ------------------------------------------------------------------ -q / -v

QUIET, NORMAL, VERBOSE = -1, 0, 1


def add_verbosity(parser, what: str = "progress lines", quiet: str | None = None, verbose: str | None = None) -> None:
    """-q/--quiet and -v/--verbose, the same on every command whose output is long."""
    g = parser.add_mutually_exclusive_group()
    g.add_argument("-q", "--quiet", action="store_true", help=quiet or f"no {what}: the result and errors only")
    g.add_argument("-v", "--verbose", action="store_true",
                   help=verbose or f"all {what} (by default a counted loop, such as epochs, prints a line per tenth)")


def level(args) -> int:
    return QUIET if getattr(args, "quiet", False) else VERBOSE if getattr(args, "verbose", False) else NORMAL


class Lines:
    """A command's progress lines at its verbosity, as the `progress(text)` callable the libraries
    take: nothing when quiet; every line when verbose; by default every uncounted line and, of a
    counted loop (a line per epoch), the first, the last and one per tenth (`due`)."""

    def __init__(self, verbosity: int = NORMAL, stream=None, indent: str = "  "):
        self.verbosity, self.stream, self.indent = verbosity, stream, indent

    def __call__(self, text: str) -> None:
        if self.verbosity > QUIET:
            print(f"{self.indent}{text}", file=self.stream if self.stream is not None else sys.stderr, flush=True)

    def due(self, k: int, n: int) -> bool:
        """Whether the line of step k (1-based) of n is shown."""
        if self.verbosity >= VERBOSE:
            return True
        return self.verbosity > QUIET and (k in (1, n) or k % max(1, -(-n // PLAIN_STEPS)) == 0)


def due(progress, k: int, n: int) -> bool:
    """Whether `progress` shows the line of step k of n: Lines says; any other callable shows all."""
    f = getattr(progress, "due", None)
    return bool(progress) and (f(k, n) if f is not None else True)
