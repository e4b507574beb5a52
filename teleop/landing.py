"""How every flight of the app ends: a controlled descent to the floor, and only then the stop.

A stop setpoint cuts the motors; sent in the air it drops the drone (from 0.5 m that is a floor
impact near 3 m/s). So every way the app's loop ends (an error in the loop, Ctrl-C, SIGTERM, a
link that stays lost, an unplugged gamepad, a low battery, the last episode done) goes through
`land()`, and the between-episode landings of the loop (the B button, goal, timeout) follow the
same descent (`Descent`) step by step.

The descent is flown as hover setpoints (zero velocity in the body frame, the height falling), so
the firmware's velocity loop brakes the drone and holds it over one spot on the way down: a landing
after the goal at cruise speed must not coast into a wall. The height setpoint sinks at RATE_M_S
down to FLARE_Z_M, then at FLARE_RATE_M_S on into the floor (FLOOR_TARGET_Z_M: the height hold
approaches its setpoint exponentially, so the setpoint must pass the floor for the drone to arrive,
at about the flare rate, well under TOUCHDOWN_MAX_M_S); the motors stop once the estimate has sat
on the floor for SETTLE_S. The setpoint is a function of the time since the landing began only
(a missing sample changes nothing), so the descent takes the same time on any link; without
telemetry (a lost downlink) the same setpoints are sent blind, and the motors stop BLIND_LAG_S +
SETTLE_S after the setpoint has passed the floor.
"""
from __future__ import annotations

import contextlib
import logging
import math
import signal
import threading
import time
from dataclasses import dataclass

log = logging.getLogger(__name__)

RATE_M_S = 0.4               # setpoint sink rate above the flare
FLARE_Z_M = 0.3              # below this setpoint height the sink slows down
FLARE_RATE_M_S = 0.15        # setpoint sink rate in the flare (m/s)
# The setpoint goes on sinking below the floor: the height hold approaches its setpoint
# exponentially, so a setpoint of 0 leaves the drone hovering a centimetre up, and cutting the
# motors there is a drop (from 1 cm, 0.45 m/s). Aiming below the floor makes it arrive at the
# flare rate and rest on the floor while the thrust winds down.
FLOOR_TARGET_Z_M = -0.1
LANDED_Z_M = 0.03            # estimated height below which the drone counts as on the floor
LANDED_VZ_M_S = 0.1          # ... and estimated |vz| below this
SETTLE_S = 0.3               # on the floor this long before the motors stop
BLIND_LAG_S = 0.6            # blind: the height hold's lag behind the setpoint, added before settling
TOUCHDOWN_MAX_M_S = 0.3      # what the tests hold every landing to (simulator truth)


def descent_z(z0_m: float, t_s: float) -> float:
    """The height setpoint (m) t_s seconds into a landing that began with setpoint z0_m."""
    z0 = max(0.0, z0_m) if math.isfinite(z0_m) else 0.0
    t_fast = max(0.0, z0 - FLARE_Z_M) / RATE_M_S
    if t_s <= t_fast:
        return z0 - RATE_M_S * t_s
    return max(FLOOR_TARGET_Z_M, min(z0, FLARE_Z_M) - FLARE_RATE_M_S * (t_s - t_fast))


# The longest a landing may take before the motors are stopped regardless (from 2 m, above the
# app's 1.5 m ceiling, with margin): bounds every ending of the app.
MAX_LANDING_S = 2.0 / RATE_M_S + FLARE_Z_M / FLARE_RATE_M_S + BLIND_LAG_S + SETTLE_S + 2.0


@dataclass
class Descent:
    """One landing, stepped once per control period: `step(z_est, vz_est, dt)` -> (z setpoint m, done).

    The setpoint is `descent_z(z0_m, t)` of the time t since the landing began, whatever the
    telemetry does: over a radio one step in ten or more has no new sample, and a profile that
    restarted from the estimate after each of them crawled down at a few cm/s and ran out of
    time in the air. Fresh estimates only end the landing early: once the profile is on the floor
    and the samples have read the drone on the floor (below LANDED_Z_M, |vz| below LANDED_VZ_M_S)
    for SETTLE_S, no sample in between reading it airborne. Without such samples the motors stop
    on the clock, BLIND_LAG_S + SETTLE_S after both the profile reached the floor and the last
    sample read the drone airborne (a drone that held its height through a link lost both ways is
    seen catching up, and is waited for); MAX_LANDING_S bounds it all.
    """

    z0_m: float
    t_s: float = 0.0                    # since the landing began
    down_since_s: float | None = None   # t of the first of the latest run of samples on the floor
    airborne_s: float = -math.inf       # t of the latest sample that read the drone in the air

    def __post_init__(self):
        self.z0_m = max(0.0, self.z0_m) if math.isfinite(self.z0_m) else 0.0
        self.floor_at_s = max(0.0, self.z0_m - FLARE_Z_M) / RATE_M_S + min(self.z0_m, FLARE_Z_M) / FLARE_RATE_M_S

    def step(self, z_est_m: float | None, vz_est_m_s: float | None, dt_s: float) -> tuple[float, bool]:
        self.t_s += dt_s
        if z_est_m is not None and vz_est_m_s is not None and math.isfinite(z_est_m) \
                and math.isfinite(vz_est_m_s):
            if z_est_m < LANDED_Z_M and abs(vz_est_m_s) < LANDED_VZ_M_S:
                if self.down_since_s is None:
                    self.down_since_s = self.t_s
            else:
                self.down_since_s, self.airborne_s = None, self.t_s
        settled = self.down_since_s is not None \
            and self.t_s - max(self.down_since_s, self.floor_at_s) >= SETTLE_S
        on_clock = self.t_s - max(self.floor_at_s, self.airborne_s) >= BLIND_LAG_S + SETTLE_S
        return descent_z(self.z0_m, self.t_s), settled or on_clock or self.t_s >= MAX_LANDING_S


def land(commander, read_estimate, descent: Descent, *, period_s: float, wait) -> float:
    """Fly `descent` (a new one, or the one the loop was flying) to its end, then stop the motors;
    returns the landing's duration (s).

    commander: cflib's Commander. read_estimate() -> (z m, vz m/s) of a sample newer than the last
    step's, or None when none came. wait(): block until the next period (real time) or the next
    telemetry sample (lockstep), at most one link timeout. Never raises from a failing read: a
    landing must finish.
    """
    done = False
    while not done:
        try:
            est = read_estimate()
        except Exception:  # noqa: BLE001 - telemetry trouble: the profile goes on, on the clock
            log.exception("telemetry unreadable while landing: descending on the clock")
            est = None
        z_est, vz_est = est if est is not None else (None, None)
        z_sp, done = descent.step(z_est, vz_est, period_s)
        if not done:
            commander.send_hover_setpoint(0.0, 0.0, 0.0, z_sp)
            wait()
    commander.send_stop_setpoint()
    commander.send_notify_setpoint_stop()
    return descent.t_s


def sleep_until_next(period_s: float):
    """A wait() for `land` in real time: absolute deadlines of period_s."""
    deadline = [time.perf_counter()]

    def wait():
        deadline[0] += period_s
        delay = deadline[0] - time.perf_counter()
        if delay > 0:
            time.sleep(delay)
        else:
            deadline[0] = time.perf_counter()
    return wait


END_SIGNALS = (signal.SIGINT, signal.SIGTERM)


@contextlib.contextmanager
def end_requests(request_end):
    """While inside, SIGINT (Ctrl-C) and SIGTERM call request_end(signal name) instead of
    interrupting the loop wherever it is, so the app lands before it exits. Only the main thread
    can take signals; elsewhere this does nothing (Ctrl-C then arrives as KeyboardInterrupt,
    which the app's loop also turns into a landing)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = {s: signal.getsignal(s) for s in END_SIGNALS}

    def handler(signum, frame):
        request_end(signal.Signals(signum).name)

    for s in END_SIGNALS:
        signal.signal(s, handler)
    try:
        yield
    finally:
        for s, h in previous.items():
            signal.signal(s, h)
