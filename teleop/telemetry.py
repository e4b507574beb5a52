"""Telemetry of a Crazyflie through cflib log blocks: the latest sample of each, with timed waits.

A 26-byte log block holds six floats, so the state and the depth row need
separate blocks (shared/reference/crazyflie.md):

- `state`: stateEstimate.x y z vx vy vz (float, m and m/s);
- `attitude_tof`: stateEstimate.roll pitch yaw (as FP16, deg), pm.vbat (FP16, V), tofrow.d0..d7
  and supervisor.info (uint16, mm and bits);
- `truth` (simulator only, when its `sim` log group exists): the true x, y, vx, vy
  and the crash flag, for scripted pilots and flight summaries;
- `guidance` (with on-board guidance): the drone's safeguide.dRoll, dPitch, dbar and value.

Beside the blocks, cflib's radio link quality (%, `link_statistics.link_quality_updated`, from
the Crazyradio's acknowledgements) is kept in `link_quality`: None over a link that reports none
(sim://, udp://).

All blocks run at the same period; `wait_newer()` returns once every block has
delivered a sample newer than a given firmware timestamp, which is how a
100 Hz loop stays in step with a lockstep simulator and notices a lost link
on a real one.
"""
from __future__ import annotations

import threading
import time
from dataclasses import dataclass

from cflib.crazyflie import Crazyflie
from cflib.crazyflie.log import LogConfig

from crazy_safegil.course import frames

STATE_VARS = list(frames.STATE_LOG_VARS[:frames.ROLL])        # x, y, z, vx, vy, vz
ATTITUDE_VARS = list(frames.STATE_LOG_VARS[frames.ROLL:])     # roll, pitch, yaw
TOF_VARS = list(frames.TOF_LOG_VARS)
TRUTH_VARS = ["sim.x", "sim.y", "sim.vx", "sim.vy", "sim.crashed"]


@dataclass
class Sample:
    timestamp_ms: int
    values: dict
    received_s: float      # time.perf_counter() at arrival


class Telemetry:
    """Starts the blocks on a connected Crazyflie and keeps the newest sample of each."""

    def __init__(self, cf: Crazyflie, period_ms: int = 10, with_truth: bool | None = None,
                 guidance_vars: tuple[str, ...] = ()):
        self.cf = cf
        self.period_ms = period_ms
        toc = cf.log.toc.toc
        if with_truth is None:
            with_truth = "sim" in toc
        self._cond = threading.Condition()
        self.latest: dict[str, Sample] = {}
        # Every block's newest values in one dict, kept as samples arrive (cflib's thread), so the
        # loop's snapshot is one copy, not a merge of the blocks (the blocks' variables are distinct).
        self._merged: dict = {}
        self.counts: dict[str, int] = {}
        self._configs: list[LogConfig] = []
        self.link_quality: float | None = None
        self._quality = getattr(getattr(cf, "link_statistics", None), "link_quality_updated", None)
        if self._quality is not None:
            self._quality.add_callback(self._on_link_quality)
        self._add("state", [(v, "float") for v in STATE_VARS])
        # 26 bytes: roll, pitch, yaw and vbat as FP16, the 8 zones and supervisor.info as uint16.
        self._add("attitude_tof", [(v, "FP16") for v in ATTITUDE_VARS + ["pm.vbat"]]
                  + [(v, "uint16_t") for v in TOF_VARS + ["supervisor.info"]])
        if with_truth:
            self._add("truth", [(v, "float") for v in TRUTH_VARS[:-1]] + [("sim.crashed", "uint8_t")])
        if guidance_vars:
            self._add("guidance", [(v, "float") for v in guidance_vars])

    def _add(self, name: str, variables) -> None:
        conf = LogConfig(name=name, period_in_ms=self.period_ms)
        for var, fetch in variables:
            conf.add_variable(var, fetch)
        self.cf.log.add_config(conf)
        conf.data_received_cb.add_callback(self._on_data)
        self._configs.append(conf)
        self.counts[name] = 0

    def start(self, timeout_s: float = 5.0) -> "Telemetry":
        for conf in self._configs:
            conf.start()
        deadline = time.monotonic() + timeout_s
        while not all(c.started for c in self._configs):
            if time.monotonic() > deadline:
                raise TimeoutError("log blocks did not start: is the link up?")
            time.sleep(0.002)
        return self

    def _on_link_quality(self, percent) -> None:
        self.link_quality = float(percent)

    def stop(self) -> None:
        if self._quality is not None:
            self._quality.remove_callback(self._on_link_quality)
        for conf in self._configs:
            try:
                conf.stop()
                conf.delete()
            except Exception:  # noqa: BLE001 - the link may already be gone
                pass

    def _on_data(self, ts, data, conf):
        with self._cond:
            self.latest[conf.name] = Sample(ts, dict(data), time.perf_counter())
            self._merged.update(data)
            if conf.name == "state":
                self._merged["timestamp_ms"] = ts
            self.counts[conf.name] += 1
            self._cond.notify_all()

    @property
    def blocks(self) -> list[str]:
        return [c.name for c in self._configs]

    def wait_newer(self, than_ms: int | None, timeout_s: float) -> bool:
        """Block until every log block has a sample newer than `than_ms`; False on timeout."""
        deadline = time.monotonic() + timeout_s
        names = self.blocks
        with self._cond:
            while True:
                if all(n in self.latest and (than_ms is None or self.latest[n].timestamp_ms > than_ms)
                       for n in names):
                    return True
                left = deadline - time.monotonic()
                if left <= 0:
                    return False
                self._cond.wait(left)

    def snapshot(self) -> dict:
        """The newest value of every variable, plus `timestamp_ms` (of the state block)."""
        with self._cond:
            return dict(self._merged)
