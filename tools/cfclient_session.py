"""Drive the Crazyflie PC client (cfclient) against the simulated Crazyflie, headless, and take
screenshots: connect over UDP, fly with the Command Based Flight Control (high-level commander),
write a parameter from the Parameters tab, store it, read it back after a reconnect,
emergency-stop, and check the client's log for tracebacks. The simulated drone is served from
this process (what `safegil sim --udp` runs), so every step is checked on the drone's side too.
Not run by `make test` (it needs a display server and a cfclient).

Needs: Debian's xvfb, xdotool, imagemagick, libxcb-cursor0, libxcb-icccm4, libxcb-keysyms1, and
cfclient in a virtual environment of its own (`python3 -m venv /work/cfclient-venv &&
/work/cfclient-venv/bin/pip install cfclient==2026.8.1`).

Run: .venv/bin/python tools/cfclient_session.py --cfclient /work/cfclient-venv/bin/cfclient --out docs/img
"""
from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from crazy_safegil.course.scene import load_scene
from crazy_safegil.sim import fwloop
from crazy_safegil.sim.drone import SimulatedCrazyflie
from crazy_safegil.sim.udp import UdpServer

W, H = 1600, 1000
PORT = 19850          # cflib's UDP scan looks at 19850..19859 on 127.0.0.1


class Session:
    def __init__(self, cfclient: str, out: Path, display: str, log: Path):
        self.cfclient, self.out, self.display = cfclient, out, display
        self.env = dict(os.environ, DISPLAY=display)
        self.procs: list[subprocess.Popen] = []
        self.server: UdpServer | None = None
        self.home = Path(tempfile.mkdtemp(prefix="cfclient-home-"))
        self.log = log                      # the client's log (and Xvfb's)

    # ------------------------------------------------------------------ processes
    def start(self, cmd, log, **kw) -> subprocess.Popen:
        p = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, **kw)
        self.procs.append(p)
        return p

    def stop_all(self) -> None:
        if self.server is not None:
            self.server.stop()
        for p in reversed(self.procs):
            if p.poll() is None:
                p.terminate()
                try:
                    p.wait(timeout=10)
                except subprocess.TimeoutExpired:
                    p.kill()
        shutil.rmtree(self.home, ignore_errors=True)

    # ------------------------------------------------------------------ X helpers
    def x(self, *args) -> str:
        return subprocess.run(["xdotool", *args], env=self.env, capture_output=True, text=True, timeout=20).stdout

    def window(self, name: str, timeout_s: float = 120.0) -> str:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            ids = self.x("search", "--name", name).split()
            if ids:
                return ids[0]
            time.sleep(0.5)
        raise TimeoutError(f"no window named {name!r}")

    def click(self, x: int, y: int, wait_s: float = 1.0) -> None:
        # Press at once and move away after: a tooltip that opens under a resting pointer takes
        # the click instead of the button.
        self.x("mousemove", str(x), str(y))
        time.sleep(0.05)
        self.x("mousedown", "1")
        time.sleep(0.1)
        self.x("mouseup", "1")
        self.x("mousemove", "800", "990")
        time.sleep(wait_s)

    def key(self, *keys: str, wait_s: float = 0.5) -> None:
        self.x("key", *keys)
        time.sleep(wait_s)

    def type(self, text: str) -> None:
        self.x("type", "--delay", "50", text)

    def shot(self, name: str, settle_s: float = 8.0) -> Path:
        time.sleep(settle_s)              # the client repaints late on a loaded machine
        path = self.out / f"{name}.png"
        full = self.out / f".{name}-full.png"
        subprocess.run(["import", "-window", "root", str(full)], env=self.env, check=True, timeout=30)
        # Small PNGs: a 900 px wide, 48-colour image is readable and a few tens of kB.
        subprocess.run(["convert", str(full), "-resize", "900x", "-colors", "48", str(path)], check=True, timeout=30)
        full.unlink()
        fw = self.server.drone.fw
        print(f"screenshot {path}: drone z {fw.state[0, 2]:.2f} m, supervisor {fw.supervisor.state.name}, "
              f"planner {fw.hl.state}, thrust {fw.thrust_pwm:.0f}")
        return path

    # ------------------------------------------------------------------ the session
    # Widget positions at 1600 x 1000 (cfclient 2026.8.1, its default theme).
    SCAN, CONNECT, ESTOP = (390, 47), (304, 47), (767, 47)
    TAB_FLIGHT, TAB_PARAMS, TAB_CONSOLE = (74, 144), (198, 144), (301, 144)
    TAKE_OFF, LAND = (1342, 784), (1342, 829)
    GROUP_POSCTLPID, PARAM_PLIMIT = (31, 563), (90, 584)      # the tree lists groups alphabetically
    CURRENT_VALUE, SET, STORE = (1240, 366), (1320, 366), (1022, 510)

    def run(self) -> int:
        self.out.mkdir(parents=True, exist_ok=True)
        log = open(self.log, "w")
        drone = SimulatedCrazyflie(load_scene("empty"), seed=0)
        fwloop.install(drone.fw)        # firmware in the loop where $CRAZY_SAFEGIL_FIRMWARE names a checkout
        self.server = UdpServer(drone, "127.0.0.1", PORT).start()
        self.setpoints = []
        receive = drone.receive

        def counting(raw):                          # which setpoints reached the drone, for the record
            if raw and raw[0] >> 4 in (3, 7):
                self.setpoints.append((round(drone.fw.t_s, 2), raw[0] >> 4, raw[1:2].hex(), self.server.peer))
            receive(raw)
        drone.receive = counting
        fw = drone.fw
        self.start(["Xvfb", self.display, "-screen", "0", f"{W}x{H}x24", "-nolisten", "tcp"], log)
        cfg = self.home / ".config" / "cfclient"
        cfg.mkdir(parents=True)
        (cfg / "config.json").write_text(json.dumps({"open_tabs": "Flight Control,Parameters,Console"}))
        time.sleep(2)
        self.start([self.cfclient], log, cwd=self.home, env=dict(self.env, HOME=str(self.home)))
        win = self.window("Not connected")
        time.sleep(5)
        self.x("windowsize", win, str(W), str(H))
        time.sleep(2)
        self.connect(scan=True)
        self.shot("cfclient-1-connected")             # Flow deck: Hover assist mode; auto-armed
        self.until(self.TAKE_OFF, lambda: fw.state[0, 2] > 0.45, "take-off")   # high-level commander
        self.shot("cfclient-2-flying", settle_s=15.0)  # thrust, motors, supervisor: Flying (hovering)
        self.until(self.LAND, lambda: fw.state[0, 2] == 0.0 and fw.hl.state == 0, "landing")
        self.click(*self.TAB_PARAMS, wait_s=5)
        self.click(*self.GROUP_POSCTLPID, wait_s=3)
        self.click(*self.PARAM_PLIMIT, wait_s=4)       # the client asks for the default value
        def write_value():
            self.click(*self.CURRENT_VALUE, wait_s=1.5)
            self.x("key", "ctrl+a")
            self.x("type", "--delay", "100", "17.5")
            time.sleep(1.5)
            self.click(*self.SET, wait_s=1.0)

        self.until(write_value, lambda: drone.param_store.values["posCtlPid.pLimit"] == 17.5, "parameter write")
        self.until(self.STORE, lambda: "posCtlPid.pLimit" in drone.services.persistent, "persistent store")
        self.shot("cfclient-3-param-written")
        self.click(*self.CONNECT, wait_s=4)            # disconnect, connect: every value read again
        self.connect(scan=False)
        self.click(*self.TAB_PARAMS, wait_s=5)
        self.click(*self.GROUP_POSCTLPID, wait_s=3)
        self.click(*self.PARAM_PLIMIT, wait_s=4)
        self.shot("cfclient-4-param-read-back")
        self.click(*self.TAB_FLIGHT, wait_s=4)
        self.until(self.TAKE_OFF, lambda: fw.state[0, 2] > 0.3, "second take-off")
        self.until(self.ESTOP, lambda: fw.supervisor_locked, "emergency stop")  # the client's button
        time.sleep(2)
        self.shot("cfclient-5-emergency-stop")         # motors off, supervisor locked
        self.click(*self.TAB_CONSOLE, wait_s=4)
        self.shot("cfclient-6-console")
        self.click(*self.CONNECT, wait_s=3)            # disconnect
        text = open(self.log).read()
        bad = [line for line in text.splitlines() if "Traceback" in line or "ERROR" in line]
        print(f"cfclient log {self.log}: {len(text.splitlines())} lines, {len(bad)} with Traceback or ERROR")
        for line in bad[:20]:
            print("  ", line)
        return 1 if bad else 0

    def until(self, where, done, what: str, tries: int = 4, wait_s: float = 8.0) -> None:
        """Click `where` (or call it) until the simulated drone shows `done()`: the client can be
        slow to take a click on a loaded machine, and a click it ignored is retried, never assumed."""
        for _ in range(tries):
            if callable(where):
                where()
            else:
                self.click(*where, wait_s=0.5)
            deadline = time.monotonic() + wait_s
            while time.monotonic() < deadline:
                if done():
                    print("ok:", what)
                    time.sleep(1.0)
                    return
                time.sleep(0.1)
        fw = self.server.drone.fw
        raise RuntimeError(f"{what}: no effect on the simulated drone after {tries} clicks (planner state "
                           f"{fw.hl.state}, supervisor {fw.supervisor.state.name}, commander priority "
                           f"{fw.commander.priority}, z {fw.state[0, 2]:.2f} m, ignored packets "
                           f"{dict(self.server.drone.services.bad_packets)}; setpoints {self.setpoints[-5:]})")

    def connect(self, scan: bool) -> None:
        if scan:
            self.click(*self.SCAN, wait_s=8)           # finds udp://127.0.0.1:19850
        self.click(*self.CONNECT, wait_s=2)
        self.window("Connected on", timeout_s=60)
        time.sleep(12)                                # TOCs, parameters, log blocks


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cfclient", default="/work/cfclient-venv/bin/cfclient")
    ap.add_argument("--out", type=Path, default=Path("docs/img"))
    ap.add_argument("--display", default=":99")
    ap.add_argument("--log", type=Path, default=Path(tempfile.gettempdir()) / "cfclient_session.log")
    args = ap.parse_args()
    for tool in ("Xvfb", "xdotool", "import", "convert"):
        if shutil.which(tool) is None:
            print(f"{tool} not found: apt-get install xvfb xdotool imagemagick", file=sys.stderr)
            return 2
    s = Session(args.cfclient, args.out, args.display, args.log)
    try:
        return s.run()
    finally:
        s.stop_all()


if __name__ == "__main__":
    sys.exit(main())
