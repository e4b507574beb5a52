"""`safegil fly`: fly a Crazyflie with a gamepad, the keyboard or the scripted pilot, and record it."""
from __future__ import annotations

import argparse
import contextlib
import logging
import sys

from crazy_safegil import validate
from crazy_safegil.errors import Terminated, UserError
from crazy_safegil.progress import QUIET, VERBOSE, add_verbosity, level

KNOWN_SCHEMES = ("radio://", "usb://", "udp://", "sim://", "tcp://", "serial://")


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("fly", help="fly a Crazyflie and record a dataset (gamepad, keyboard or scripted)",
                       description="Fly a Crazyflie over cflib at 100 Hz. With --guidance, the distilled value "
                                   "network injects a roll/pitch disturbance towards danger (SAFE-GIL); every "
                                   "step is recorded as a LeRobot v3 dataset in --out.")
    p.add_argument("--uri", required=True, help="radio://0/80/2M/E7E7E7E7E7, udp://127.0.0.1:19850 or sim://w22?...")
    p.add_argument("--pilot", required=True, choices=("gamepad", "keyboard", "scripted"),
                   help="who flies: a gamepad, the keyboard (with the HUD) or the scripted pilot")
    p.add_argument("--scene", help="the course being flown (default: the scene of a sim:// URI)")
    p.add_argument("--guidance", metavar="DIR", help="a guidance model from `safegil guidance build`")
    p.add_argument("--guidance-onboard", metavar="C_DIR",
                   help="the drone computes the disturbance itself (its app's on-board guidance, exported to C_DIR "
                        "by `safegil guidance export`): the pilot's command is sent, the drone's d and V recorded. "
                        "A sim:// drone runs the C of C_DIR; a real one must carry the same guidance (checked)")
    p.add_argument("--dmax", type=validate.arg_float(0.0, 1.0), default=0.3,
                   help="dbar ~ U(0, dmax) each step (default 0.3)")
    p.add_argument("--episodes", type=validate.arg_int(1, 100_000), default=1, help="episodes to fly and record")
    p.add_argument("--out", required=True, metavar="DIR",
                   help="dataset folder (new, or existing with --append)")
    p.add_argument("--append", action="store_true", help="add episodes to an existing dataset")
    p.add_argument("--seed", type=validate.arg_seed(), default=None,
                   help="episode k is seeded SEED + k (its dbar draws, the scripted pilot); default 0, with "
                        "--append the seed after the dataset's largest (a seed the dataset holds is refused)")
    p.add_argument("--timeout", type=validate.arg_float(0.0, 3600.0, lo_open=True, unit="s"), default=30.0, metavar="S",
                   help="longest episode (s)")
    p.add_argument("--max-angle", type=validate.arg_float(0.0, 25.0, lo_open=True, unit="deg"), default=25.0,
                   metavar="DEG", help="roll/pitch limit (deg)")
    p.add_argument("--filter-margin", type=validate.arg_float(-10.0, 10.0, unit="m"), default=0.05, metavar="M",
                   help="last-resort filter: drop the disturbance when V < M (m)")
    p.add_argument("--filter-takeover", action="store_true", help="... and fly the safe control instead")
    p.add_argument("--mapping", help="gamepad mapping: xbox (default layout), ps (DualShock 4 / DualSense), "
                                     "generic, or a JSON file (axes, buttons, dead band, expo)")
    p.add_argument("--view", action="store_true", help="watch live in the rerun viewer")
    p.add_argument("--hud", action="store_true", help="show the pygame HUD (the keyboard pilot always has it)")
    add_verbosity(p, quiet="no event lines or live status line: the summary at the end only",
                  verbose="also the INFO lines of the app and of cflib")
    p.set_defaults(func=run_fly)


def _scene_for(args):
    from crazy_safegil.course.scene import load_scene
    from crazy_safegil.sim import link

    if not args.uri.startswith(KNOWN_SCHEMES):
        raise UserError(f"unknown URI {args.uri!r}: use radio://..., usb://..., udp://HOST:PORT or sim://SCENE")
    if args.uri.startswith("sim://"):
        opts = link.parse_uri(args.uri)
        return load_scene(args.scene or opts["scene"])
    if not args.scene:
        raise UserError("--scene is needed for a real or UDP drone: name the course being flown (e.g. --scene w22)")
    return load_scene(args.scene)


def run_fly(args) -> int:
    from crazy_safegil.teleop import status_line
    from crazy_safegil.teleop.app import FlyConfig
    from crazy_safegil.teleop.pilots import make_pilot
    from crazy_safegil.teleop.session import fly
    from crazy_safegil.teleop.sticks import Mapping

    # The stream of the moment (sys.stderr), not the one at set-up: the live status line redirects it
    # to print cflib's warnings above the line.
    logging.basicConfig(level=logging.INFO if level(args) == VERBOSE else logging.WARNING,
                        format="%(levelname)s %(message)s", handlers=[_StderrNow()])
    scene = _scene_for(args)
    # The settings first: FlyConfig checks every number (crazy_safegil.validate) before anything is opened.
    seed = 0 if args.seed is None else args.seed
    cfg = FlyConfig(scene=scene, dmax=args.dmax, episodes=args.episodes, seed=seed,
                    episode_timeout_s=args.timeout, max_angle_deg=args.max_angle,
                    filter_margin_m=args.filter_margin, filter_takeover=args.filter_takeover)
    mapping = Mapping.load(args.mapping) if args.mapping else None
    pilot = make_pilot(args.pilot, scene, seed, mapping)
    try:
        # -q: no observer, as the demo's collection flies: the summary below only
        with status_line.for_stdout() if level(args) > QUIET else contextlib.nullcontext() as display:
            session = fly(args.uri, cfg, pilot, args.out, guidance=args.guidance,
                          guidance_onboard=args.guidance_onboard, append=args.append,
                          seed_from_dataset=args.append and args.seed is None, view=args.view,
                          hud=args.hud or args.pilot == "keyboard", observer=display)
    except Terminated as exc:             # Ctrl-C, SIGTERM: landed; the same summary, then the signal's line
        if exc.done is not None:
            _print_summary(args, exc.done)
        raise
    _print_summary(args, session)
    return 0


class _StderrNow(logging.StreamHandler):
    @property
    def stream(self):
        return sys.stderr

    @stream.setter
    def stream(self, _value):
        pass


def _print_summary(args, session) -> None:
    from crazy_safegil.teleop import status_line

    for e in session.episodes:
        print(status_line.episode_line(e))
    loop = status_line.loop_line(session.stats)
    if loop is not None:
        print(loop)
    if session.ending is not None:
        print(f"ended early ({session.ending}): {len(session.episodes)} of {args.episodes} episodes flown")
    print(f"dataset: {args.out}", file=sys.stdout)
