"""`sim://SCENE?seed=N&...`: an in-process cflib link driver to a simulated Crazyflie.

Register once with `register()` (idempotent, no patching of cflib: the driver is
inserted at the front of `cflib.crtp.CLASSES`, and raises WrongUriType for every
URI that is not `sim://`, so radio, USB and UDP links are untouched).

URI query parameters:
    seed=N          initial position and sensor noise (default 0)
    lockstep=1      simulated time advances only as the client drives it (default 0: real time)
    step=0.01       lockstep: seconds advanced by each setpoint packet
    noise=1.0       sensor noise scale (0 = exact sensors)
    autoreset=S     put the drone back at the start S seconds after a crash
    id=NAME         extra key, to hold several drones on one scene
    firmware=PATH   firmware in the loop from this crazyflie-firmware checkout (default: the environment
                    variable CRAZY_SAFEGIL_FIRMWARE, else the embedded Python models; sim/fwloop.py)
    flowdeck=0      no Flow deck v2 on the drone (deck.bcFlow2 0, range.zrange and motion.* 0; default 1)
    battery=V       the battery's open-circuit voltage at power-on, 3.0 .. 4.2 V (default 4.2: full)

A drone lives as long as its URI is in use and across reconnects, like a real
one staying powered; `get_drone(uri)` returns it (for tests and lockstep
drivers), `forget(uri)` / `forget_all()` power it off.
"""
from __future__ import annotations

import queue
import threading
import time
from urllib.parse import parse_qs, urlsplit

import cflib.crtp
from cflib.crtp.crtpdriver import CRTPDriver
from cflib.crtp.crtpstack import CRTPPacket
from cflib.crtp.exceptions import WrongUriType

from crazy_safegil.course.scene import load_scene
from crazy_safegil.sim import fwloop
from crazy_safegil.sim.crtp import is_zero_rpyt
from crazy_safegil.sim.drone import RealTimeClock, SimulatedCrazyflie
from crazy_safegil.sim.errors import SimError
from crazy_safegil.sim.firmware import FirmwareConfig

SCHEME = "sim://"
RECEIVE_SLICE_S = 0.05
_QUERY_KEYS = {"seed", "lockstep", "step", "noise", "autoreset", "id", "firmware", "flowdeck", "battery"}
BATTERY_RANGE_V = (3.0, 4.2)

_drones: dict[str, tuple[SimulatedCrazyflie, RealTimeClock | None]] = {}
_drones_lock = threading.Lock()


def parse_uri(uri: str) -> dict:
    """Validate a sim:// URI; SimError with one line saying what is wrong."""
    if not uri.startswith(SCHEME):
        raise SimError(f"not a simulator URI: {uri!r} (expected sim://SCENE?seed=N)")
    parts = urlsplit(uri)
    # sim://w22 names a built-in scene; sim:///abs/path/scene.json a file.
    scene = parts.netloc + parts.path if parts.netloc else parts.path
    if not scene:
        raise SimError(f"no scene in {uri!r}: write sim://w22?seed=0")
    query = parse_qs(parts.query, keep_blank_values=True)
    unknown = set(query) - _QUERY_KEYS
    if unknown:
        raise SimError(f"unknown option {sorted(unknown)[0]!r} in {uri!r}; known: {', '.join(sorted(_QUERY_KEYS))}")

    def one(key, cast, default):
        if key not in query:
            return default
        try:
            return cast(query[key][-1])
        except ValueError:
            raise SimError(f"bad value for {key!r} in {uri!r}: {query[key][-1]!r}") from None

    opts = {
        "scene": scene,
        "seed": one("seed", int, 0),
        "lockstep": one("lockstep", _flag, False),
        "step_s": one("step", float, 0.01),
        "noise_scale": one("noise", float, 1.0),
        "auto_reset_s": one("autoreset", float, None),
        "firmware": one("firmware", str, None),
        "flow_deck": one("flowdeck", _flag, True),
        "battery_v": one("battery", float, None),
    }
    if not 0.002 <= opts["step_s"] <= 1.0:
        raise SimError(f"step must be in [0.002, 1] s, got {opts['step_s']} in {uri!r}")
    lo, hi = BATTERY_RANGE_V
    if opts["battery_v"] is not None and not lo <= opts["battery_v"] <= hi:
        raise SimError(f"battery must be in [{lo}, {hi}] V, got {opts['battery_v']} in {uri!r}")
    return opts


def _flag(s: str) -> bool:
    if s.lower() in ("1", "true", "yes"):
        return True
    if s.lower() in ("0", "false", "no"):
        return False
    raise ValueError(s)


def firmware_config(flow_deck: bool = True, battery_v: float | None = None) -> FirmwareConfig:
    """The drone's hardware as a FirmwareConfig: with or without its Flow deck, its battery's charge."""
    return FirmwareConfig(decks=("bcFlow2",) if flow_deck else (), battery_v=battery_v)


def get_drone(uri: str) -> SimulatedCrazyflie:
    """The drone behind a sim:// URI, created (and for real time, started) on first use."""
    opts = parse_uri(uri)
    with _drones_lock:
        if uri not in _drones:
            drone = SimulatedCrazyflie(load_scene(opts["scene"]), opts["seed"], lockstep=opts["lockstep"],
                                       step_s=opts["step_s"], noise_scale=opts["noise_scale"],
                                       config=firmware_config(opts["flow_deck"], opts["battery_v"]))
            drone.fw.config.auto_reset_s = opts["auto_reset_s"]
            fwloop.install(drone.fw, opts["firmware"])
            clock = None if opts["lockstep"] else RealTimeClock(drone).start()
            _drones[uri] = (drone, clock)
        return _drones[uri][0]


def forget(uri: str) -> None:
    with _drones_lock:
        entry = _drones.pop(uri, None)
    if entry and entry[1]:
        entry[1].stop()


def forget_all() -> None:
    for uri in list(_drones):
        forget(uri)


class SimDriver(CRTPDriver):
    """cflib link driver for sim:// URIs."""

    def __init__(self):
        super().__init__()
        # In-process and lossless: cflib must not resend packets after 0.2 s.
        self.needs_resending = False
        self._drone: SimulatedCrazyflie | None = None
        self._uri = ""
        self._held: bytes | None = None

    def connect(self, uri, radio_link_statistics_callback, link_error_callback):
        if not isinstance(uri, str) or not uri.startswith(SCHEME):
            raise WrongUriType("Not a sim:// URI")
        self._drone = get_drone(uri)
        self._uri = uri
        self._held: bytes | None = None
        # A new link sees only what the drone sends from now on, and the console text held for it.
        _drain(self._drone.outbox)
        self._drone.client_connected()

    def send_packet(self, pk):
        drone = self._drone
        if drone is None:
            return
        raw = bytes([pk.header]) + bytes(pk.data)
        held, self._held = self._held, None
        if held is not None:
            drone.receive(held)
        if is_zero_rpyt(raw):
            self._held = raw          # delivered with the next packet; lost if the link closes first
        else:
            drone.receive(raw)

    def receive_packet(self, wait=0):
        # Waits in short slices so that close() frees cflib's receive thread at once.
        deadline = None if wait < 0 else time.monotonic() + wait
        while True:
            drone = self._drone
            if drone is None:
                return None
            try:
                if wait == 0:
                    raw = drone.outbox.get_nowait()
                else:
                    left = RECEIVE_SLICE_S if deadline is None else min(RECEIVE_SLICE_S, deadline - time.monotonic())
                    raw = drone.outbox.get(timeout=max(left, 0.0))
                return CRTPPacket(raw[0], raw[1:])
            except queue.Empty:
                if wait == 0 or (deadline is not None and time.monotonic() >= deadline):
                    return None

    def get_status(self):
        return "simulated Crazyflie (in-process)"

    def get_name(self):
        return "sim"

    def scan_interface(self, address=None):
        return []

    def enum(self):
        return []

    def get_help(self):
        return "sim://SCENE?seed=N&lockstep=1 (scenes: see `safegil sim --help`)"

    def close(self):
        self._held = None             # as the Crazyradio driver: what was not sent yet is dropped
        if self._drone is not None:
            self._drone.client_gone()
        self._drone = None


def _drain(q: queue.Queue) -> None:
    try:
        while True:
            q.get_nowait()
    except queue.Empty:
        pass


def register() -> None:
    """Make cflib open sim:// URIs. Idempotent; leaves every other driver in place."""
    if SimDriver not in cflib.crtp.CLASSES:
        cflib.crtp.CLASSES.insert(0, SimDriver)
