"""A simulated Crazyflie 2.1 with Flow deck v2 and an 8-zone ToF row, as raw CRTP in and out.

`SimulatedCrazyflie` joins the flight firmware (`firmware.py`) to the CRTP
services (`services.py`) and owns time. Both transports sit on top of it: the
in-process cflib link (`link.py`, `sim://`) and the UDP server (`udp.py`).

Time runs in one of two ways:
- real time: a `RealTimeClock` thread advances the drone with the wall clock;
- lockstep: simulated time stands still until the client drives it. Every
  setpoint packet (RPYT and every generic setpoint, stop included) advances it
  by `step_s` (10 ms by default, one cflib control period), and in-process
  callers may call `advance()` directly. Log packets due in that time are
  queued at once, so a client that sends a setpoint and waits for the next log
  sample never races the simulator. High-level commands are not setpoints.

The parameter, log and memory tables are in `params.py`, `logvars.py` and
`memories.py`; `reset()` is a reboot that keeps the clock, the radio link and
its log blocks.

Console text printed while no client is connected (the boot greeting first) is
held, as the firmware's CRTP transmit queue holds it (crazyflie-firmware crtp.c,
console.c), and goes to the next client once its transport calls
`client_connected()`: cflib's console example sees the boot text of a freshly
started drone. The hold is bounded like that queue: when it fills, the last
packet is marked "<F>" and later text is dropped until a client comes.
"""
from __future__ import annotations

import logging
import queue
import threading
import time

from crazy_safegil.course.scene import Scene
from crazy_safegil.sim import crtp, logvars, memories, params
from crazy_safegil.sim.firmware import Firmware, FirmwareConfig
from crazy_safegil.sim.services import CrtpServices, FirmwareHooks

log = logging.getLogger(__name__)

OUTBOX_MAX = 4096
# The firmware's CRTP transmit queue (crtp.c CRTP_TX_QUEUE_SIZE): console packets waiting for a client.
CONSOLE_HOLD_PACKETS = 200
CONSOLE_FULL_MARKER = b"<F>\n"         # console.c bufferFullMsg


class SimulatedCrazyflie(FirmwareHooks):
    """One simulated drone. Thread-safe: every entry point takes `self.lock`."""

    def __init__(self, scene: Scene, seed: int = 0, *, lockstep: bool = False, step_s: float = 0.01,
                 noise_scale: float = 1.0, config: FirmwareConfig | None = None):
        self.scene = scene
        self.lockstep = lockstep
        self.step_s = step_s
        self.lock = threading.RLock()
        self.fw = Firmware(scene, seed, config)
        self.fw.set_noise_scale(noise_scale)
        # Bounded: with no client reading, a real-time drone's log stream must not grow without end.
        self.outbox: queue.Queue[bytes] = queue.Queue(maxsize=OUTBOX_MAX)
        self.dropped_out = 0
        # Where outgoing packets go: the outbox for the in-process link; the UDP server
        # replaces it with a direct send, saving a thread hop on every log packet.
        self.sink = self._to_outbox
        self._link_down_until_ms = -1
        self.client = False              # a transport has a client on the link (client_connected)
        self.console_held: list[bytes] = []
        self.console_dropped = 0         # console packets lost because the hold was full
        self.param_store = params.ParamStore()
        self.services = CrtpServices(self, logvars.build(self), params.build(self, self.param_store),
                                     memories.flow_deck_memories(lambda: self.fw.hl))
        self._greet()

    # ------------------------------------------------------------------ transports' side
    def receive(self, raw: bytes) -> None:
        """One raw CRTP packet from the client; replies (and, in lockstep, log data) go to `outbox`."""
        with self.lock:
            if self.link_down:
                self.services.bad_packets["dropped: link down"] += 1
                # The packet is lost, but the client's clock still runs: in lockstep its
                # setpoints keep driving simulated time, or the outage would never end.
                if self.lockstep and self._is_setpoint(raw):
                    self._advance_locked(self.step_s)
                return
            replies = self.services.handle(bytes(raw))
            self._send(replies)
            if self.lockstep and self._is_setpoint(raw):
                self._advance_locked(self.step_s)
            elif self.fw.console:
                self._flush_console()

    def advance(self, seconds: float) -> None:
        """Advance simulated time, queueing the log packets that fall due."""
        with self.lock:
            self._advance_locked(seconds)

    def _advance_locked(self, seconds: float) -> None:
        ticks = max(0, int(round(seconds / 0.002)))
        fw = self.fw
        for _ in range(ticks):
            fw._tick()
            if fw.tick % 5 == 0:
                self._send(self.services.due_log_packets(fw.time_ms))
        if fw.console:
            self._flush_console()

    def _flush_console(self) -> None:
        lines, self.fw.console = self.fw.console, []
        for line in lines:
            self._print(line)

    def _print(self, text: str) -> None:
        packets = self.services.console_packets(text)
        if self.client:
            self._send(packets)
            return
        held = self.console_held
        for p in packets:
            if len(held) >= CONSOLE_HOLD_PACKETS:
                self.console_dropped += 1
            elif len(held) == CONSOLE_HOLD_PACKETS - 1:
                held.append(_with_full_marker(p))
            else:
                held.append(p)

    def client_connected(self) -> None:
        """A client has opened the link: it gets the console text held since boot or since the last
        client went, then everything as it is printed."""
        with self.lock:
            self.client = True
            held, self.console_held = self.console_held, []
            self._send(held)

    def client_gone(self) -> None:
        """The client closed the link or went silent: console text is held again."""
        with self.lock:
            self.client = False

    def _send(self, packets: list[bytes]) -> None:
        if self.link_down:
            return
        for p in packets:
            self.sink(p)

    def _to_outbox(self, raw: bytes) -> None:
        try:
            self.outbox.put_nowait(raw)
        except queue.Full:
            self.dropped_out += 1

    @staticmethod
    def _is_setpoint(raw: bytes) -> bool:
        if not raw:
            return False
        port, channel = raw[0] >> 4, raw[0] & 0x03
        return (port == crtp.Port.COMMANDER and channel == 0) or (port == crtp.Port.GENERIC_SETPOINT and channel == 0)

    @property
    def link_down(self) -> bool:
        return self.fw.time_ms < self._link_down_until_ms if self.lockstep else \
            time.monotonic() * 1000 < self._link_down_until_ms

    def drop_link(self, duration_s: float) -> None:
        """Lose the radio link both ways for `duration_s` (simulated time in lockstep, wall time otherwise)."""
        with self.lock:
            now = self.fw.time_ms if self.lockstep else time.monotonic() * 1000
            self._link_down_until_ms = now + duration_s * 1000.0

    def install_app(self, app) -> None:
        """Run an onboard app (onboard.OnboardApp) as if it had been flashed: it flies as `Firmware.set_app`
        makes it, and its parameters join the table (params.py). Do it before a client connects."""
        with self.lock:
            if self.services.blocks or self.fw.app is not None:
                raise RuntimeError("install one app, before a client connects (its TOCs change)")
            self.fw.set_app(app)
            self.services.set_tables(logvars.build(self), params.build(self, self.param_store))

    def install_controller(self, controller) -> None:
        """Run an out-of-tree controller stage on board (firmware.OnboardController), its log variables
        and parameters in the tables (logvars.py, params.py), as if it had been flashed: do it before a
        client connects."""
        with self.lock:
            if self.services.blocks or self.fw.controller is not None:
                raise RuntimeError("install one controller, before a client connects (its TOCs change)")
            self.fw.set_controller(controller)
            self.services.set_tables(logvars.build(self), params.build(self, self.param_store))

    def reset(self) -> None:
        """Reboot the drone at the start of its scene, keeping the clock (log timestamps stay monotonic),
        the radio link and its log blocks; parameters return to their defaults or stored values."""
        with self.lock:
            self.fw.reset(keep_time=True)
            self.param_store.reboot()
            self.services.reboot()
            # A reboot clears the RAM that held text for a client that never came.
            self.console_held = []
            self._greet()

    def _greet(self) -> None:
        self._print(f"SYS: Crazyflie 2.1 (simulated), scene {self.scene.name}, seed {self.fw.seed}\n")

    # ------------------------------------------------------------------ FirmwareHooks
    def time_ms(self) -> int:
        return self.fw.time_ms

    def rpyt(self, roll_deg, wire_pitch_deg, wire_yawrate_deg_s, thrust) -> None:
        self.fw.apply_rpyt(roll_deg, wire_pitch_deg, wire_yawrate_deg_s, thrust)

    def generic_setpoint(self, kind: int, payload: bytes) -> str | None:
        return self.fw.apply_generic(kind, payload)

    def stop(self) -> None:
        self.fw.apply_stop()

    def notify_stop(self, remain_valid_ms: int) -> None:
        self.fw.notify_setpoint_stop(remain_valid_ms)

    def high_level(self, cmd: int, payload: bytes) -> int | str:
        return self.fw.hl.handle(cmd, payload, self.fw.t_s)

    def supervisor_bitfield(self) -> int:
        return self.fw.supervisor.info

    def arm(self, do_arm: bool | None) -> tuple[bool, bool]:
        sup = self.fw.supervisor
        ok = False if do_arm is None else sup.request_arming(do_arm)
        return ok, sup.is_armed

    def recover(self) -> tuple[bool, bool]:
        sup = self.fw.supervisor
        ok = sup.request_crash_recovery()
        return ok, not sup.is_crashed

    def emergency_stop(self) -> None:
        self.fw.emergency_stop()

    def emergency_stop_watchdog(self) -> None:
        self.fw.supervisor.feed_emergency_stop_watchdog(self.fw.time_ms)


def _with_full_marker(raw: bytes) -> bytes:
    """console.c addBufferFullMarker: "<F>\\n" after the text (before its newline), overwriting the end
    of a full packet."""
    head, data = raw[:1], raw[1:]
    if data.endswith(b"\n"):
        data = data[:-1]
    return head + data[:crtp.MAX_PAYLOAD - len(CONSOLE_FULL_MARKER)] + CONSOLE_FULL_MARKER


class RealTimeClock:
    """Advances a simulated drone with the wall clock on absolute 10 ms deadlines."""

    def __init__(self, drone: SimulatedCrazyflie, period_s: float = 0.01):
        self.drone = drone
        self.period_s = period_s
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="sim-clock", daemon=True)

    def start(self) -> "RealTimeClock":
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)

    def _run(self) -> None:
        deadline = time.perf_counter()
        while not self._stop.is_set():
            deadline += self.period_s
            delay = deadline - time.perf_counter()
            if delay > 0:
                time.sleep(delay)
            elif delay < -0.1:
                # Far behind (machine stalled): drop the backlog instead of fast-forwarding.
                deadline = time.perf_counter()
            self.drone.advance(self.period_s)
