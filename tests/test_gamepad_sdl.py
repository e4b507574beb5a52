"""The gamepad path through SDL's own joystick layer: a virtual pad attached to the SDL2 that
pygame runs on (tests/sdl_pad.py), read by GamepadPilot with the shipped mapping files."""
from __future__ import annotations

import pygame
import pytest
from sdl_pad import PADS

from crazy_safegil.errors import UserError
from crazy_safegil.teleop.pilots import GamepadPilot
from crazy_safegil.teleop.sticks import Mapping, shape_axis


def poll(pilot, steps=2):
    """A few app steps: each reads pygame's queue once, as TeleopApp does."""
    frames = [pilot.poll(pygame.event.get(), {}) for _ in range(steps)]
    return frames[-1], set().union(*(f.actions for f in frames))


@pytest.mark.parametrize("kind,mapping", [("xbox", "xbox"), ("ps", "ps"), ("dualsense", "ps"),
                                          ("generic", "generic")])
def test_each_pad_flies_mode_2_through_sdl(pads, kind, mapping):
    m = Mapping.load(mapping)
    pilot = GamepadPilot(m)
    pad = pads(kind).plug()
    frame, _ = poll(pilot)
    assert pilot.connected and pilot.names[pilot.active] == PADS[kind].name
    # At rest every command is zero, though the triggers of the Xbox and PS pads rest at -1.
    assert (frame.sticks.roll_deg, frame.sticks.pitch_deg, frame.sticks.yaw_rate_deg_s,
            frame.sticks.climb_m_s) == (0.0, 0.0, 0.0, 0.0)
    pad.axis(m.pitch_axis, -0.6)                    # right stick pushed forward (SDL: up is negative)
    pad.axis(m.roll_axis, 0.5)                      # ... and right
    pad.axis(m.height_axis, -1.0)                   # left stick fully up
    pad.axis(m.yaw_axis, 0.5)                       # ... and right: turn right, clockwise as in cfclient
    frame, _ = poll(pilot)
    assert frame.sticks.yaw_rate_deg_s == pytest.approx(-m.max_yaw_rate_deg_s * shape_axis(0.5, m.dead_band, m.expo),
                                                        rel=1e-3)      # SDL's 16-bit axis
    assert frame.sticks.pitch_deg == pytest.approx(m.max_angle_deg * shape_axis(0.6, m.dead_band, m.expo), abs=1e-3)
    assert frame.sticks.roll_deg == pytest.approx(m.max_angle_deg * shape_axis(0.5, m.dead_band, m.expo), abs=1e-3)
    assert frame.sticks.climb_m_s == pytest.approx(m.climb_rate_m_s, abs=1e-3)
    for action, button in m.buttons.items():
        pad.press(button)
        _, actions = poll(pilot)
        pad.release(button)
        poll(pilot)
        assert actions == {action}, (action, button)


def test_unplug_lands_centred_and_replug_takes_over(pads):
    pilot = GamepadPilot(Mapping.load("xbox"))
    pad = pads("xbox").plug()
    poll(pilot)
    pad.axis(4, -1.0)
    frame, _ = poll(pilot)
    assert frame.sticks.pitch_deg == pytest.approx(25.0)
    pad.unplug()
    frame, actions = poll(pilot)
    assert actions == {"gamepad_removed"} and not pilot.connected
    assert frame.sticks.pitch_deg == 0.0
    # Plugged in again with the stick held: it is read from the pad's state, not from a next motion.
    pad.plug()
    pad.axis(4, -0.5)
    frame, actions = poll(pilot)
    assert pilot.connected and "gamepad_removed" not in actions
    assert frame.sticks.pitch_deg == pytest.approx(25.0 * shape_axis(0.5, 0.1, 0.3), abs=1e-3)


def test_a_second_pad_is_ignored_until_the_first_is_unplugged(pads):
    pilot = GamepadPilot(Mapping.load("xbox"))
    first, second = pads("xbox").plug(), pads("ps").plug()
    poll(pilot)
    assert pilot.names[pilot.active] == PADS["xbox"].name
    second.axis(4, -1.0)
    second.press(5)
    frame, actions = poll(pilot)
    assert frame.sticks.pitch_deg == 0.0 and actions == set()
    first.unplug()
    frame, actions = poll(pilot)
    assert "gamepad_removed" in actions and pilot.names[pilot.active] == PADS["ps"].name
    assert frame.sticks.pitch_deg == pytest.approx(25.0)            # the second pad's stick, as held


def test_the_hud_window_without_focus_does_not_freeze_the_pad(pads):
    # SDL ignores joystick input while the app has a window without keyboard focus, unless told
    # otherwise: the sticks would hold their last value and the stop button would be dead.
    pygame.display.set_mode((64, 48))
    try:
        assert not pygame.key.get_focused()
        pilot = GamepadPilot(Mapping.load("xbox"))
        pad = pads("xbox").plug()
        poll(pilot)
        pad.axis(4, -1.0)
        pad.press(5)
        frame, actions = poll(pilot)
        assert frame.sticks.pitch_deg == pytest.approx(25.0) and "estop" in actions
    finally:
        pygame.display.quit()
        pygame.display.init()


def test_shipped_mappings_and_bad_files(tmp_path):
    assert Mapping.load("xbox") == Mapping()                # the default is the Xbox layout
    assert Mapping.load("ps").buttons["quit"] == 8
    bad = tmp_path / "pad.json"
    bad.write_text('{"roll_axis": 2, "trigger": 1}')
    with pytest.raises(UserError, match="unknown key 'trigger'"):
        Mapping.load(bad)
    with pytest.raises(UserError, match="shipped mappings: generic, ps, xbox"):
        Mapping.load("nintendo")
