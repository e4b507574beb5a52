"""Gamepad sticks to flight commands, as the Crazyflie PC client maps them (pure functions).

Mode 2 (cfclient's default): left stick = height (vertical) and yaw (horizontal),
right stick = roll (horizontal) and pitch (vertical, inverted: pushing forward
reads negative on SDL and means pitch forward). Axis values are pygame's -1..1.
A mapping file (JSON) names the axes and buttons of other pads; teleop/mappings/ ships
those of the common ones (`--mapping xbox|ps|generic`).
"""
from __future__ import annotations

import json
import math
from dataclasses import dataclass, field, fields
from pathlib import Path

from crazy_safegil import validate
from crazy_safegil.errors import UserError

BUTTON_ACTIONS = ("takeoff", "land", "estop", "guidance", "episode", "quit")
MAPPINGS_DIR = Path(__file__).parent / "mappings"     # xbox.json, ps.json, generic.json


@dataclass(frozen=True)
class Mapping:
    """Axis and button numbers of a pad (SDL numbering). Defaults: an Xbox-style pad on Linux."""
    roll_axis: int = 3
    pitch_axis: int = 4
    yaw_axis: int = 0
    height_axis: int = 1
    invert_pitch: bool = True      # SDL: forward = negative
    invert_height: bool = True     # SDL: up = negative
    invert_roll: bool = False
    invert_yaw: bool = False
    buttons: dict = field(default_factory=lambda: {"takeoff": 0, "land": 1, "guidance": 2, "episode": 3,
                                                   "estop": 5, "quit": 6})
    dead_band: float = 0.1         # cfclient's roll/pitch dead band
    expo: float = 0.3              # 0 = linear, 1 = cubic
    max_angle_deg: float = 25.0    # full deflection of roll/pitch
    max_yaw_rate_deg_s: float = 200.0
    climb_rate_m_s: float = 0.5    # full height-stick deflection

    def __post_init__(self):
        for name in ("roll_axis", "pitch_axis", "yaw_axis", "height_axis"):
            validate.integer(getattr(self, name), name, 0, 63)
        for action, button in self.buttons.items():
            validate.integer(button, f"buttons.{action}", 0, 63)
        # One axis for two commands, or one button for two actions (take off and stop!), is a slip.
        axes = {}
        for name in ("roll_axis", "pitch_axis", "yaw_axis", "height_axis"):
            other = axes.setdefault(getattr(self, name), name)
            if other != name:
                raise UserError(f"{other} and {name} are both axis {getattr(self, name)}: give each its own axis")
        actions = {}
        for action, button in self.buttons.items():
            other = actions.setdefault(button, action)
            if other != action:
                raise UserError(f"buttons.{other} and buttons.{action} are both button {button}: give each action "
                                f"its own button")
        validate.number(self.dead_band, "dead_band", 0.0, 0.9)
        validate.number(self.expo, "expo", 0.0, 1.0)
        # Full deflection may ask for more than the app's cap: the app clips every command to it.
        validate.number(self.max_angle_deg, "max_angle_deg", 0.0, 90.0, lo_open=True, unit="deg")
        validate.number(self.max_yaw_rate_deg_s, "max_yaw_rate_deg_s", 0.0, 720.0, unit="deg/s")
        validate.number(self.climb_rate_m_s, "climb_rate_m_s", 0.0, 2.0, unit="m/s")

    @staticmethod
    def load(path: str | Path) -> "Mapping":
        """A mapping file, or the name of a shipped one (teleop/mappings/: xbox, ps, generic).
        Keys starting with "_" are comments; "made_by" is the mark of a file `safegil pad` wrote."""
        p = Path(path)
        if not p.exists() and p.parent == Path(".") and (MAPPINGS_DIR / f"{p.name}.json").is_file():
            p = MAPPINGS_DIR / f"{p.name}.json"
        if not p.exists():
            shipped = ", ".join(sorted(f.stem for f in MAPPINGS_DIR.glob("*.json")))
            raise UserError(f"mapping file {p} not found (shipped mappings: {shipped})")
        data = validate.load_json(p, f"mapping file {p}")
        data = {k: v for k, v in data.items() if not k.startswith("_") and k != "made_by"}
        known = {f.name for f in fields(Mapping)}
        unknown = set(data) - known
        if unknown:
            raise UserError(f"mapping file {p}: unknown key {sorted(unknown)[0]!r}; known: {', '.join(sorted(known))}")
        defaults = Mapping()
        for key, value in data.items():
            want = type(getattr(defaults, key))
            # bool is an int to Python; an axis of `true` or an invert of 1 is a mistake here.
            if want is float and isinstance(value, int) and not isinstance(value, bool):
                continue
            if type(value) is not want:
                raise UserError(f"mapping file {p}: {key!r} must be a JSON "
                                f"{_JSON_TYPE[want]}, got {json.dumps(value)[:40]}")
        bad = set(data.get("buttons", {})) - set(BUTTON_ACTIONS)
        if bad:
            raise UserError(f"mapping file {p}: unknown button action {sorted(bad)[0]!r}; "
                            f"use {', '.join(BUTTON_ACTIONS)}")
        try:
            return Mapping(**{**data, "buttons": {**Mapping().buttons, **data.get("buttons", {})}})
        except (TypeError, UserError) as exc:
            raise UserError(f"mapping file {p}: {exc}") from None


_JSON_TYPE = {bool: "true or false", int: "whole number", float: "number", dict: "object"}


def shape_axis(value: float, dead_band: float, expo: float) -> float:
    """Dead band (re-scaled so the output still reaches +-1) then expo; NaN reads as centred."""
    if not math.isfinite(value):
        return 0.0
    v = max(-1.0, min(1.0, value))
    mag = abs(v)
    if mag <= dead_band:
        return 0.0
    mag = (mag - dead_band) / (1.0 - dead_band)
    mag = (1.0 - expo) * mag + expo * mag ** 3
    return math.copysign(mag, v)


@dataclass(frozen=True)
class Sticks:
    roll_deg: float = 0.0          # cflib send_setpoint sense: + rolls right (moves -y)
    pitch_deg: float = 0.0         # + pitches forward (moves +x)
    yaw_rate_deg_s: float = 0.0    # send_zdistance_setpoint sense: + turns left (counter-clockwise from above)
    climb_m_s: float = 0.0


def sticks_from_axes(axes: dict[int, float], m: Mapping) -> Sticks:
    def axis(i, invert, shaped=True):
        v = axes.get(i, 0.0)
        v = -v if invert else v
        return shape_axis(v, m.dead_band, m.expo) if shaped else shape_axis(v, m.dead_band, 0.0)

    return Sticks(roll_deg=m.max_angle_deg * axis(m.roll_axis, m.invert_roll),
                  pitch_deg=m.max_angle_deg * axis(m.pitch_axis, m.invert_pitch),
                  # Stick right turns right (clockwise), as in cfclient, which negates the yaw axis
                  # for its zdistance and hover setpoints (RPYT's firmware decoder negates it instead).
                  yaw_rate_deg_s=-m.max_yaw_rate_deg_s * axis(m.yaw_axis, m.invert_yaw),
                  climb_m_s=m.climb_rate_m_s * axis(m.height_axis, m.invert_height, shaped=False))
