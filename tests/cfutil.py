"""Test helpers around real cflib classes: every wait has a timeout."""
from __future__ import annotations

import socket
import threading
import time

from cflib.crazyflie import Crazyflie
from cflib.crazyflie.log import LogConfig
from cflib.crazyflie.syncCrazyflie import SyncCrazyflie

from crazy_safegil.course.frames import VZ, Z
from crazy_safegil.dataset.store import DatasetWriter
from crazy_safegil.teleop import landing
from crazy_safegil.teleop.app import TeleopApp
from crazy_safegil.teleop.flight import connect

CONNECT_TIMEOUT_S = 15.0


def open_link(uri: str, cache_dir: str | None = None, timeout_s: float = CONNECT_TIMEOUT_S) -> SyncCrazyflie:
    """The app's own connect (SyncCrazyflie.open_link under a timeout)."""
    return connect(uri, timeout_s, cache_dir)


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def fly_app(uri: str, pilot, out, cfg, *, lockstep: bool, cache_dir=None):
    """The app over cflib, recording into `out`; returns (app, the exception run() raised or None)."""
    writer = DatasetWriter(out)
    scf = connect(uri, cache_dir=cache_dir)
    app = TeleopApp(scf.cf, cfg, pilot, writer, lockstep=lockstep)
    raised = None
    try:
        app.run()
    except BaseException as exc:  # noqa: BLE001 - the callers look at it
        raised = exc
    finally:
        writer.close()
        scf.close_link()
    return app, raised


def wait_params(scf: SyncCrazyflie, timeout_s: float = CONNECT_TIMEOUT_S) -> None:
    if not scf._params_updated_event.wait(timeout_s):
        raise TimeoutError("parameter values did not all arrive")


class LogRecorder:
    """Starts a LogConfig and keeps every sample (timestamp ms, data dict, arrival time s)."""

    def __init__(self, cf: Crazyflie, name: str, variables: list[tuple[str, str | None]], period_ms: int = 10):
        self.samples: list[tuple[int, dict, float]] = []
        self._cond = threading.Condition()
        self.conf = LogConfig(name=name, period_in_ms=period_ms)
        for var, fetch in variables:
            self.conf.add_variable(var, fetch)
        cf.log.add_config(self.conf)
        self.conf.data_received_cb.add_callback(self._on_data)
        self.conf.start()
        # start() only sends the request; in lockstep, samples count only once the block runs.
        deadline = time.monotonic() + 5.0
        while not self.conf.started:
            if time.monotonic() > deadline:
                raise TimeoutError(f"log block {name} did not start")
            time.sleep(0.002)

    def _on_data(self, ts, data, conf):
        with self._cond:
            self.samples.append((ts, dict(data), time.perf_counter()))
            self._cond.notify_all()

    def wait_for(self, n: int, timeout_s: float = 5.0) -> list:
        deadline = time.monotonic() + timeout_s
        with self._cond:
            while len(self.samples) < n:
                left = deadline - time.monotonic()
                if left <= 0:
                    raise TimeoutError(f"{self.conf.name}: {len(self.samples)} of {n} log samples")
                self._cond.wait(left)
            return list(self.samples)

    def latest(self, timeout_s: float = 5.0) -> dict:
        return self.wait_for(1, timeout_s)[-1][1]

    def stop(self) -> None:
        self.conf.stop()


class Truth:
    """Watches the simulated firmware tick by tick: every arrival on the floor and every motor stop."""

    def __init__(self, drone):
        self.fw = drone.fw
        self.touchdowns_m_s: list[float] = []    # speed (m/s) of each arrival on the floor
        self.stops_in_air: list[float] = []      # heights (m) at which the motors were stopped in the air
        original = self.fw._tick

        def tick():
            z0, vz0, flying0 = float(self.fw.state[0, Z]), float(self.fw.state[0, VZ]), self.fw.is_flying
            original()
            z1 = float(self.fw.state[0, Z])
            if z0 > 0.0 and z1 <= 0.0:
                # The speed just before contact: vz of the last tick in the air plus one tick of gravity.
                self.touchdowns_m_s.append(abs(vz0) + 9.81 * 0.002)
            if flying0 and not self.fw.is_flying and z1 > 0.02:
                self.stops_in_air.append(z1)

        self.fw._tick = tick

    def assert_landed(self):
        assert not self.fw.crashed, f"crashed (code {self.fw.crash_code})"
        assert self.stops_in_air == [], f"motors stopped in the air at {self.stops_in_air} m"
        assert self.touchdowns_m_s, "never touched down"
        print("touchdowns_m_s", [round(v, 3) for v in self.touchdowns_m_s])
        assert max(self.touchdowns_m_s) < landing.TOUCHDOWN_MAX_M_S, self.touchdowns_m_s
        assert float(self.fw.state[0, Z]) < 0.01 and not self.fw.is_flying


def wait_until(predicate, timeout_s: float = 5.0, what: str = "condition") -> None:
    deadline = time.monotonic() + timeout_s
    while not predicate():
        if time.monotonic() > deadline:
            raise TimeoutError(f"{what} not reached within {timeout_s} s")
        time.sleep(0.002)


class FastClock:
    """Runs a lockstep drone's clock on its own, as fast as the machine allows (in 10 ms steps),
    for cflib code that waits on the drone without sending setpoints (reset_estimator, memory
    reads): simulated seconds pass in a fraction of a wall second."""

    def __init__(self, drone, step_s: float = 0.01):
        self.drone = drone
        self.step_s = step_s
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="fast-clock", daemon=True)

    def _run(self) -> None:
        while not self._stop.is_set():
            self.drone.advance(self.step_s)
            time.sleep(0.0002)        # let cflib's threads take the lock and the GIL

    def __enter__(self) -> "FastClock":
        self._thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self._stop.set()
        self._thread.join(timeout=5.0)
