"""One flight over cflib: connect, take off, run a pilot at 100 Hz on telemetry, land, summarise.

The same code flies a real Crazyflie (`radio://`), the in-process simulator
(`sim://`, lockstep or real time) and the UDP simulator (`udp://`). The loop is
paced by telemetry: each step sends the command, then waits for the next
sample of every log block (10 ms on the drone; in lockstep the setpoint itself
advances the simulator), so a missing sample within `link_timeout_s` means a
lost link, and the flight ends with a stop.
"""
from __future__ import annotations

import math
import threading
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Protocol

import numpy as np
from cflib.crazyflie import Crazyflie
from cflib.crazyflie.syncCrazyflie import SyncCrazyflie

from crazy_safegil.sim import collision
from crazy_safegil.sim.scene import Scene
from crazy_safegil.teleop.telemetry import Telemetry

CONNECT_TIMEOUT_S = 15.0
# cflib caches log/param TOCs by CRC here, like the Crazyflie PC client does in its own folder.
TOC_CACHE_DIR = Path.home() / ".cache" / "crazy_safegil" / "toc"


class LinkError(RuntimeError):
    """The Crazyflie could not be reached, or stopped answering."""


class Pilot(Protocol):
    z_m: float

    def command(self, x: float, y: float, vx: float, vy: float) -> tuple[float, float]: ...


@dataclass
class FlightResult:
    duration_s: float = 0.0
    crashed: bool = False
    reached_goal: bool = False
    link_lost: bool = False
    min_clearance_m: float = math.inf
    samples: list[dict] = field(default_factory=list)

    def summary(self) -> str:
        outcome = "CRASHED" if self.crashed else "reached the goal" if self.reached_goal else \
            "lost the link" if self.link_lost else "timed out"
        return (f"flight time {self.duration_s:.2f} s, closest approach to an obstacle "
                f"{self.min_clearance_m:.3f} m, {outcome}")


def connect(uri: str, timeout_s: float = CONNECT_TIMEOUT_S, cache_dir: str | Path | None = TOC_CACHE_DIR) -> SyncCrazyflie:
    """Open a cflib link under a timeout (SyncCrazyflie waits forever on a silent link)."""
    if cache_dir is not None:
        Path(cache_dir).mkdir(parents=True, exist_ok=True)
    scf = SyncCrazyflie(uri, cf=Crazyflie(rw_cache=None if cache_dir is None else str(cache_dir)))
    failure: list[BaseException] = []

    def target():
        try:
            scf.open_link()
        except BaseException as exc:  # noqa: BLE001 - reported below
            failure.append(exc)

    t = threading.Thread(target=target, name="cf-connect", daemon=True)
    t.start()
    t.join(timeout_s)
    if t.is_alive():
        scf.cf.close_link()
        raise LinkError(f"no answer from {uri} within {timeout_s:.0f} s: is the Crazyflie on and in range?")
    if failure:
        first_line = str(failure[0]).strip().splitlines()
        raise LinkError(f"could not connect to {uri}: {first_line[-1] if first_line else failure[0]!r}")
    return scf


def fly(scf: SyncCrazyflie, scene: Scene, pilot: Pilot, max_time_s: float = 30.0,
        on_step: Callable[[dict], None] | None = None, link_timeout_s: float = 0.1,
        takeoff_s: float = 1.5, radius_m: float = 0.06) -> FlightResult:
    """Fly one episode: take off to the pilot's height, let it fly, land. Always ends with a stop."""
    cf = scf.cf
    tel = Telemetry(cf).start()
    res = FlightResult()
    z_target = pilot.z_m
    last_ts = None
    t0 = None
    try:
        cf.commander.send_setpoint(0, 0, 0, 0)           # release the firmware's thrust lock
        steps = int(round((takeoff_s + max_time_s) / 0.01))
        roll = pitch = 0.0
        for k in range(steps):
            flying = k * 0.01 >= takeoff_s
            z = z_target if flying else z_target * min(1.0, (k + 1) * 0.01 / (0.7 * takeoff_s))
            # zdistance setpoints take pitch with the sign opposite to send_setpoint's.
            cf.commander.send_zdistance_setpoint(roll, -pitch, 0.0, z)
            if not tel.wait_newer(last_ts, link_timeout_s):
                res.link_lost = True
                break
            snap = tel.snapshot()
            last_ts = snap["timestamp_ms"]
            t0 = last_ts if t0 is None else t0
            x, y = snap.get("sim.x", snap["stateEstimate.x"]), snap.get("sim.y", snap["stateEstimate.y"])
            vx, vy = snap.get("sim.vx", snap["stateEstimate.vx"]), snap.get("sim.vy", snap["stateEstimate.vy"])
            clearance = float(collision.clearance_m(np.array([[x, y]]), scene, radius_m)[0])
            res.min_clearance_m = min(res.min_clearance_m, clearance)
            roll, pitch = pilot.command(x, y, vx, vy) if flying else (0.0, 0.0)
            step = {"t_s": (last_ts - t0) / 1000.0, "x": x, "y": y, "z": snap["stateEstimate.z"],
                    "yaw_deg": snap["stateEstimate.yaw"], "roll_deg": roll, "pitch_deg": pitch,
                    "clearance_m": clearance, "tof_mm": [snap[f"tofrow.d{i}"] for i in range(8)]}
            res.samples.append(step)
            if on_step:
                on_step(step)
            if snap.get("sim.crashed", 0):
                res.crashed = True
                break
            if flying and bool(collision.in_goal(np.array([[x, y]]), scene)[0]):
                res.reached_goal = True
                break
        res.duration_s = max(0.0, (last_ts - t0) / 1000.0 - takeoff_s) if last_ts is not None else 0.0
        if not (res.crashed or res.link_lost):
            _land(cf, tel, z_target, last_ts, link_timeout_s)
    finally:
        cf.commander.send_stop_setpoint()
        cf.commander.send_notify_setpoint_stop()
        tel.stop()
    return res


def _land(cf: Crazyflie, tel: Telemetry, z_from: float, last_ts, link_timeout_s: float, land_s: float = 1.0) -> None:
    n = int(land_s / 0.01)
    for k in range(n):
        cf.commander.send_zdistance_setpoint(0.0, 0.0, 0.0, max(0.0, z_from * (1 - (k + 1) / n)))
        if not tel.wait_newer(last_ts, link_timeout_s):
            return
        last_ts = tel.snapshot()["timestamp_ms"]
