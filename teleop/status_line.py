"""What `safegil fly` prints while it flies: a live status line on a terminal, one line per event
otherwise (a pipe, a file, a test), and the same episode and loop lines in the end summary.

The app tells a `FlightDisplay` (its teleop.app.FlightObserver) what happens as it happens: take-off,
the start of an episode, a crash (with where), a landing, the end of an episode. On a terminal
(rich.live) the event lines scroll above one status line, redrawn a few times a second: state
(idle / take-off / flying / landing / crashed), episode k of n, battery (V), link quality and the
open episode's missed telemetry, height (m), V and |d| (deg) when guided, the safety filter. Not a
terminal: one plain line per event, no status line. The app's warnings (a gap in the telemetry, a
lost link, a low battery, a signal) are shown as event lines too, in order with the rest, while
the display is open.
"""
from __future__ import annotations

import logging
import math
import sys
import time

import numpy as np

from crazy_safegil.teleop.app import EpisodeSummary, FlightObserver, FlightStatus, LoopStats

# Redraw the status line every this many loop steps (10 Hz at 100 Hz): a redraw costs the loop
# about 0.1 ms (p99 0.2 ms, measured on a 130-column terminal), and a person reads no faster.
REDRAW_EVERY = 10
STATE_NAMES = {"idle": "idle", "takeoff": "take-off", "flying": "flying", "landing": "landing",
               "crashed": "crashed"}
_STATE_STYLE = {"idle": "dim", "takeoff": "yellow", "flying": "bold green", "landing": "yellow",
                "crashed": "bold red"}


def episode_line(e: EpisodeSummary) -> str:
    """An episode as the session reports it: at its end and in the summary."""
    # V exists only where a value model ran (guided, or V recorded); "nan m" told the pilot nothing
    value = f", mean V {e.mean_value_m:.3f} m" if math.isfinite(e.mean_value_m) else ""
    return f"episode {e.index}: {e.outcome}, {e.frames} steps, closest approach {e.min_clearance_m:.3f} m{value}"


def loop_line(stats: LoopStats) -> str | None:
    """The 100 Hz loop's timing over the session (None before a second step)."""
    p = np.array(stats.periods_s[1:]) * 1000
    if not len(p):
        return None
    jitter = np.abs(p - 10.0)
    return (f"loop: {len(p)} steps, period p50 {np.median(p):.2f} ms, "
            f"|jitter| p99 {np.percentile(jitter, 99):.2f} ms, "
            f"CPU per step p50 {1e6 * np.median(stats.cpu_s):.0f} us, overruns {stats.overruns}")


def _num(v: float, fmt: str) -> str:
    if v is None or not math.isfinite(v):
        return "-"
    return format(0.0 if abs(v) < 0.005 else v, fmt)        # no "-0.00" for a drone on the floor


def render(s: FlightStatus, width: int | None = None):
    """The status line of `s` (a rich Text), cut to `width` characters (a terminal's: one line, not
    wrapped onto a second that the next redraw would leave behind)."""
    from rich.text import Text

    line = Text(no_wrap=True, overflow="ellipsis")
    line.append(f"{STATE_NAMES.get(s.state, s.state):<8}", style=_STATE_STYLE.get(s.state, ""))
    line.append(f"  episode {s.episode} of {s.episodes}")
    line.append(f"  battery {_num(s.vbat_v, '.2f')} V")
    if s.link_lost:
        line.append("  link LOST", style="bold red")
    else:
        line.append(f"  link {'ok' if s.link_quality is None else _num(s.link_quality, '.0f') + ' %'}")
    line.append(f"  missed {s.telemetry_missed}", style="yellow" if s.telemetry_missed else "")
    line.append(f"  height {_num(s.height_m, '.2f')} m")
    if not s.guided:
        line.append("  unguided", style="dim")
    elif s.state == "flying":        # V and d* are the flying steps' (take-off and landing fly level)
        line.append(f"  V {_num(s.value_m, '+.2f')} m  |d| {_num(s.d_deg, '.1f')} deg")
    else:
        line.append("  V -  |d| -", style="dim")
    on = s.filtered and s.state == "flying"
    line.append("  filter ON" if on else "  filter off", style="bold magenta" if on else "dim")
    if width is not None:
        line.truncate(max(1, width - 1), overflow="ellipsis")
    return line


class FlightDisplay(FlightObserver):
    """The flight as events and a status line on `console` (a rich Console). A console that is not
    a terminal gets the plain form: each event one line, no status line, no colour. Use it as a
    context manager around the session (it starts and stops the live line and takes the app's
    warnings)."""

    def __init__(self, console=None):
        from rich.console import Console

        self.console = console if console is not None else Console()
        self.live = None
        self._t0 = time.monotonic()
        self._n = 0
        self._state = "idle"
        self._handler = None

    @property
    def is_terminal(self) -> bool:
        return self.console.is_terminal

    def __enter__(self) -> "FlightDisplay":
        self._t0 = time.monotonic()
        if self.is_terminal:
            from rich.live import Live

            # Drawn from the loop (step), not by rich's own refresh thread: it then costs the loop a
            # render every REDRAW_EVERY steps, at a known point, and nothing in between.
            self.live = Live(console=self.console, auto_refresh=False, transient=True)
            self.live.start()
        self._handler = _EventLines(self)
        logger = logging.getLogger("crazy_safegil")
        self._propagate = logger.propagate
        logger.addHandler(self._handler)
        logger.propagate = False          # shown here, not a second time by the root logger
        return self

    def __exit__(self, *exc) -> None:
        logger = logging.getLogger("crazy_safegil")
        logger.removeHandler(self._handler)
        logger.propagate = self._propagate
        if self.live is not None:
            self.live.stop()
            self.live = None

    def event(self, text: str, style: str = "") -> None:
        """One event line, stamped with the session's time (s)."""
        line = f"{time.monotonic() - self._t0:7.2f} s  {text}"
        if self.is_terminal:
            self.console.print(line, style=style, markup=False, highlight=False)
        else:
            # One line, flushed: a pipe or a log file sees each event when it happens.
            self.console.file.write(line + "\n")
            self.console.file.flush()

    # FlightObserver
    def state_changed(self, app, state, why):
        before, self._state = self._state, state
        if state == "takeoff":
            self.event(f"take-off (episode {app.status().episode} of {app.cfg.episodes})", "yellow")
        elif state == "landing":
            self.event(f"landing ({why})" if why else "landing", "yellow")
        elif state == "idle" and before == "landing":
            self.event("landed")

    def ready(self, app):
        vbat = app.status().vbat_v
        battery = f", battery {vbat:.2f} V" if math.isfinite(vbat) else ""
        hint = getattr(app.pilot, "ready_hint", "")
        self.event(f"ready: connected, telemetry flowing{battery}" + (f"; {hint}" if hint else ""), "green")

    def episode_started(self, app, index, seed):
        self.event(f"episode {index}: started ({len(app.episodes) + 1} of {app.cfg.episodes}, seed {seed})")

    def crashed(self, app, index, xyz_m):
        where = ", ".join(_num(v, ".2f") for v in xyz_m)
        during = f"episode {index}" if index is not None else \
            "during take-off" if app.state == "takeoff" else "no episode recording"
        self.event(f"CRASH at ({where}) m, {during}", "bold red")

    def episode_ended(self, app, summary):
        self.event(episode_line(summary), "bold")

    def step(self, app):
        if self.live is None:
            return
        self._n += 1
        if self._n % REDRAW_EVERY == 1:
            self.live.update(render(app.status(), self.console.width), refresh=True)


class _EventLines(logging.Handler):
    """The app's warnings (crazy_safegil's loggers) as event lines of the display."""

    def __init__(self, display: FlightDisplay):
        super().__init__(logging.WARNING)
        self.display = display

    def emit(self, record: logging.LogRecord) -> None:
        try:
            text = record.getMessage()
            if record.exc_info:
                text += " (" + logging.Formatter().formatException(record.exc_info).splitlines()[-1] + ")"
            self.display.event(f"{record.levelname.lower()}: {text}", "yellow")
        except OSError:
            # The display's stream is gone (a closed pipe: `safegil fly ... | head`): the warning
            # goes to stderr as one line, not logging's traceback of the failed write.
            try:
                print(f"{record.levelname.lower()}: {record.getMessage()}", file=sys.stderr, flush=True)
            except OSError:
                pass
        except Exception:  # noqa: BLE001 - logging's own rule: a failing handler reports, never raises
            self.handleError(record)


def for_stdout() -> FlightDisplay:
    """The display on stdout: the live line when it is a terminal, else one line per event."""
    from rich.console import Console

    return FlightDisplay(Console(file=sys.stdout))
