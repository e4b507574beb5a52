"""`safegil demo`: what `make demo` runs.

Until the full SAFE-GIL study lands (issue 7 of 7), the demo flies the scripted
pilot through the `w22` course with real cflib over the in-process simulator
(`sim://`), prints a flight summary and saves a rerun recording.
"""
from __future__ import annotations

import argparse
import time
from pathlib import Path


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("demo", help="fly the scripted pilot through a course over sim:// and summarise",
                       description="Fly the scripted pilot through an obstacle course with cflib over the "
                                   "simulated Crazyflie, print a summary and save a rerun .rrd.")
    p.add_argument("--scene", default="w22")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--realtime", action="store_true", help="fly in real time instead of lockstep")
    p.add_argument("--out", default="out/demo", help="output folder (default out/demo)")
    p.add_argument("--view", action="store_true", help="also open the rerun viewer")
    p.set_defaults(func=run_demo)


def run_demo(args) -> int:
    import cflib.crtp

    from crazy_safegil.sim import link
    from crazy_safegil.sim.scene import load_scene
    from crazy_safegil.teleop.flight import connect, fly
    from crazy_safegil.teleop.rerun_view import FlightView
    from crazy_safegil.teleop.scripted import ScriptedPilot

    scene = load_scene(args.scene)
    cflib.crtp.init_drivers()
    link.register()
    uri = f"sim://{args.scene}?seed={args.seed}&lockstep={0 if args.realtime else 1}"
    out = Path(args.out)
    rrd = out / f"flight_{scene.name}_seed{args.seed}.rrd"
    view = FlightView(scene, rrd, spawn=args.view)
    pilot = ScriptedPilot(scene, seed=args.seed)
    t0 = time.perf_counter()
    scf = connect(uri)
    try:
        result = fly(scf, scene, pilot, on_step=lambda s: view.log_step(
            s["t_s"], (s["x"], s["y"], s["z"]), s["yaw_deg"], s["tof_mm"],
            series={"stick/roll_deg": s["roll_deg"], "stick/pitch_deg": s["pitch_deg"],
                    "clearance_m": s["clearance_m"]}))
    finally:
        scf.close_link()
        view.close()
        link.forget(uri)
    print(f"{uri}: {result.summary()}")
    print(f"wall time {time.perf_counter() - t0:.1f} s; rerun recording: {rrd} (view with `rerun {rrd}`)")
    return 1 if result.crashed else 0
