"""One argument style for every `safegil` command (issue 33 item 3).

The parser is walked (every command, every action of `guidance` and `data`): every option,
positional and subcommand has help text, an option's default is shown in its help (unless it is
None or False, which say nothing), every --out says whether it is a file or a folder, and `--help`
is answered without importing torch and the other heavy libraries (they are imported after parsing,
inside the command functions), so it takes a fraction of a second.
"""
from __future__ import annotations

import argparse
import os
import subprocess
import sys
import time

import pytest

from crazy_safegil import cli

# Imported only once a command runs: any of them at parse time costs --help 0.1 to 2 s.
HEAVY = ("torch", "matplotlib", "scipy", "pyarrow", "onnx", "onnxruntime", "pygame", "rerun", "ray", "cflib")
# Generous for a loaded machine (measured ~0.1 s, printed with -s); torch alone takes 1 to 4 s to import.
HELP_WALL_LIMIT_S = 1.0


def _walk(parser: argparse.ArgumentParser, path: tuple[str, ...] = ()):
    """(path, parser, {subcommand: its help in the parent's list}) for every parser under `parser`."""
    yield path, parser
    for a in parser._actions:
        if isinstance(a, argparse._SubParsersAction):
            listed = {c.dest: c.help for c in a._choices_actions}
            for name, sp in a.choices.items():
                sp._listed_help = listed.get(name)
                yield from _walk(sp, path + (name,))


PARSERS = list(_walk(cli.build_parser()))
ACTIONS = [(" ".join(p), a) for p, leaf in PARSERS for a in leaf._actions
           if not isinstance(a, (argparse._HelpAction, argparse._VersionAction, argparse._SubParsersAction))]


def _name(command: str, a: argparse.Action) -> str:
    return f"safegil {command} {a.option_strings[-1] if a.option_strings else a.dest}"


def test_the_walk_finds_every_command():
    paths = {" ".join(p) for p, _ in PARSERS}
    assert set(cli.COMMANDS) <= paths
    assert {"guidance build", "guidance check", "guidance plot", "guidance export",
            "data info", "data check", "data migrate"} <= paths
    assert len(ACTIONS) >= 140


def test_every_option_and_positional_has_help():
    missing = [_name(c, a) for c, a in ACTIONS if not (a.help or "").strip()]
    assert not missing, f"options without help text: {missing}"


def test_every_subcommand_has_help_and_a_description():
    missing = [f"safegil {' '.join(p)}: " + ", ".join(w for w, ok in (("no help in the list", leaf._listed_help),
                                                                       ("no description", leaf.description)) if not ok)
               for p, leaf in PARSERS if p and not (leaf._listed_help and leaf.description)]
    assert not missing, missing


def _shown_help(command: str, a: argparse.Action) -> str:
    leaf = dict((" ".join(p), lf) for p, lf in PARSERS)[command]
    return leaf._get_formatter()._expand_help(a) if a.help else ""


def test_every_default_is_shown():
    hidden = []
    for c, a in ACTIONS:
        if a.default in (None, False, argparse.SUPPRESS) or a.default == [] or not a.option_strings:
            continue
        text = _shown_help(c, a)
        if "default" not in text.lower():
            hidden.append(f"{_name(c, a)} (default {a.default!r}): {text!r}")
    assert not hidden, f"options whose --help does not show the default: {hidden}"


def test_no_default_none_noise():
    noisy = [_name(c, a) for c, a in ACTIONS
             if any(f"default: {v}" in _shown_help(c, a) for v in ("None", "False", "[]", "()"))]
    assert not noisy, noisy


def test_every_out_says_file_or_folder():
    """--out is a folder (metavar DIR or NAME_DIR) where a command writes several files (study's
    results, json, md and figures, included) and a file (metavar FILE or FILE.ext) where it writes
    one; the metavar and the help text agree."""
    outs = [(c, a) for c, a in ACTIONS if "--out" in a.option_strings]
    assert len(outs) >= 9
    vague = [f"{_name(c, a)} {a.metavar}: {a.help!r}" for c, a in outs
             if not ((str(a.metavar).endswith("DIR") and "folder" in a.help.lower())
                     or (str(a.metavar).startswith("FILE") and "file" in a.help.lower()))]
    assert not vague, f"--out whose metavar (DIR / FILE.ext) and help do not say file or folder alike: {vague}"
    assert dict((c, a.metavar) for c, a in outs)["study"] == "DIR"      # several files: a folder


def _imported_by_parsing(command: str) -> list[str]:
    code = ("import sys; from crazy_safegil import cli; cli.build_parser(sys.argv[1]); "
            f"print(','.join(m for m in {HEAVY!r} if m in sys.modules))")
    r = subprocess.run([sys.executable, "-c", code, command], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    return [m for m in r.stdout.strip().split(",") if m]


@pytest.mark.parametrize("command", sorted(cli.COMMANDS))
def test_parsing_imports_nothing_heavy(command):
    heavy = _imported_by_parsing(command)
    assert not heavy, f"`safegil {command} --help` imports {heavy} before parsing"


@pytest.mark.parametrize("argv", [["reach", "--help"], ["train", "--help"], ["reach-plot", "--help"],
                                  ["guidance", "build", "--help"], ["demo", "--help"]])
def test_help_is_quick(argv, tmp_path):
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(sys.path))
    t0 = time.perf_counter()
    r = subprocess.run([sys.executable, "-m", "crazy_safegil.cli", *argv], capture_output=True, text=True,
                       timeout=60, cwd=tmp_path, env=env)
    wall = time.perf_counter() - t0
    print(f"safegil {' '.join(argv)}: {wall:.2f} s wall")
    assert r.returncode == 0 and "usage: safegil" in r.stdout, r.stderr
    assert wall < HELP_WALL_LIMIT_S, f"safegil {' '.join(argv)} took {wall:.2f} s"


def test_stated_defaults_are_the_libraries():
    """Options whose default lives in a torch-importing config state it in their help text; the
    numbers must be the config's."""
    from crazy_safegil.guidance import distill, problem

    g, d = problem.GuidanceConfig(), distill.DistillConfig()
    stated = {"--cell": g.cell_m, "--v-points": g.v_points, "--levels": g.levels, "--samples": d.samples,
              "--epochs": d.epochs}
    actions = {a.option_strings[-1]: a for c, a in ACTIONS if c == "guidance build" and a.option_strings}
    wrong = [f"{o}: {actions[o].help!r}, config {v}" for o, v in stated.items()
             if f"(default: {v:g})" not in actions[o].help]
    assert not wrong, wrong
