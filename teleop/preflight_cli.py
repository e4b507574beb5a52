"""`safegil preflight URI`: the checks before a flight (teleop/preflight.py), one line each; exit 0 only
when all pass."""
from __future__ import annotations

import argparse

from crazy_safegil import validate


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("preflight", help="check a Crazyflie before a flight: radio, firmware, app, decks, battery, pad",
                       description="Connect, read the drone's parameters, log one second of it standing still and "
                                   "print one line per check (PASS/FAIL, the measured value, the fix for a FAIL): "
                                   "radio (radio://) or link, firmware, the SAFE-GIL app's on-board guidance and "
                                   "policy, Flow "
                                   "deck, ToF row, battery, level and still, the guidance folder and the pad. "
                                   "Nothing is flashed or commanded. Exit status 0 only when every check passes.")
    p.add_argument("uri", help="radio://0/80/2M/E7E7E7E7E7, udp://127.0.0.1:19850 or sim://w22?...")
    p.add_argument("--scene", help="the course to be flown (default: the scene of a sim:// URI)")
    p.add_argument("--guidance", metavar="DIR", help="the host guidance model to fly (`safegil guidance build`): "
                                                     "checked to load for the course")
    p.add_argument("--guidance-onboard", metavar="C_DIR",
                   help="the on-board guidance to fly (`safegil guidance export --c C_DIR`): the folder is checked "
                        "for the course, and the drone's app must carry the same (safeguide.scene, safeguide.layout)")
    p.add_argument("--policy", metavar="C_DIR",
                   help="the exported policy to fly (`safegil export RUN --c C_DIR`): the drone's app must carry it "
                        "(safegil.layout, safegil.inputs)")
    p.add_argument("--pilot", choices=("gamepad", "keyboard", "scripted"),
                   help="who will fly; gamepad also checks that a pad is connected and fits the mapping")
    p.add_argument("--mapping", help="gamepad mapping to check: xbox, ps, generic or a JSON file (default: xbox "
                                     "with --pilot gamepad)")
    p.add_argument("--timeout", type=validate.arg_float(0.0, 120.0, lo_open=True, unit="s"), default=10.0,
                   metavar="S", help="longest wait for the link (s)")
    p.set_defaults(func=run_preflight)


def run_preflight(args) -> int:
    import logging

    from crazy_safegil.errors import UserError
    from crazy_safegil.teleop import preflight

    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(message)s")
    bad = preflight.hint_for(args.uri)
    if bad:
        raise UserError(bad)
    scene = preflight.scene_for(args.uri, args.scene)
    checks = preflight.run(args.uri, scene, guidance=args.guidance, guidance_onboard=args.guidance_onboard,
                           policy=args.policy, pilot=args.pilot, mapping=args.mapping, connect_timeout_s=args.timeout)
    print(preflight.report(checks), flush=True)
    return 0 if preflight.passed(checks) else 1
