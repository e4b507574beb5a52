"""Every numeric option of every `safegil` command refuses NaN, inf, -1 and 1e20 in one line, exit code 2.

The parser is walked (every command, every action of `guidance` and `data`), so an option added
later without a range from crazy_safegil.validate fails here. The commands' work functions are
replaced by a stub: an option the parser accepts reaches the stub and fails the test, and nothing is
run. The options are refused while arguments are parsed (validate.arg_int / arg_float), so this is
what the installed command does; test_refused_in_a_subprocess checks that on two of them.
"""
from __future__ import annotations

import argparse
import os
import subprocess
import sys
import time

import pytest

from crazy_safegil import cli

BAD_VALUES = ("nan", "inf", "-1", "1e20")

# -1 is a meaningful value of these options, so only it is allowed (with the reason).
NEGATIVE_ALLOWED = {
    ("fly", "--filter-margin"): "a margin below 0 m keeps the disturbance until the drone is inside the BRT",
    ("guidance plot", "--v"): "a slice's velocity, m/s, may point either way",
}


def _leaves(parser: argparse.ArgumentParser, path: tuple[str, ...]):
    subs = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
    if not subs:
        yield path, parser
    for a in subs:
        for name, sp in a.choices.items():
            yield from _leaves(sp, path + (name,))


def _is_numeric(action: argparse.Action) -> bool:
    if not action.option_strings or isinstance(action, (argparse._HelpAction, argparse._VersionAction)):
        return False
    default = action.default
    return (action.type in (int, float) or hasattr(action.type, "range")
            or (isinstance(default, (int, float)) and not isinstance(default, bool))
            or (isinstance(default, (tuple, list)) and default
                and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in default)))


def _required_args(parser: argparse.ArgumentParser) -> list[str]:
    """Placeholders for the positionals and the required options, so that only the option under test
    can be wrong."""
    out: list[str] = []
    for a in parser._actions:
        if isinstance(a, (argparse._HelpAction, argparse._SubParsersAction)):
            continue
        value = str(a.choices[0] if a.choices else "x")
        if not a.option_strings:
            out.append(value)
        elif a.required:
            out += [a.option_strings[-1], value]
    return out


def _numeric_options():
    parser = cli.build_parser()
    for path, leaf in _leaves(parser, ()):
        for a in leaf._actions:
            if _is_numeric(a):
                yield path, leaf, a


OPTIONS = [(" ".join(p), a.option_strings[-1]) for p, _, a in _numeric_options()]


def _stubbed_build_parser(calls: list):
    real = cli.build_parser

    def build(only=None):
        parser = real(only)
        for _, leaf in _leaves(parser, ()):
            leaf.set_defaults(func=lambda args: calls.append(args) or 0)
        return parser
    return build


def _run(argv: list[str], monkeypatch, capsys) -> tuple[int, list[str], bool]:
    calls: list = []
    monkeypatch.setattr(cli, "build_parser", _stubbed_build_parser(calls))
    try:
        rc = cli.main(argv)
    except SystemExit as exc:
        rc = exc.code
    err = capsys.readouterr().err
    return rc, err.splitlines(), bool(calls)


def test_the_walk_finds_every_command():
    commands = {c.split()[0] for c, _ in OPTIONS}
    assert {"sim", "reach", "reach-plot", "study", "guidance", "fly", "train", "export", "sim-eval",
            "demo"} <= commands
    assert ("guidance export", "--check") in OPTIONS and ("guidance plot", "--dbar") in OPTIONS
    assert len(OPTIONS) >= 50


def test_every_numeric_option_states_its_range_in_validate():
    loose = [f"{' '.join(p)} {a.option_strings[-1]}" for p, _, a in _numeric_options()
             if not hasattr(a.type, "range")]
    assert not loose, f"numeric options without a validate.arg_* type: {loose}"


@pytest.mark.parametrize("command,option", OPTIONS)
def test_numeric_option_refuses_absurd_values(command, option, monkeypatch, capsys):
    path = tuple(command.split())
    leaf = dict((p, lf) for p, lf in _leaves(cli.build_parser(path[0]), ()))[path]
    action = next(a for a in leaf._actions if option in a.option_strings)
    n = action.nargs if isinstance(action.nargs, int) else 1
    accepted = []
    for value in BAD_VALUES:
        if value == "-1" and (command, option) in NEGATIVE_ALLOWED:
            continue
        argv = [*path, *_required_args(leaf), option, *[value] * n]
        t0 = time.monotonic()
        rc, lines, ran = _run(argv, monkeypatch, capsys)
        assert time.monotonic() - t0 < 10
        if ran or rc != 2 or len(lines) != 1:
            accepted.append(f"{value}: rc {rc}, ran {ran}, stderr {lines}")
        else:
            assert option in lines[0] and "Traceback" not in lines[0], lines
    assert not accepted, f"safegil {command} {option}: " + "; ".join(accepted)


@pytest.mark.parametrize("argv", [["sim", "--noise", "nan"], ["study", "dubins", "--seeds", "1e20"]])
def test_refused_in_a_subprocess(argv, tmp_path):
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(sys.path))
    r = subprocess.run([sys.executable, "-m", "crazy_safegil.cli", *argv], capture_output=True, text=True,
                       timeout=30, cwd=tmp_path, env=env)
    assert r.returncode == 2 and len(r.stderr.splitlines()) == 1, (r.returncode, r.stderr)
    assert not list(tmp_path.iterdir())
