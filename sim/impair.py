"""A lossy, jittery downlink for the real-time simulator: telemetry as a radio delivers it.

Over a real Crazyradio the log stream is not a clean 100 Hz: log packets are lost (the drone's
radio queue overflows, a packet misses its retries), whole spells of them go missing (interference,
a turn of the antenna), and the rest arrive late by a few milliseconds, several at once. A client
tested only against the simulator's clean stream never sees that. `Impairment` sits between the
drone and its transport (it wraps `SimulatedCrazyflie.sink`, whichever transport set it) and:

- drops each log data packet (port 5, channel 2) with probability `drop`;
- drops every log data packet during outages of `burst_s`, starting at random moments (a Poisson
  process of `bursts_per_s`);
- delays every outgoing packet by U(0, jitter_s), keeping their order (a radio delivers in order).

Only log data is dropped: the link layer of a real radio retries everything else (parameter and
log-block answers, console), so those arrive, late. Seeded: the same seed gives the same draws.
"""
from __future__ import annotations

import collections
import random
import threading
import time
from dataclasses import dataclass

from crazy_safegil.sim.crtp import Port, header

_LOG_DATA_HEADER = header(Port.LOG, 2)


@dataclass(frozen=True)
class ImpairmentConfig:
    drop: float = 0.0             # probability that a log data packet is lost
    burst_s: float = 0.0          # length of an outage: every log data packet lost (s)
    bursts_per_s: float = 0.0     # mean rate of outages (1/s)
    jitter_s: float = 0.0         # each packet is delayed by U(0, jitter_s) (s), order kept
    seed: int = 0

    def __post_init__(self):
        if not 0.0 <= self.drop <= 1.0:
            raise ValueError(f"drop {self.drop} is not a probability (0..1)")
        for name in ("burst_s", "bursts_per_s", "jitter_s"):
            v = getattr(self, name)
            if not 0.0 <= v <= 10.0:
                raise ValueError(f"{name} {v} is out of range (0..10)")


class Impairment:
    """Wraps a drone's packet sink; `start()` before packets flow, `stop()` when done (a thread
    releases the delayed packets). Counters: `sent`, `dropped`."""

    def __init__(self, config: ImpairmentConfig):
        self.config = config
        self._rng = random.Random(config.seed)
        self._sink = None
        self._queue: collections.deque[tuple[float, bytes]] = collections.deque()
        self._cond = threading.Condition()
        self._stop = False
        self._last_release = 0.0
        self._outage_until = 0.0
        self._next_outage = self._draw_gap(time.monotonic())
        self._thread = threading.Thread(target=self._run, name="sim-impair", daemon=True)
        self.sent = 0
        self.dropped = 0

    def wrap(self, sink):
        """The sink to install instead of `sink` (e.g. `drone.sink = imp.wrap(drone.sink)`)."""
        self._sink = sink
        return self.send

    def start(self) -> "Impairment":
        self._thread.start()
        return self

    def stop(self) -> None:
        with self._cond:
            self._stop = True
            self._cond.notify_all()
        self._thread.join(timeout=2.0)

    def _draw_gap(self, now: float) -> float:
        rate = self.config.bursts_per_s
        return now + self._rng.expovariate(rate) if rate > 0 and self.config.burst_s > 0 else float("inf")

    def _lost(self, raw: bytes, now: float) -> bool:
        if not raw or raw[0] != _LOG_DATA_HEADER:
            return False
        while now >= self._next_outage:
            self._outage_until = self._next_outage + self.config.burst_s
            self._next_outage = self._draw_gap(self._outage_until)
        return now < self._outage_until or self._rng.random() < self.config.drop

    def send(self, raw: bytes) -> None:
        now = time.monotonic()
        with self._cond:
            if self._lost(raw, now):
                self.dropped += 1
                return
            if self.config.jitter_s <= 0.0:
                self.sent += 1
                sink = self._sink
            else:
                self._last_release = max(self._last_release, now + self._rng.uniform(0.0, self.config.jitter_s))
                self._queue.append((self._last_release, raw))
                self._cond.notify_all()
                return
        sink(raw)

    def _run(self) -> None:
        while True:
            with self._cond:
                while not self._stop and (not self._queue or self._queue[0][0] > time.monotonic()):
                    self._cond.wait(None if not self._queue else max(0.0, self._queue[0][0] - time.monotonic()))
                if self._stop:
                    return
                due = []
                now = time.monotonic()
                while self._queue and self._queue[0][0] <= now:
                    due.append(self._queue.popleft()[1])
                self.sent += len(due)
            for raw in due:
                self._sink(raw)
