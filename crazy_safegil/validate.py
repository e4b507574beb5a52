"""The one place that says what a number given to the project may be.

Every config that takes numbers from a user (FlyConfig, TrainConfig, the guidance and solver
settings, command-line options that are not in a config) checks them here, in its constructor, so
the CLI, the demo and library callers get the same one-line UserError naming the option, the
allowed range and the value. NaN and infinities fail every check: a comparison with NaN is false.
"""
from __future__ import annotations

import argparse
import json
import math
import operator
from pathlib import Path

from crazy_safegil.errors import UserError

SEED_MAX = 2**32 - 1            # numpy's SeedSequence takes any int; 32 bits is what every seed here needs


def number(value, name: str, lo: float | None = None, hi: float | None = None, *, lo_open: bool = False,
           hi_open: bool = False, unit: str = "") -> float:
    """`value` as a finite float within [lo, hi] (an open end with lo_open / hi_open), else UserError."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        try:
            value = float(value)
        except (TypeError, ValueError):
            raise UserError(f"{name} must be a number, got {value!r}") from None
    v = float(value)
    ok = math.isfinite(v)
    ok = ok and (lo is None or (operator.gt if lo_open else operator.ge)(v, lo))
    ok = ok and (hi is None or (operator.lt if hi_open else operator.le)(v, hi))
    if not ok:
        raise UserError(f"{name} must be {_range(lo, hi, lo_open, hi_open, unit)}, got {value!r}")
    return v


def integer(value, name: str, lo: int | None = None, hi: int | None = None) -> int:
    """`value` as an int within [lo, hi], else UserError."""
    if isinstance(value, bool) or not isinstance(value, int):
        if isinstance(value, float) and value.is_integer():
            value = int(value)
        else:
            raise UserError(f"{name} must be a whole number, got {value!r}")
    if (lo is not None and value < lo) or (hi is not None and value > hi):
        raise UserError(f"{name} must be {_range(lo, hi, False, False, '')}, got {value}")
    return value


def _range(lo, hi, lo_open, hi_open, unit) -> str:
    u = f" {unit}" if unit else ""
    if isinstance(lo, int) and isinstance(hi, int):     # a seed's 4294967295, not 4.29497e+09
        lo, hi = str(lo), str(hi)
    if lo is not None and hi is not None:
        return f"in {'(' if lo_open else '['}{_g(lo)}, {_g(hi)}{')' if hi_open else ']'}{u}"
    if lo is not None:
        return f"{'>' if lo_open else '>='} {_g(lo)}{u}"
    if hi is not None:
        return f"{'<' if hi_open else '<='} {_g(hi)}{u}"
    return "a finite number"


def _g(v) -> str:
    return v if isinstance(v, str) else f"{v:g}"


# --- command-line options -------------------------------------------------------------------------
# argparse `type=` callables, so every numeric option of every `safegil` command is refused while its
# arguments are parsed, before any module is imported or anything is written: one line, exit code 2
# (crazy_safegil.cli.OneLineParser). `.range` tells tests/test_cli_numbers.py the stated range.

def _option(check, kind: str, rng: tuple):
    def parse(text: str):
        try:
            return check(text)
        except UserError as exc:
            # argparse prefixes "argument --NAME: "; the check's own name would repeat it.
            raise argparse.ArgumentTypeError(str(exc).removeprefix("the value ")) from None
    parse.__name__ = kind
    parse.range = rng
    return parse


def _int_text(text: str, name: str):
    """An int ("12") or a float with no fraction ("1e3"), so that "1e20" is refused for its size, not
    as unreadable; else UserError."""
    text = text.strip()
    try:
        return int(text)
    except ValueError:
        try:
            return float(text)
        except ValueError:
            raise UserError(f"{name} must be a whole number, got {text!r}") from None


def arg_int(lo: int, hi: int):
    """An option's type: a whole number in [lo, hi] (both ends stated: no option is unbounded)."""
    return _option(lambda t: integer(_int_text(t, "the value"), "the value", lo, hi), "integer", (lo, hi))


def arg_float(lo: float, hi: float, *, lo_open: bool = False, hi_open: bool = False, unit: str = ""):
    """An option's type: a finite number in [lo, hi] (open ends with lo_open / hi_open)."""
    return _option(lambda t: number(t, "the value", lo, hi, lo_open=lo_open, hi_open=hi_open, unit=unit),
                   "number", (lo, hi))


def arg_seed():
    """An option's type: a random seed, a whole number in [0, 2**32 - 1]."""
    return arg_int(0, SEED_MAX)


def numbers(text: str, name: str, lo: float, hi: float, *, count: int | None = None, integers: bool = False,
            unit: str = "") -> list:
    """A comma-separated list of numbers ("0,0.3,0.6"), each within [lo, hi], else UserError."""
    items = [t for t in str(text).split(",") if t.strip()]
    kind = (f"comma-separated {'whole numbers' if integers else 'numbers'} in [{lo:g}, {hi:g}]"
            + (f" {unit}" if unit else ""))
    if not items:
        raise UserError(f"{name} is empty; give {kind}")
    if count is not None and len(items) != count:
        raise UserError(f"{name} takes {count} {kind}, got {text!r}")
    what = f"each of {name}"
    if integers:
        return [integer(_int_text(t, what), what, lo, hi) for t in items]
    return [number(t, what, lo, hi, unit=unit) for t in items]


# --- JSON files -----------------------------------------------------------------------------------
# Every JSON file the project reads (scenes, guidance.json, a run's config.json, a dataset's
# meta/info.json and journal lines, gamepad mappings) goes through load_json: a size limit before
# reading, a nesting limit (deep nesting would otherwise end in RecursionError), and the type of the
# top level. The caller then checks its fields (schema) with the functions above.
MAX_JSON_BYTES = 16 * 2**20     # the largest file the project writes is a few hundred kB
MAX_JSON_DEPTH = 32             # the deepest the project writes is 4


def _depth(obj) -> int:
    deepest, todo = 0, [(obj, 1)]
    while todo:
        o, d = todo.pop()
        if isinstance(o, (dict, list)):
            deepest = max(deepest, d)
            if d > MAX_JSON_DEPTH:
                return d
            todo.extend((v, d + 1) for v in (o.values() if isinstance(o, dict) else o))
    return deepest


def parse_json(text: str | bytes, what: str, kind: type | None = dict):
    """`text` parsed as JSON (named `what` in errors), its top level a `kind` (dict, list; None: any),
    nested at most MAX_JSON_DEPTH deep; else UserError. (NaN is read as Python's json writes it: the
    callers' field checks refuse it where a number must be finite.)"""
    if len(text) > MAX_JSON_BYTES:
        raise UserError(f"{what} is {len(text)} bytes, over the {MAX_JSON_BYTES} a JSON file here may have")
    if isinstance(text, bytes):
        try:
            text = text.decode("utf-8")
        except UnicodeDecodeError:
            raise UserError(f"{what} is not a UTF-8 text file (JSON expected)") from None
    try:
        obj = json.loads(text)
    except RecursionError:
        raise UserError(f"{what} is nested deeper than {MAX_JSON_DEPTH} levels; it is not a file of this "
                        "project") from None
    except ValueError as exc:           # json.JSONDecodeError is a ValueError
        raise UserError(f"{what} is not valid JSON ({exc})") from None
    if _depth(obj) > MAX_JSON_DEPTH:
        raise UserError(f"{what} is nested deeper than {MAX_JSON_DEPTH} levels; it is not a file of this project")
    if kind is not None and not isinstance(obj, kind):
        raise UserError(f"{what} must hold a JSON {'object' if kind is dict else kind.__name__}, "
                        f"not {type(obj).__name__}")
    return obj


def load_json(path, what: str | None = None, kind: type | None = dict):
    """The JSON file at `path` (see parse_json); a missing file, a folder or an oversized file is a
    UserError naming it."""
    p = Path(path)
    what = what or str(p)
    try:
        if not p.is_file():
            raise UserError(f"{what}: {'is a folder' if p.is_dir() else 'no such file'} (a JSON file expected)")
        size = p.stat().st_size
        if size > MAX_JSON_BYTES:
            raise UserError(f"{what} is {size} bytes, over the {MAX_JSON_BYTES} a JSON file here may have")
        data = p.read_bytes()
    except OSError as exc:
        raise UserError(f"cannot read {what}: {exc.strerror}") from None
    return parse_json(data, what, kind)
