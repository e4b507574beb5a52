"""`safegil pad` (issue 32 item 5): the pad's axes and buttons shown, a mapping assigned on the pad
itself (SDL's virtual joystick, tests/sdl_pad.py) and written as a file `fly --mapping` loads."""
from __future__ import annotations

import io
import json

import pygame
import pytest
from sdl_pad import PADS

from crazy_safegil import cli
from crazy_safegil.errors import UserError
from crazy_safegil.teleop import pad_setup
from crazy_safegil.teleop.pilots import GamepadPilot
from crazy_safegil.teleop.sticks import Mapping


def test_the_axis_that_moved_most_from_rest():
    rest = {0: 0.0, 1: 0.0, 2: -1.0, 3: 0.02}
    assert pad_setup.moved_axis(rest, {0: 0.1, 1: -0.2, 2: -1.0, 3: 0.0}) is None       # jitter, a trigger at rest
    assert pad_setup.moved_axis(rest, {0: 0.6, 1: -0.9, 2: -1.0, 3: 0.0}) == (1, -0.9)
    assert pad_setup.moved_axis(rest, {0: 0.6, 1: -0.9, 2: 1.0, 3: 0.0}) == (2, 2.0)     # a trigger pressed
    assert pad_setup.moved_axis(rest, {0: 0.6, 1: -0.9, 2: 1.0}, exclude={1, 2}) == (0, 0.6)
    assert pad_setup.all_at_rest(rest, {0: 0.1, 2: -0.9}) and not pad_setup.all_at_rest(rest, {2: 0.0})
    # A real pad's flick there and back between two reads: its events still name the axis.
    flick = [("axis", 1, 0.4), ("axis", 1, -0.9), ("axis", 1, 0.0), ("down", 3, 1.0)]
    assert pad_setup.moved_axis(rest, pad_setup._farthest(rest, {0: 0.0, 1: 0.0}, flick)) == (1, -0.9)


def test_assignments_build_a_mapping_the_app_loads(tmp_path):
    sticks, buttons = pad_setup.parse_assignments("roll=1, pitch=-0, yaw=3, height=-2, takeoff=7, land=9")
    assert sticks == {"roll": (1, False), "pitch": (0, True), "yaw": (3, False), "height": (2, True)}
    data = pad_setup.build_mapping(sticks, buttons, Mapping.load("generic"), "My Pad  ")
    out = pad_setup.write_mapping(tmp_path / "pad.json", data, overwrite=False)
    m = Mapping.load(out)
    assert (m.roll_axis, m.pitch_axis, m.invert_pitch, m.height_axis, m.invert_height) == (1, 0, True, 2, True)
    assert m.buttons == {**Mapping.load("generic").buttons, "takeoff": 7, "land": 9}
    assert json.loads(out.read_text())["_pad"] == "My Pad"
    # The app's loader refuses it too: a file's take-off on the default layout's stop button.
    (tmp_path / "slip.json").write_text('{"buttons": {"takeoff": 5}}')
    with pytest.raises(UserError, match="buttons.takeoff and buttons.estop are both button 5"):
        Mapping.load(tmp_path / "slip.json")
    for bad, message in (("roll=1,pitch=1", "both axis 1"), ("takeoff=5", "both button 5"),
                         ("roll=x", "not FUNCTION=NUMBER"), ("throttle=1", "unknown function"),
                         ("land=-1", "no direction")):
        with pytest.raises(UserError, match=message):
            pad_setup.build_mapping(*pad_setup.parse_assignments(bad))


class Hand(pad_setup.PlainUI):
    """A person at the pad: at each question moves the stick or presses the button the test chose
    (from the prompt), and lets go once the answer is printed. Everything goes through SDL."""

    def __init__(self, pad, moves, out):
        super().__init__(out)
        self.pad, self.moves = pad, moves

    def ask(self, function, text):
        super().ask(function, text)
        what, number, value = self.moves[function]
        self.pad.axis(number, value) if what == "axis" else self.pad.press(number)

    def got(self, function, text):
        super().got(function, text)
        what, number, _ = self.moves[function]
        self.pad.axis(number, PADS["xbox"].rest.get(number, 0.0)) if what == "axis" else self.pad.release(number)


def test_assigning_on_the_pad_writes_a_mapping_that_flies(pads, tmp_path):
    pad = pads("xbox").plug()
    reader = pad_setup.PadReader(0, wait_s=2.0)
    # An unusual layout: sticks swapped, roll pushed right reads negative, height on a trigger.
    moves = {"roll": ("axis", 1, -1.0), "pitch": ("axis", 0, -0.8), "yaw": ("axis", 3, 0.7),
             "height": ("axis", 5, 1.0), "takeoff": ("button", 3, 1), "land": ("button", 2, 1),
             "estop": ("button", 4, 1), "guidance": ("button", 0, 1), "episode": ("button", 1, 1),
             "quit": ("button", 7, 1)}
    out = io.StringIO()
    sticks, buttons = pad_setup.assign(reader, Hand(pad, moves, out), wait_s=5.0)
    assert sticks == {"roll": (1, True), "pitch": (0, True), "yaw": (3, False), "height": (5, False)}
    assert buttons == {"takeoff": 3, "land": 2, "estop": 4, "guidance": 0, "episode": 1, "quit": 7}
    assert "move the stick you want for roll: push it to the RIGHT" in out.getvalue()
    assert "press the button for take off" in out.getvalue()
    path = pad_setup.write_mapping(tmp_path / "mine.json", pad_setup.build_mapping(sticks, buttons,
                                                                                   pad_name=reader.name), False)
    m = Mapping.load(path)                               # the loader of `fly --mapping`
    assert json.loads(path.read_text())["_pad"] == PADS["xbox"].name
    # Flown with it: the sticks pushed as asked give positive commands, the buttons their actions.
    pilot = GamepadPilot(m)
    pilot.poll(pygame.event.get(), {})
    pad.axis(1, -1.0)
    pad.axis(0, -0.8)
    frame = pilot.poll(pygame.event.get(), {})
    assert frame.sticks.roll_deg > 20.0 and frame.sticks.pitch_deg > 10.0
    pad.press(4)
    assert "estop" in pilot.poll(pygame.event.get(), {}).actions


def test_a_stick_not_moved_is_one_clear_error(pads):
    pads("xbox").plug()
    reader = pad_setup.PadReader(0, wait_s=2.0)
    with pytest.raises(UserError, match="no stick was moved for roll within 0.2 s"):
        pad_setup.assign(reader, pad_setup.PlainUI(io.StringIO()), wait_s=0.2)


def test_the_command_shows_the_pad_and_refuses_to_overwrite(pads, tmp_path, capsys):
    pad = pads("generic").plug()
    pad.axis(2, 0.5)                                     # held before the view starts: shown in its header read
    assert cli.main(["pad", "--duration", "0.2"]) == 0
    shown = capsys.readouterr().out
    assert f"pad: {PADS['generic'].name.strip()} (4 axes, 12 buttons)" in shown
    out = tmp_path / "pad.json"
    spec = "roll=2,pitch=-3,yaw=0,height=-1"
    assert cli.main(["pad", "--out", str(out), "--from-assignments", spec, "--base", "generic"]) == 0
    assert "fly with --mapping" in capsys.readouterr().out and Mapping.load(out).roll_axis == 2
    assert cli.main(["pad", "--out", str(out), "--from-assignments", spec]) == 2
    assert "exists; pass --overwrite" in capsys.readouterr().err
    assert cli.main(["pad", "--out", str(out), "--from-assignments", "roll=3", "--overwrite"]) == 0
    assert Mapping.load(out).roll_axis == 3
    notes = tmp_path / "notes.json"
    notes.write_text("{}")
    assert cli.main(["pad", "--out", str(notes), "--from-assignments", spec, "--overwrite"]) == 2
    assert "this project wrote" in capsys.readouterr().err and notes.read_text() == "{}"


def test_the_live_panel_renders(pads):
    from rich.console import Console

    pad = pads("xbox").plug()
    reader = pad_setup.PadReader(0, wait_s=2.0)
    pad.axis(3, 1.0)
    pad.press(5)
    reader.pump()
    console = Console(file=io.StringIO(), force_terminal=True, width=100)
    ui = pad_setup.RichUI(console)
    ui.ask("roll", "move the stick you want for roll")
    console.print(ui.render(reader))
    text = console.file.getvalue()
    assert "axis 3" in text and "+1.00" in text and "move the stick you want for roll" in text
    assert "buttons held" in text and " 5 " in text


def test_the_command_asks_on_the_pad_and_writes_the_file(pads, tmp_path, capsys, monkeypatch):
    # `safegil pad --out` as a person uses it: a thread at the pad answers each question as it shows.
    import queue
    import threading
    import time

    pad = pads("ps").plug()
    asked = queue.Queue()
    ask = pad_setup.PlainUI.ask
    monkeypatch.setattr(pad_setup.PlainUI, "ask", lambda self, f, text: (ask(self, f, text), asked.put(f))[0])
    answers = {"roll": (3, 1.0), "pitch": (4, -1.0), "yaw": (0, 1.0), "height": (1, -1.0), "takeoff": 2,
               "land": 1, "estop": 5, "guidance": 3, "episode": 0, "quit": 9}

    def person():
        for _ in answers:
            what = answers[asked.get(timeout=10)]
            if isinstance(what, tuple):
                pad.axis(what[0], what[1])
                time.sleep(0.1)
                pad.axis(what[0], 0.0)
            else:
                pad.press(what)
                time.sleep(0.1)
                pad.release(what)

    hand = threading.Thread(target=person, daemon=True)
    hand.start()
    out = tmp_path / "ps_mine.json"
    assert cli.main(["pad", "--out", str(out), "--wait", "10", "--base", "ps"]) == 0
    hand.join(timeout=10)
    m = Mapping.load(out)
    assert (m.roll_axis, m.invert_roll, m.pitch_axis, m.invert_pitch, m.yaw_axis, m.height_axis, m.invert_height) \
        == (3, False, 4, True, 0, 1, True)
    assert m.buttons == {"takeoff": 2, "land": 1, "estop": 5, "guidance": 3, "episode": 0, "quit": 9}
    assert f"mapping: {out}" in capsys.readouterr().out
