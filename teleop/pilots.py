"""The pilot's input devices: gamepad (pygame), keyboard, and the scripted pilot for CI and the demo.

Every device answers `poll(events, obs) -> PilotFrame` once per 10 ms step:
the sticks and the button actions of that step. pygame events are read once per
step by the app and handed to the device (and the HUD), so nothing else drains
the queue. Button actions: takeoff, land, estop, guidance, episode, quit; the
gamepad also reports `gamepad_removed` when the pad in use is unplugged.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

from crazy_safegil.course.scene import Scene
from crazy_safegil.errors import UserError
from crazy_safegil.teleop.scripted import PilotStyle, ScriptedPilot
from crazy_safegil.teleop.sticks import Mapping, Sticks, sticks_from_axes


@dataclass
class PilotFrame:
    sticks: Sticks = field(default_factory=Sticks)
    actions: set[str] = field(default_factory=set)
    # The expert's own command at the current state, when the device knows it apart from the
    # stick it moves (the scripted pilot: its delay-free, noise-free intent). None: the stick
    # itself is the label, as for a person with a gamepad.
    label_deg: tuple[float, float] | None = None


def display_available() -> bool:
    """Whether a window can open (the HUD's, which the keyboard pilot reads its keys from; the rerun
    viewer's): on Linux and the BSDs only with an X11 or Wayland display; macOS and Windows have one."""
    import os
    import sys

    if sys.platform in ("darwin", "win32"):
        return True
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


def init_pygame() -> None:
    """pygame's event system needs the display initialised (the dummy driver in tests).

    Without a display server (CI, ssh) SDL's dummy video driver is used, so the HUD and the
    event queue still work instead of failing on a missing X11/Wayland. SDL drops joystick
    events while a window of the app exists without keyboard focus (the HUD behind the
    terminal): the sticks would freeze at their last value and the stop button go dead, so
    background joystick events are allowed (read by SDL when the joystick layer starts)."""
    import os

    if not display_available():
        os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
    os.environ.setdefault("SDL_JOYSTICK_ALLOW_BACKGROUND_EVENTS", "1")
    import pygame

    if not pygame.display.get_init():
        pygame.display.init()
    if not pygame.joystick.get_init():
        pygame.joystick.init()


class GamepadPilot:
    """A gamepad through pygame's joystick layer (SDL), Mode 2 by default, with hot-plug.

    Axis values come from JOYAXISMOTION events (kept per axis, seeded from the pad's state
    when it is opened), so the pad is read exactly as SDL reports it. The first pad to
    appear becomes the active one; if it is removed, `gamepad_removed` is raised once and
    the sticks read centred until a pad is plugged in again. Tests drive it through SDL's
    virtual joystick (tests/sdl_pad.py), the same path as a real pad.
    """

    name = "gamepad"
    autonomous = False

    @property
    def ready_hint(self) -> str:
        """What the pilot does first, for the session's "ready" line."""
        return f"press button {self.mapping.buttons['takeoff']} of the pad to take off"

    def __init__(self, mapping: Mapping = Mapping()):
        import pygame

        init_pygame()
        self.mapping = mapping
        self.active: int | None = None
        self.names: dict[int, str] = {}
        self._axes: dict[int, float] = {}
        self._pads = {}
        for i in range(pygame.joystick.get_count()):
            self._open(i)

    @property
    def connected(self) -> bool:
        return self.active is not None

    def _open(self, device_index: int) -> None:
        import pygame

        try:
            pad = pygame.joystick.Joystick(device_index)
            iid, name = pad.get_instance_id(), pad.get_name()
        except pygame.error:
            return                                  # unplugged again before it could be opened
        self._pads[iid] = pad
        self.names[iid] = name
        if self.active is None:
            self._activate(iid)

    def _activate(self, iid: int) -> None:
        pad = self._pads[iid]
        self.active = iid
        self._axes = {i: pad.get_axis(i) for i in range(pad.get_numaxes())}

    def poll(self, events, obs) -> PilotFrame:
        import pygame

        frame = PilotFrame()
        b2a = {v: k for k, v in self.mapping.buttons.items()}
        for ev in events:
            if ev.type == pygame.JOYDEVICEADDED:
                self._open(ev.device_index)
            elif ev.type == pygame.JOYDEVICEREMOVED:
                iid = ev.instance_id
                self.names.pop(iid, None)
                self._pads.pop(iid, None)
                if iid == self.active:
                    self.active = None
                    frame.actions.add("gamepad_removed")
                    if self._pads:                  # another pad takes over, from its own state
                        self._activate(next(iter(self._pads)))
            elif ev.type == pygame.JOYAXISMOTION and self._is_active(ev):
                self._axes[ev.axis] = float(ev.value)
            elif ev.type == pygame.JOYBUTTONDOWN and self._is_active(ev) and ev.button in b2a:
                frame.actions.add(b2a[ev.button])
        frame.sticks = sticks_from_axes(self._axes, self.mapping) if self.connected else Sticks()
        return frame

    def _is_active(self, ev) -> bool:
        return self.active is not None and getattr(ev, "instance_id", getattr(ev, "joy", None)) == self.active


class KeyboardPilot:
    """Arrows: pitch and roll; W/S: climb and sink; A/D: yaw; T take off, L land, space emergency
    stop, G guidance on/off, E episode start/stop, Q or Escape quit. Needs the HUD window for keys."""

    name = "keyboard"
    autonomous = False
    connected = True
    ready_hint = "press T in the HUD window to take off"

    def __init__(self, mapping: Mapping = Mapping(), lean: float = 0.6):
        import pygame

        init_pygame()
        self.mapping = mapping
        self.lean = lean
        self._down: set[int] = set()
        k = pygame
        self._actions = {k.K_t: "takeoff", k.K_l: "land", k.K_SPACE: "estop", k.K_g: "guidance",
                         k.K_e: "episode", k.K_q: "quit", k.K_ESCAPE: "quit"}

    def poll(self, events, obs) -> PilotFrame:
        import pygame

        frame = PilotFrame()
        for ev in events:
            if ev.type == pygame.KEYDOWN:
                self._down.add(ev.key)
                if ev.key in self._actions:
                    frame.actions.add(self._actions[ev.key])
            elif ev.type == pygame.KEYUP:
                self._down.discard(ev.key)
        d = self._down
        m = self.mapping
        axis = lambda pos, neg: (pos in d) - (neg in d)  # noqa: E731
        frame.sticks = Sticks(roll_deg=self.lean * m.max_angle_deg * axis(pygame.K_RIGHT, pygame.K_LEFT),
                              pitch_deg=self.lean * m.max_angle_deg * axis(pygame.K_UP, pygame.K_DOWN),
                              yaw_rate_deg_s=0.5 * m.max_yaw_rate_deg_s * axis(pygame.K_a, pygame.K_d),  # A turns left
                              climb_m_s=m.climb_rate_m_s * axis(pygame.K_w, pygame.K_s))
        return frame


class ScriptedPilotDevice:
    """The scripted pilot as an input device: it takes off, starts the episode and flies the course
    from privileged state (the simulator's truth when the drone has it, else the estimate)."""

    name = "scripted"
    autonomous = True
    connected = True
    ready_hint = "the scripted pilot takes off"

    def __init__(self, scene: Scene, seed: int = 0, style: PilotStyle = PilotStyle()):
        self.scene, self.seed, self.style = scene, seed, style
        self.pilot = ScriptedPilot(scene, style, seed)

    def new_episode(self, seed: int) -> None:
        self.seed = seed
        # Same scene and style: keep the route, whose grid search would stall the loop at each episode.
        self.pilot = ScriptedPilot(self.scene, self.style, seed, route=self.pilot.route)

    def poll(self, events, obs) -> PilotFrame:
        x, y = obs.get("sim.x", obs["stateEstimate.x"]), obs.get("sim.y", obs["stateEstimate.y"])
        vx, vy = obs.get("sim.vx", obs["stateEstimate.vx"]), obs.get("sim.vy", obs["stateEstimate.vy"])
        if not all(math.isfinite(v) for v in (x, y, vx, vy)):
            return PilotFrame()
        (roll, pitch), intent = self.pilot.command_and_intent(x, y, vx, vy)
        return PilotFrame(Sticks(roll_deg=roll, pitch_deg=pitch), label_deg=intent)


def make_pilot(kind: str, scene: Scene, seed: int, mapping: Mapping | None, wait_for_pad_s: float = 2.0,
               style: PilotStyle = PilotStyle()):
    """The device for `--pilot`; a gamepad that does not show up is one clear error. `style`: the
    scripted pilot's (PilotStyle.drawn(seed) for one of the demo's population)."""
    import time

    if kind == "scripted":
        return ScriptedPilotDevice(scene, seed, style)
    if kind == "keyboard":
        if not display_available():      # SDL's dummy driver then: a window no key ever reaches
            raise UserError("--pilot keyboard reads its keys from a window, and there is no display (DISPLAY and "
                            "WAYLAND_DISPLAY unset): fly from a desktop session, or use --pilot gamepad or scripted")
        return KeyboardPilot(mapping or Mapping())
    if kind == "gamepad":
        import pygame

        pad = GamepadPilot(mapping or Mapping())
        deadline = time.monotonic() + wait_for_pad_s
        while not pad.connected and time.monotonic() < deadline:
            pad.poll(pygame.event.get(), {})
            time.sleep(0.02)
        if not pad.connected:
            raise UserError("no gamepad found: plug one in (any SDL-supported pad) or use --pilot keyboard")
        return pad
    raise UserError(f"unknown pilot {kind!r}: use gamepad, keyboard or scripted")
