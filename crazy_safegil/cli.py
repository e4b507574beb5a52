"""The `safegil` command: thin subcommands over library functions.

Each subcommand lives next to the library it drives, in a module with
`register(subparsers)`; the module is imported only when its command runs, so
`safegil sim` never pays for torch.
"""
from __future__ import annotations

import argparse
import errno
import importlib
import os
import re
import sys

from crazy_safegil import __version__
from crazy_safegil.errors import Terminated, UserError
from crazy_safegil.sim.errors import SimError

# command name -> (module, one-line help). The module's register(subparsers)
# adds the parser and sets `func` (args -> exit code).
COMMANDS: dict[str, tuple[str, str]] = {
    "sim": ("crazy_safegil.sim.cli", "serve a simulated Crazyflie over UDP on 127.0.0.1"),
    "reach": ("crazy_safegil.reach.cli", "solve a parameter-conditioned HJI avoid problem on a grid"),
    "reach-plot": ("crazy_safegil.reach.cli", "plot a BRT slice with optimal-disturbance arrows"),
    "study": ("crazy_safegil.study.cli", "reproduce the paper's navigation and taxiing studies"),
    "guidance": ("crazy_safegil.guidance.cli", "build, check and plot the Crazyflie guidance model"),
    "fly": ("crazy_safegil.teleop.cli", "fly a Crazyflie (gamepad, keyboard or scripted) and record a dataset"),
    "pad": ("crazy_safegil.teleop.pad_cli", "see a gamepad's axes and buttons and write a mapping file for fly"),
    "data": ("crazy_safegil.dataset.cli", "summarise or validate a recorded dataset"),
    "train": ("crazy_safegil.train.cli", "train the onboard BC policy from recorded datasets"),
    "export": ("crazy_safegil.export.cli", "export a trained policy to ONNX and C arrays"),
    "sim-eval": ("crazy_safegil.export.cli", "fly an exported C policy on board the simulator"),
    "flash": ("crazy_safegil.export.cli", "flash a firmware image to a Crazyflie over the radio"),
    "preflight": ("crazy_safegil.teleop.preflight_cli", "check a Crazyflie before a flight, a fix for each failure"),
    "demo": ("crazy_safegil.demo.cli", "the end-to-end demo (what `make demo` runs)"),
}
# Actions of a command whose library lives further down the data flow than the command's module:
# that downstream module adds them to the command's parser (`register_nested`), so that no module
# imports against the flow. command -> module.
NESTED: dict[str, str] = {
    "guidance": "crazy_safegil.export.cli",      # guidance export: the exporter's
}


class CommandLineError(UserError):
    """A bad argument, found while parsing: main() prints it as one line and returns 2."""


class DefaultsHelpFormatter(argparse.HelpFormatter):
    """ArgumentDefaultsHelpFormatter without its noise: the default is added to an option's help
    only when it says something (not None, False, an empty list or SUPPRESS) and the help does not
    already state it."""

    def _get_help_string(self, action: argparse.Action) -> str:
        text = action.help or ""
        d = action.default
        if (d is None or d is False or d is argparse.SUPPRESS or (isinstance(d, (list, tuple)) and not d)
                or "default" in text.lower()):
            return text
        if action.option_strings or action.nargs in (argparse.OPTIONAL, argparse.ZERO_OR_MORE):
            shown = ",".join(map(str, d)) if isinstance(d, (list, tuple)) else "%(default)s"
            return f"{text} (default: {shown})" if text else f"default: {shown}"
        return text


class OneLineParser(argparse.ArgumentParser):
    """argparse, but a bad argument is one line (what was wrong; --help says the rest), like every
    other expected error of the CLI, and main() returns 2 rather than exiting from inside
    parse_args. Subcommand parsers are of the same class, so they share its help formatter (every
    default shown, DefaultsHelpFormatter)."""

    def __init__(self, *args, **kwargs):
        kwargs.setdefault("formatter_class", DefaultsHelpFormatter)
        super().__init__(*args, **kwargs)

    def error(self, message: str):
        # A range from crazy_safegil.validate reads "--noise must be in [0, 10], got nan", as the
        # configs' own checks do, not "argument --noise: must be ...".
        message = re.sub(r"^argument (\S+): must ", r"\1 must ", message)
        raise CommandLineError(f"{self.prog}: error: {message} (see {self.prog} --help)")


_DISK_ERRNOS = {errno.EACCES, errno.EPERM, errno.EROFS, errno.ENOSPC, errno.EDQUOT}


def build_parser(only: str | None = None) -> argparse.ArgumentParser:
    """The parser; with `only`, just that command's module is imported (others get placeholders)."""
    parser = OneLineParser(prog="safegil", description="SAFE-GIL for the Crazyflie.")
    parser.add_argument("--version", action="version", version=f"safegil {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    wanted = {m for n, (m, _) in COMMANDS.items() if only is None or n == only}
    for module in dict.fromkeys(m for m, _ in COMMANDS.values()):
        if module in wanted:
            importlib.import_module(module).register(sub)
    for name, module in NESTED.items():
        if COMMANDS[name][0] in wanted:
            importlib.import_module(module).register_nested(name, sub.choices[name])
    for name, (module, help_text) in COMMANDS.items():
        if module not in wanted:
            # Cheap placeholder so `safegil --help` lists every command without importing it.
            sub.add_parser(name, help=help_text)
    return parser


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    name = next((a for a in argv if not a.startswith("-")), None)
    parser = build_parser(only=name if name in COMMANDS else "")
    try:
        args = parser.parse_args(argv)
    except CommandLineError as exc:
        print(exc, file=sys.stderr)
        return 2
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    try:
        rc = int(args.func(args) or 0)
        sys.stdout.flush()          # a closed pipe shows here, inside the handlers below
        return rc
    except (UserError, SimError) as exc:
        # Expected bad input: one line that says what is wrong and what to do.
        print(f"safegil {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except BrokenPipeError:
        # The reader went away (`safegil data info DS | head -1`): what it wanted it has. Python would
        # print a traceback while flushing stdout at exit; point stdout at /dev/null first.
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 141         # 128 + SIGPIPE, what a shell tool killed by the pipe returns
    except OSError as exc:
        if exc.errno not in _DISK_ERRNOS:
            raise
        # A folder that cannot be written (read-only, full, not ours): the user's to fix.
        print(f"safegil {args.command}: error: cannot write {exc.filename or 'the output'}: "
              f"{exc.strerror}; choose another output folder", file=sys.stderr)
        return 2
    except Terminated as exc:
        # A signal, handled: the clean-up (landing, closing the dataset) is done.
        print(f"safegil {args.command}: {exc}", file=sys.stderr)
        return exc.exit_code
    except KeyboardInterrupt:
        print(f"safegil {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
