"""`safegil sim`: serve a simulated Crazyflie over UDP on loopback."""
from __future__ import annotations

import argparse
import logging
import signal
import threading

from crazy_safegil import validate


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("sim", help="serve a simulated Crazyflie over UDP (cflib: udp://127.0.0.1:PORT)",
                       description="Serve a simulated Crazyflie 2.1 (Flow deck v2, 8-zone ToF row) over UDP, "
                                   "one CRTP packet per datagram, in real time. Unmodified cflib scripts "
                                   "connect with udp://HOST:PORT.")
    p.add_argument("--scene", default="w22", help="built-in scene (empty, w11, w22, w22c, w23) or a .json path")
    p.add_argument("--udp", type=validate.arg_int(1, 65535), default=19850, metavar="PORT",
                   help="UDP port (default 19850, what cflib scans)")
    p.add_argument("--host", default="127.0.0.1", help="address to bind (default loopback only)")
    p.add_argument("--seed", type=validate.arg_seed(), default=0,
                   help="seeds where the drone stands in the start box and its sensor noise")
    p.add_argument("--noise", type=validate.arg_float(0.0, 10.0), default=1.0,
                   help="sensor noise scale (0 = exact sensors)")
    p.add_argument("--auto-reset", type=validate.arg_float(0.0, 3600.0, lo_open=True, unit="s"), default=None,
                   metavar="S",
                   help="put the drone back at the start S seconds after a crash")
    p.add_argument("--no-flow-deck", action="store_true",
                   help="a drone without its Flow deck v2 (deck.bcFlow2 0, range.zrange and motion.* read 0)")
    p.add_argument("--battery-v", type=validate.arg_float(3.0, 4.2, unit="V"), default=4.2, metavar="V",
                   help="the battery's open-circuit voltage at power-on (V; 4.2 full, 3.0 empty)")
    p.add_argument("--firmware", default=None, metavar="CHECKOUT",
                   help="firmware in the loop: fly crazyflie-firmware's own PID controller, power distribution and "
                        "Kalman filter, built from this checkout (default: $CRAZY_SAFEGIL_FIRMWARE, else the "
                        "embedded Python models)")
    p.add_argument("--duration", type=validate.arg_float(0.0, 1e6, lo_open=True, unit="s"), default=None, metavar="S",
                   help="stop after S seconds")
    p.add_argument("-v", "--verbose", action="store_true", help="log the server's start and each client")
    p.set_defaults(func=run_sim)


def run_sim(args) -> int:
    from crazy_safegil.course.scene import load_scene
    from crazy_safegil.sim import fwloop
    from crazy_safegil.sim.drone import SimulatedCrazyflie
    from crazy_safegil.sim.errors import SimError
    from crazy_safegil.sim.link import firmware_config
    from crazy_safegil.sim.udp import UdpServer

    logging.basicConfig(level=logging.INFO if args.verbose else logging.WARNING, format="%(message)s")
    scene = load_scene(args.scene)
    drone = SimulatedCrazyflie(scene, args.seed, noise_scale=args.noise,
                               config=firmware_config(not args.no_flow_deck, args.battery_v))
    drone.fw.config.auto_reset_s = args.auto_reset
    firmware_loop = fwloop.install(drone.fw, args.firmware)
    try:
        server = UdpServer(drone, args.host, args.udp)
    except OSError as exc:
        raise SimError(f"cannot bind {args.host}:{args.udp} ({exc.strerror}); pick another --udp port") from None
    done = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: done.set())
    with server:
        loops = "firmware in the loop" if firmware_loop else "embedded firmware models"
        print(f"simulated Crazyflie ({scene.name}, {loops}) on {server.uri} - Ctrl-C to stop", flush=True)
        try:
            done.wait(args.duration)
        except KeyboardInterrupt:
            pass
    bad = sum(drone.services.bad_packets.values()) + server.bad_datagrams
    print(f"served {drone.services.packets_in} packets from {server.peers_seen} connection(s); {bad} ignored")
    return 0
