"""`safegil pad`: what a gamepad's axes and buttons do, and the mapping file `fly --mapping` takes.

The pure part: which axis moved most from its resting value (moved_axis), the mapping an
assignment makes (build_mapping), assignments written as text (parse_assignments). The pad part
reads pygame's joystick events (PadReader, as GamepadPilot reads them) and asks for one function
at a time (assign): "push the stick you want for roll to the right", "press the button for take
off". The file is checked by the app's own loader (Mapping.load) before it is put in place.

A stick is asked for in the direction that makes its command positive (roll right, pitch forward,
yaw right, height up): an axis that reads negative that way is marked inverted. Triggers rest at
-1, so movement is measured from the values read at the start, not from 0.
"""
from __future__ import annotations

import json
import math
import tempfile
import time
from dataclasses import asdict
from pathlib import Path

from crazy_safegil.errors import UserError
from crazy_safegil.files import MADE_BY, atomic_write_bytes, check_new_file
from crazy_safegil.teleop.sticks import BUTTON_ACTIONS, Mapping

# function -> (Mapping's axis field, its invert field, the way to push the stick)
STICKS = {
    "roll": ("roll_axis", "invert_roll", "to the RIGHT (roll right)"),
    "pitch": ("pitch_axis", "invert_pitch", "FORWARD, away from you (pitch forward)"),
    "yaw": ("yaw_axis", "invert_yaw", "to the RIGHT (turn right)"),
    "height": ("height_axis", "invert_height", "UP, away from you (climb)"),
}
ACTIONS = {
    "takeoff": "take off",
    "land": "land",
    "estop": "the emergency stop (cuts the motors)",
    "guidance": "guidance on / off",
    "episode": "episode start / stop",
    "quit": "quit (ends the session)",
}
assert set(ACTIONS) == set(BUTTON_ACTIONS)
MOVED = 0.5           # an axis this far from rest (of pygame's -1..1) is the one meant
AT_REST = 0.25        # ... and back within this of rest, the sticks are let go
POLL_S = 0.01


# ---------------------------------------------------------------------- pure functions
def moved_axis(rest: dict[int, float], now: dict[int, float], exclude=(), threshold: float = MOVED):
    """(axis, its displacement from rest) of the axis that moved most, not in `exclude`, if it moved
    at least `threshold`; else None. An axis missing from `rest` rests at 0."""
    best = None
    for axis, value in now.items():
        if axis in exclude or not math.isfinite(value):
            continue
        moved = value - rest.get(axis, 0.0)
        if abs(moved) >= threshold and (best is None or abs(moved) > abs(best[1])):
            best = (axis, moved)
    return best


def all_at_rest(rest: dict[int, float], now: dict[int, float], within: float = AT_REST) -> bool:
    return all(abs(v - rest.get(a, 0.0)) < within for a, v in now.items() if math.isfinite(v))


def build_mapping(sticks: dict[str, tuple[int, bool]], buttons: dict[str, int], base: Mapping = Mapping(),
                  pad_name: str | None = None) -> dict:
    """The mapping file's JSON object: `sticks` (function -> (axis, inverted)) and `buttons`
    (action -> button) over `base` (which gives everything not assigned: dead band, expo, rates).
    A bad or doubled assignment is a UserError (Mapping's own checks)."""
    unknown = (set(sticks) - set(STICKS)) | (set(buttons) - set(ACTIONS))
    if unknown:
        raise UserError(f"unknown function {sorted(unknown)[0]!r}: use {', '.join([*STICKS, *ACTIONS])}")
    fields = asdict(base)
    for function, (axis, inverted) in sticks.items():
        axis_field, invert_field, _ = STICKS[function]
        fields[axis_field], fields[invert_field] = axis, bool(inverted)
    fields["buttons"] = {**base.buttons, **buttons}
    Mapping(**fields)                                   # the checks, before anything is written
    head = {"made_by": MADE_BY, "_written_by": "safegil pad"}
    if pad_name:
        head["_pad"] = pad_name.strip()
    return {**head, **fields}


def parse_assignments(text: str) -> tuple[dict[str, tuple[int, bool]], dict[str, int]]:
    """"roll=3,pitch=-4,takeoff=0,...": a stick's axis (a leading minus: inverted, -0 too) or an
    action's button; (sticks, buttons) for build_mapping."""
    sticks, buttons = {}, {}
    for part in (p.strip() for p in text.split(",")):
        if not part:
            continue
        name, sep, value = (s.strip() for s in part.partition("="))
        digits = value[1:] if value.startswith("-") else value
        if not sep or not digits.isdigit():
            raise UserError(f"--from-assignments: {part!r} is not FUNCTION=NUMBER (e.g. roll=3, pitch=-4, takeoff=0)")
        if name in STICKS:
            sticks[name] = (int(digits), value.startswith("-"))
        elif name in ACTIONS:
            if value.startswith("-"):
                raise UserError(f"--from-assignments: {part!r}: a button has no direction; drop the minus")
            buttons[name] = int(digits)
        else:
            raise UserError(f"--from-assignments: unknown function {name!r}; use {', '.join([*STICKS, *ACTIONS])}")
    return sticks, buttons


def describe(data: dict) -> list[str]:
    """The mapping file's assignments, one line each."""
    lines = [f"{f:>8}: axis {data[a]}{' (inverted)' if data[i] else ''}" for f, (a, i, _) in STICKS.items()]
    lines += [f"{a:>8}: button {data['buttons'][a]}" for a in ACTIONS]
    return lines


def write_mapping(path, data: dict, overwrite: bool) -> Path:
    """Write the mapping file atomically, once the app's loader (Mapping.load) has read these very
    bytes back; an existing file is replaced only with `overwrite` and when this project wrote it."""
    path = check_new_file(path, overwrite)
    body = (json.dumps(data, indent=2) + "\n").encode()
    with tempfile.TemporaryDirectory() as tmp:
        trial = Path(tmp) / "mapping.json"
        trial.write_bytes(body)
        Mapping.load(trial)
    atomic_write_bytes(path, body)
    return path


# ---------------------------------------------------------------------- the pad
class PadGone(UserError):
    pass


class PadReader:
    """One pad's axes (-1..1) and held buttons, from pygame's joystick events (read with pump())."""

    def __init__(self, index: int = 0, wait_s: float = 5.0):
        import pygame

        from crazy_safegil.teleop.pilots import init_pygame

        init_pygame()
        deadline = time.monotonic() + wait_s
        while pygame.joystick.get_count() <= index:
            pygame.event.get()                       # hot-plug shows after a pump
            if time.monotonic() > deadline:
                found = pygame.joystick.get_count()
                raise UserError(f"no gamepad {index} within {wait_s:g} s ({found} found): plug one in"
                                + (f", or give --pad 0..{found - 1}" if found else ""))
            time.sleep(POLL_S)
        self.pad = pygame.joystick.Joystick(index)
        self.instance_id = self.pad.get_instance_id()
        self.name = self.pad.get_name()
        self.axes = {i: float(self.pad.get_axis(i)) for i in range(self.pad.get_numaxes())}
        self.buttons = {i for i in range(self.pad.get_numbuttons()) if self.pad.get_button(i)}
        self.n_buttons = self.pad.get_numbuttons()

    def pump(self) -> list[tuple[str, int, float]]:
        """Read pygame's queue: ("axis", n, value), ("down", n, 1) and ("up", n, 0) of this pad."""
        import pygame

        changes = []
        for ev in pygame.event.get():
            if ev.type == pygame.JOYDEVICEREMOVED and ev.instance_id == self.instance_id:
                raise PadGone(f"the gamepad ({self.name}) was unplugged: plug it in and run `safegil pad` again")
            if getattr(ev, "instance_id", None) != self.instance_id:
                continue
            if ev.type == pygame.JOYAXISMOTION:
                self.axes[ev.axis] = float(ev.value)
                changes.append(("axis", ev.axis, float(ev.value)))
            elif ev.type == pygame.JOYBUTTONDOWN:
                self.buttons.add(ev.button)
                changes.append(("down", ev.button, 1.0))
            elif ev.type == pygame.JOYBUTTONUP:
                self.buttons.discard(ev.button)
                changes.append(("up", ev.button, 0.0))
        return changes


class PlainUI:
    """Plain lines (stdout not a terminal): one line per prompt and per answer; `watch` adds one
    line per change of the pad (axes in steps of 0.1)."""

    def __init__(self, out=None, watch: bool = False):
        import sys

        self.out = out or sys.stdout
        self.watch = watch
        self._shown: dict[int, float] = {}

    def start(self, reader: PadReader) -> None:
        self.say(f"pad: {reader.name.strip()} ({len(reader.axes)} axes, {reader.n_buttons} buttons)")
        self._shown = {a: round(v, 1) for a, v in reader.axes.items()}

    def say(self, text: str) -> None:
        print(text, file=self.out, flush=True)

    def ask(self, function: str, text: str) -> None:
        self.say(text)

    def got(self, function: str, text: str) -> None:
        self.say(f"  {function}: {text}")

    def show(self, reader: PadReader, changes) -> None:
        if not self.watch:
            return
        for kind, n, value in changes:
            if kind == "axis":
                if round(value, 1) != self._shown.get(n):
                    self._shown[n] = round(value, 1)
                    self.say(f"axis {n}: {value:+.2f}")
            else:
                self.say(f"button {n} {kind}")

    def stop(self) -> None:
        pass


class RichUI(PlainUI):
    """A live panel on a terminal (rich): every axis as a bar with its value, the buttons held, and
    the current question; answers are printed above it as they come."""

    def __init__(self, console=None):
        from rich.console import Console

        super().__init__()
        self.console = console or Console()
        self._live = None
        self._question = ""
        self._name = ""

    def start(self, reader: PadReader) -> None:
        from rich.live import Live

        self._name = f"{reader.name.strip()} ({len(reader.axes)} axes, {reader.n_buttons} buttons)"
        self._live = Live(self.render(reader), console=self.console, refresh_per_second=20, transient=False)
        self._live.start()

    def say(self, text: str) -> None:
        self.console.print(text, highlight=False)

    def ask(self, function: str, text: str) -> None:
        self._question = text

    def got(self, function: str, text: str) -> None:
        self._question = ""
        self.say(f"  {function}: {text}")

    def render(self, reader: PadReader):
        from rich.console import Group
        from rich.table import Table
        from rich.text import Text

        table = Table(title=self._name, title_justify="left", show_header=False, box=None)
        width = 20
        for axis, value in sorted(reader.axes.items()):
            filled = round((max(-1.0, min(1.0, value)) + 1.0) / 2.0 * width)
            table.add_row(f"axis {axis}", f"{value:+.2f}", Text("|" + "#" * filled + "." * (width - filled) + "|"))
        table.add_row("buttons held", " ".join(str(b) for b in sorted(reader.buttons)) or "-", "")
        return Group(table, Text(self._question, style="bold")) if self._question else table

    def show(self, reader: PadReader, changes) -> None:
        if self._live is not None:
            self._live.update(self.render(reader))

    def stop(self) -> None:
        if self._live is not None:
            self._live.stop()
            self._live = None


def _farthest(rest: dict[int, float], now: dict[int, float], changes) -> dict[int, float]:
    """Each axis at its farthest from rest within the pump's `changes` (a quick flick there and back
    between two pumps still counts), else as it is now."""
    seen = dict(now)
    for kind, n, value in changes:
        if kind == "axis" and abs(value - rest.get(n, 0.0)) > abs(seen.get(n, 0.0) - rest.get(n, 0.0)):
            seen[n] = value
    return seen


def _wait(reader: PadReader, ui, wait_s: float, done, what: str):
    """Pump the pad and show it until done() returns something (returned), at most wait_s."""
    deadline = time.monotonic() + wait_s
    while True:
        changes = reader.pump()
        ui.show(reader, changes)
        found = done(changes)
        if found is not None:
            return found
        if time.monotonic() > deadline:
            raise UserError(f"{what} within {wait_s:g} s: run `safegil pad` again (a --wait of more seconds "
                            f"gives more time)")
        time.sleep(POLL_S)


def assign(reader: PadReader, ui, wait_s: float = 30.0, sticks: bool = True, buttons: bool = True):
    """Ask for each stick function, then each action, on the pad: (sticks, buttons) for
    build_mapping. Each waits at most wait_s; the sticks are read from their resting values at the
    start (leave them centred) and must be let go between questions."""
    ui.say("leave the sticks centred and the triggers released")
    reader.pump()
    rest = dict(reader.axes)
    got_sticks: dict[str, tuple[int, bool]] = {}
    got_buttons: dict[str, int] = {}
    for function, (_, _, how) in (STICKS.items() if sticks else ()):
        ui.ask(function, f"move the stick you want for {function}: push it {how}")
        used = {axis for axis, _ in got_sticks.values()}

        def stick_moved(changes, used=used):
            return moved_axis(rest, _farthest(rest, reader.axes, changes), used)

        axis, moved = _wait(reader, ui, wait_s, stick_moved, f"no stick was moved for {function}")
        got_sticks[function] = (axis, moved < 0)
        ui.got(function, f"axis {axis}{' (inverted)' if moved < 0 else ''}")
        _wait(reader, ui, wait_s, lambda _c: True if all_at_rest(rest, reader.axes) else None,
              "the sticks did not come back to rest")
    for action, what in (ACTIONS.items() if buttons else ()):
        ui.ask(action, f"press the button for {what}")
        used = set(got_buttons.values())
        held = set(reader.buttons)                  # a button held since before the question is not an answer

        def pressed(changes, used=used, held=held):
            return next((n for kind, n, _ in changes if kind == "down" and n not in used and n not in held), None)

        button = _wait(reader, ui, wait_s, pressed, f"no button was pressed for {action}")
        got_buttons[action] = button
        ui.got(action, f"button {button}")
        _wait(reader, ui, wait_s, lambda _c, b=button: True if b not in reader.buttons else None,
              f"button {button} was not released")
    return got_sticks, got_buttons


def watch(reader: PadReader, ui, duration_s: float = 0.0) -> None:
    """Show the pad until duration_s has passed (0: until Ctrl-C)."""
    end = time.monotonic() + duration_s if duration_s > 0 else math.inf
    ui.say("move the sticks and press the buttons; Ctrl-C ends" if duration_s <= 0 else
           f"move the sticks and press the buttons ({duration_s:g} s)")
    while time.monotonic() < end:
        ui.show(reader, reader.pump())
        time.sleep(POLL_S)
