"""`safegil pad`: see a gamepad's axes and buttons, and write the mapping file `fly --mapping` takes
(the library: teleop/pad_setup.py)."""
from __future__ import annotations

import argparse
import sys

from crazy_safegil import validate
from crazy_safegil.errors import UserError


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("pad", help="see a gamepad's axes and buttons live and write a mapping file for `fly --mapping`",
                       description="Without --out: show the connected pad's axes and buttons as they move. With "
                                   "--out: ask for the stick of roll, pitch, yaw and height and the button of each "
                                   "action (take off, land, emergency stop, guidance, episode, quit) on the pad, "
                                   "then write the mapping file (checked by the loader `fly --mapping` uses). "
                                   "--from-assignments writes one without a pad.")
    p.add_argument("--out", metavar="FILE", help="the mapping file (JSON) to write; without it the pad is only shown")
    p.add_argument("--overwrite", action="store_true", help="replace --out if it exists (a mapping file this "
                                                             "project wrote)")
    p.add_argument("--base", default="xbox", metavar="MAPPING",
                   help="mapping (shipped name or file) that gives what is not assigned: dead band, expo, rates, "
                        "and the buttons or sticks --only leaves out")
    p.add_argument("--only", choices=("all", "sticks", "buttons"), default="all", help="what to assign on the pad")
    p.add_argument("--from-assignments", metavar="SPEC",
                   help="assign without a pad, e.g. 'roll=3,pitch=-4,yaw=0,height=-1,takeoff=0,land=1' (a minus: "
                        "the axis is inverted; what is left out comes from --base)")
    p.add_argument("--pad", type=validate.arg_int(0, 63), default=0, metavar="N",
                   help="which pad, when several are plugged in (SDL's device index)")
    p.add_argument("--wait", type=validate.arg_float(0.0, 3600.0, lo_open=True, unit="s"), default=30.0, metavar="S",
                   help="how long to wait for a pad, and for each stick or button asked for (s)")
    p.add_argument("--duration", type=validate.arg_float(0.0, 86400.0, unit="s"), default=0.0, metavar="S",
                   help="without --out: how long to show the pad (s; 0: until Ctrl-C)")
    p.set_defaults(func=run_pad)


def run_pad(args) -> int:
    from crazy_safegil.teleop import pad_setup
    from crazy_safegil.teleop.sticks import Mapping

    if args.from_assignments is not None and args.out is None:
        raise UserError("--from-assignments writes a mapping file: give --out FILE")
    if args.out is not None:
        from crazy_safegil.files import check_new_file

        check_new_file(args.out, args.overwrite)          # refused before anyone moves a stick
    base = Mapping.load(args.base)
    if args.from_assignments is not None:
        sticks, buttons = pad_setup.parse_assignments(args.from_assignments)
        data = pad_setup.build_mapping(sticks, buttons, base)
    else:
        reader = pad_setup.PadReader(args.pad, args.wait)
        ui = pad_setup.RichUI() if sys.stdout.isatty() else pad_setup.PlainUI(watch=args.out is None)
        ui.start(reader)
        try:
            if args.out is None:
                pad_setup.watch(reader, ui, args.duration)
                return 0
            sticks, buttons = pad_setup.assign(reader, ui, args.wait, sticks=args.only != "buttons",
                                               buttons=args.only != "sticks")
        except KeyboardInterrupt:
            if args.out is None:
                return 0                               # Ctrl-C is how the view ends
            raise
        finally:
            ui.stop()
        data = pad_setup.build_mapping(sticks, buttons, base, reader.name)
    path = pad_setup.write_mapping(args.out, data, args.overwrite)
    for line in pad_setup.describe(data):
        print(line)
    print(f"mapping: {path} (fly with --mapping {path})")
    return 0
