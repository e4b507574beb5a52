"""The teleop app's 100 Hz loop: pilot in, guided command out over cflib, every step recorded.

One step:
1. read the newest telemetry (state block, ToF/attitude block, the simulator's truth if present);
2. read the pilot (gamepad, keyboard or scripted) and act on its buttons, emergency stop first;
3. in flight: Algorithm 1's step (`collect.safegil.guided_action`, the same code as the studies)
   turns the pilot's roll/pitch into the disturbed command; the last-resort filter
   (`collect.filter.LeastRestrictiveFilter`) drops the disturbance (and, if enabled, takes over
   with the safe control) when V <= margin. With the drone's own guidance (`onboard`,
   teleop/onboard_guidance.py) the drone adds d* itself: the pilot's command is sent and the d*,
   dbar and V the drone logged are recorded;
4. clamp to the roll/pitch limits and send `send_zdistance_setpoint(roll, wire_pitch(pitch), yaw, z)`
   (that packet takes pitch with the opposite sign of `send_setpoint`: course/frames.py);
5. record the step, update the rerun view and the HUD, then wait: on absolute 10 ms deadlines in
   real time, or, against a lockstep simulator, for the telemetry the setpoint produced.

Anything in doubt ends in a landing (teleop/landing.py: one descent to the floor, then the stop):
telemetry older than 100 ms is a lost link (the episode ends, the app lands, blind if it must, and
ends the session when the link stays lost for link_give_up_s); an unplugged gamepad turns guidance
off, lands and ends the session; a low battery, Ctrl-C, SIGTERM and any error inside the loop land and end it: the
drone is landed first, then the dataset is closed, then the error is reported. Only the emergency
stop (RB) cuts the motors in the air, because the pilot asked for exactly that. NaN never reaches
the drone: every command is checked before it is sent.
"""
from __future__ import annotations

import gc
import logging
import math
import sys
import time
from dataclasses import dataclass, field

import numpy as np

from crazy_safegil import validate
from crazy_safegil.collect.filter import LeastRestrictiveFilter
from crazy_safegil.collect.noise import ZeroSource
from crazy_safegil.collect.safegil import SafeGILSource, check_dmax, guided_action_one
from crazy_safegil.course import frames, geometry
from crazy_safegil.course.scene import Scene
from crazy_safegil.dataset import gaps, observation
from crazy_safegil.dataset.store import DatasetWriter
from crazy_safegil.errors import Terminated, UserError
from crazy_safegil.teleop import landing
from crazy_safegil.teleop.draws import UniformAhead
from crazy_safegil.teleop.flight import LinkError
from crazy_safegil.teleop.offthread import IdleWindow
from crazy_safegil.teleop.recorder import Recorder
from crazy_safegil.teleop.telemetry import Telemetry

log = logging.getLogger(__name__)

PERIOD_S = 0.01
TAKEOFF_S = 1.5
MAX_FAILED_TAKEOFFS = 3
RESET_SAMPLES = 5            # telemetry samples to wait after a simulator reset (the reboot shows in the log)
RESET_TIMEOUT_S = 1.0
PARAM_FETCH_TIMEOUT_S = 10.0
GIL_SWITCH_S = 0.0005
Z_MIN_M, Z_MAX_M = 0.2, 1.5


def _clip(v: float, lim: float) -> float:
    """np.clip(v, -lim, lim) of one float, NaN kept (the 100 Hz loop: numpy's per-call cost on a
    [2] array is many times this)."""
    return min(max(v, -lim), lim)


class State:
    IDLE, TAKEOFF, FLYING, LANDING = "idle", "takeoff", "flying", "landing"


# The documented roll/pitch cap (docs/teleop.md): no command the app sends leans further, whatever
# the sticks, the guidance or the safety filter ask for. --max-angle may lower it, never raise it.
ANGLE_CAP_DEG = 25.0


@dataclass
class FlyConfig:
    """A session's settings, checked on construction (crazy_safegil.validate: one UserError line)."""
    scene: Scene
    dmax: float = 0.3
    episodes: int = 1
    seed: int = 0
    episode_timeout_s: float = 30.0
    max_angle_deg: float = ANGLE_CAP_DEG
    filter_margin_m: float = 0.05       # last-resort filter: below this V, drop the disturbance
    filter_takeover: bool = False       # ... and fly the safe control instead of the pilot
    link_timeout_s: float = 0.1
    link_give_up_s: float = 5.0         # a link lost this long ends the session (after the landing)
    # In lockstep the drone's time stands still until the app's next setpoint, so a slow answer is
    # the machine's load, not a lost link: wait this long (wall clock) before calling it lost.
    lockstep_link_timeout_s: float = 2.0
    low_battery_v: float = 3.1
    low_battery_s: float = 1.0

    def __post_init__(self):
        check_dmax(self.dmax)
        self.episodes = validate.integer(self.episodes, "--episodes", 1, 100_000)
        self.seed = validate.integer(self.seed, "--seed", 0, 2**32 - 1)
        self.episode_timeout_s = validate.number(self.episode_timeout_s, "--timeout", 0.0, 3600.0, lo_open=True,
                                                 unit="s")
        self.max_angle_deg = validate.number(self.max_angle_deg, "--max-angle", 0.0, ANGLE_CAP_DEG, lo_open=True,
                                             unit="deg (the app's roll/pitch cap)")
        self.filter_margin_m = validate.number(self.filter_margin_m, "--filter-margin", -10.0, 10.0, unit="m")
        self.link_timeout_s = validate.number(self.link_timeout_s, "link_timeout_s", 0.01, 2.0, unit="s")
        self.link_give_up_s = validate.number(self.link_give_up_s, "link_give_up_s", self.link_timeout_s, 60.0,
                                              unit="s")
        self.low_battery_v = validate.number(self.low_battery_v, "low_battery_v", 0.0, 5.0, unit="V")
        self.low_battery_s = validate.number(self.low_battery_s, "low_battery_s", 0.0, 60.0, unit="s")


# Steps of loop timing kept (the most recent): 21.8 min at 100 Hz, 1 MB per measurement.
LOOP_STATS_STEPS = 1 << 17


class RecentSteps:
    """The latest LOOP_STATS_STEPS values of a per-step measurement in one fixed array: a list of
    every step's float grew by 32 bytes a step (0.1 MB an episode with the period and the CPU time),
    without end over a long session. Indexes and slices (and numpy, through __array__) see the kept
    values, oldest first; `count` is every value ever appended."""

    def __init__(self, capacity: int = LOOP_STATS_STEPS):
        self._a = np.empty(capacity, dtype=np.float64)
        self.count = 0

    def append(self, value: float) -> None:
        self._a[self.count % len(self._a)] = value
        self.count += 1

    def __len__(self) -> int:
        return min(self.count, len(self._a))

    def values(self) -> np.ndarray:
        n, cap = len(self), len(self._a)
        if self.count <= cap:
            return self._a[:n].copy()
        i = self.count % cap
        return np.concatenate([self._a[i:], self._a[:i]])

    def __getitem__(self, index):
        if isinstance(index, int):             # the loop's own read of the last value: no copy
            n = len(self)
            if not -n <= index < n:
                raise IndexError("step index out of range")
            return float(self._a[(self.count - n + index % n) % len(self._a)])
        return self.values()[index]

    def __array__(self, dtype=None, copy=None):
        return self.values() if dtype is None else self.values().astype(dtype)


@dataclass
class LoopStats:
    periods_s: RecentSteps = field(default_factory=RecentSteps)
    cpu_s: RecentSteps = field(default_factory=RecentSteps)
    overruns: int = 0


@dataclass
class EpisodeSummary:
    index: int
    outcome: str
    frames: int
    min_clearance_m: float
    mean_value_m: float


@dataclass
class FlightStatus:
    """What the pilot's status line shows of the latest step (teleop/status_line.py)."""
    state: str                      # idle, takeoff, flying, landing, crashed
    episode: int                    # the episode flown or next to fly, 1-based
    episodes: int                   # of the session's --episodes
    vbat_v: float                   # battery (NaN: not logged yet)
    link_quality: float | None      # cflib's radio link quality (%), None over a link that has none (sim://, udp://)
    link_lost: bool
    telemetry_missed: int           # steps of the open episode that saw no fresh state sample
    height_m: float                 # the state estimate's z
    guided: bool
    value_m: float                  # V at the last flying step (NaN: none yet)
    d_deg: float                    # |d| of the last flying step's disturbance (deg)
    filtered: bool                  # the last-resort filter engaged at the last flying step


class FlightObserver:
    """What the app tells whoever shows the flight (the `fly` command's status line), as it happens.
    Called on the loop's thread: an observer returns at once. This one ignores everything (the
    demo's collection flies quiet)."""

    def ready(self, app: "TeleopApp") -> None:
        """The link is up and telemetry flows: the pilot's sticks and buttons count from now (a
        button pressed while cflib was still connecting went nowhere)."""

    def state_changed(self, app: "TeleopApp", state: str, why: str | None) -> None:
        """take-off, flying, landing (why: goal, timeout, land, SIGINT, ...), idle."""

    def episode_started(self, app: "TeleopApp", index: int, seed: int) -> None:
        """Episode `index` (the dataset's) begins recording."""

    def crashed(self, app: "TeleopApp", index: int | None, xyz_m: tuple[float, float, float]) -> None:
        """The drone crashed at xyz_m (index: the episode it ended, None before one began)."""

    def episode_ended(self, app: "TeleopApp", summary: EpisodeSummary) -> None:
        """An episode was kept (one with no frame is not: the app logs a warning instead)."""

    def step(self, app: "TeleopApp") -> None:
        """Once per loop step (100 Hz): `app.status()` gives what to show."""


class TeleopApp:
    def __init__(self, cf, cfg: FlyConfig, pilot, writer: DatasetWriter | None, model=None, view=None, hud=None,
                 lockstep: bool = False, onboard=None, observer: FlightObserver | None = None):
        self.cf, self.cfg, self.pilot = cf, cfg, pilot
        self.observer = observer if observer is not None else FlightObserver()
        # The dataset writer and the view's sends run on threads of their own (teleop/recorder.py,
        # rerun_view.py): the loop only queues calls, and the threads work while it sleeps.
        self.window = IdleWindow()
        self.writer = Recorder(writer, self.window.pause) if writer is not None else None
        self.model, self.view, self.hud = model, view, hud
        if view is not None:
            view.pause = self.window.pause
        self.lockstep = lockstep
        self.onboard = onboard
        self.tel = Telemetry(cf, period_ms=10, guidance_vars=onboard.LOG_VARS if onboard else ())
        self.rng = np.random.default_rng(cfg.seed)
        # Algorithm 1's dbar draws, taken ahead in blocks (teleop/draws.py): nothing else may draw
        # from self.rng, or the order of the draws would change.
        self._draws = UniformAhead(self.rng)
        self._guided = SafeGILSource(model, cfg.dmax) if model is not None else onboard
        self.guidance_on = self._guided is not None
        if onboard is not None:
            onboard.telemetry = self.tel
        self._unguided = ZeroSource()
        # Below filter_margin_m: drop the disturbance (and, with filter_takeover, fly the safe control at dbar_max).
        self._filter = LeastRestrictiveFilter(model, model.levels[-1], cfg.filter_margin_m, cfg.filter_takeover) \
            if model is not None else None
        self.state = State.IDLE
        self.z_target = cfg.scene.flight_height_m
        self.stats = LoopStats()
        self.episodes: list[EpisodeSummary] = []
        self._t_state = 0.0
        self._ep = None              # the open episode: dict of counters
        self._last_ts = None
        self._low_batt_s = 0.0           # how long the battery has read low (s of loop periods)
        self.ending: str | None = None   # why the session ends early: quit, low_battery,
        #   link_lost, takeoff_failed, no_frames, error, SIGINT, SIGTERM (None: it ran its episodes)
        self._pending_open = False
        self._descent: landing.Descent | None = None
        self._z_sp = 0.0                 # the last height setpoint sent (m)
        self._reset_wait = None      # (answer, its callback, deadline) after a simulator reset
        self.link_lost = False
        self._lost_s = 0.0               # how long the link has been lost (s of loop periods)
        self._failed_takeoffs = 0        # take-offs in a row that crashed before flying
        # Episodes begun, kept or not: each takes the next seed, so one dropped for having no frame
        # does not hand its seed on (nor does a lockstep simulator fly that empty episode again).
        self._begun = 0
        self._empty_in_a_row = 0
        # What the status line shows of the latest step (status()): the telemetry read, and V, |d|
        # and the filter of the last flying step.
        self._obs: dict = {}
        self._shown = (math.nan, math.nan, False)
        self._unplugged_airborne = False     # the pad was unplugged with the drone off the floor

    # ------------------------------------------------------------------ the loop
    def run(self) -> list[EpisodeSummary]:
        """Fly until the episodes are done or something ends the session; always ends landed.

        Raises, after the landing and the closing of the dataset: the loop's own error, Terminated
        for SIGINT/SIGTERM, LinkError for a link that stayed lost."""
        from crazy_safegil.teleop.pilots import init_pygame

        init_pygame()
        self._await_parameter_fetch()
        self.tel.start()
        self.cf.commander.send_setpoint(0, 0, 0, 0)          # release the firmware's thrust lock
        if not self.tel.wait_newer(None, 2.0):
            self.tel.stop()
            raise LinkError("no telemetry from the Crazyflie within 2 s")
        self._tell("ready")
        failure: BaseException | None = None
        # The recorder thread commits episodes in Python (teleop/recorder.py): hand the GIL back to
        # the loop within 0.5 ms of its asking, not CPython's 5 ms.
        switch = sys.getswitchinterval()
        sys.setswitchinterval(min(switch, GIL_SWITCH_S))
        # Everything imported and built so far (torch, onnxruntime, cflib: ~180k objects) out of the
        # collector's sight: a full collection over them takes 100-150 ms, a stalled loop.
        gc.freeze()
        try:
            with landing.end_requests(self.request_end):
                try:
                    self._loop()
                except BaseException as exc:  # noqa: BLE001 - whatever broke the loop, land first
                    failure = exc
                    self.ending = "SIGINT" if isinstance(exc, KeyboardInterrupt) else "error"
                    log.error("the flight loop stopped (%s): landing", exc if str(exc) else type(exc).__name__)
                failure = self._finish(failure)
        finally:
            self.window.release()
            gc.unfreeze()
            sys.setswitchinterval(switch)
        if failure is not None:
            raise failure
        if self.ending == "gamepad_unplugged":
            log.warning("the gamepad was unplugged: %s, session ended with %d episode(s) kept; plug it in and "
                        "fly again", "landed" if self._unplugged_airborne else "on the ground",
                        len(self.episodes))
        if self.ending in ("SIGINT", "SIGTERM"):
            raise Terminated(self.ending, f"stopped by {self.ending}: landed, {len(self.episodes)} episode(s) kept")
        if self.ending == "takeoff_failed":
            raise UserError(f"{MAX_FAILED_TAKEOFFS} take-offs in a row crashed before flying: is the drone "
                            f"clear of obstacles at the scene's start? {len(self.episodes)} episode(s) kept")
        if self.ending == "link_lost":
            raise LinkError(f"the link stayed lost for {self.cfg.link_give_up_s:.0f} s: a blind landing was sent, "
                            f"unconfirmed (a drone that hears nothing stops its motors by its own watchdog after "
                            f"2 s); {len(self.episodes)} episode(s) kept")
        return self.episodes

    def _await_parameter_fetch(self) -> None:
        """A simulator the app will reset: wait for cflib's first reading of every parameter. That
        fetch is queued ahead of any write, and its answer for sim.reset would look like the answer
        to the app's reset (see _drone_reset). A real drone has no sim.reset: no wait."""
        if not self.pilot.autonomous or not self._has_sim_reset():
            return
        deadline = time.monotonic() + PARAM_FETCH_TIMEOUT_S
        while not self.cf.param.is_updated:
            if time.monotonic() > deadline:
                raise LinkError(f"cflib did not finish reading the simulator's parameters within "
                                f"{PARAM_FETCH_TIMEOUT_S:.0f} s: is the link up?")
            time.sleep(0.005)

    def request_end(self, why: str) -> None:
        """End the session at the next step (the loop lands first); the first reason given is kept."""
        if self.ending is None:
            self.ending = why
            log.warning("ending the session (%s): landing", why)

    def _loop(self) -> None:
        import pygame

        deadline = time.perf_counter()
        last_wall = deadline
        if self.lockstep:                 # no real time to keep: the threads work whenever
            self.window.release()
        while self.ending is None:
            # The loop thread's own CPU: cflib's receive threads and the recorder run beside it.
            t_cpu = time.thread_time()
            events = pygame.event.get()
            if any(ev.type == pygame.QUIT for ev in events):
                self._handle_actions({"quit"})
            self._step(events)
            self._tell("step")
            self.stats.cpu_s.append(time.thread_time() - t_cpu)
            # Pace the loop.
            if self.lockstep:
                # While the link is down, pace at the control period instead of a timeout per step.
                timeout = PERIOD_S if self.link_lost else self.cfg.lockstep_link_timeout_s
                if not self.tel.wait_newer(self._last_ts, timeout):
                    self._on_link_lost()
            else:
                deadline += PERIOD_S
                delay = deadline - time.perf_counter()
                if delay > 0:
                    self.window.sleeping_until(deadline)
                    time.sleep(delay)
                    self.window.awake()
                else:
                    self.stats.overruns += 1
                    if delay < -PERIOD_S:
                        deadline = time.perf_counter()
            now = time.perf_counter()
            self.stats.periods_s.append(now - last_wall)
            last_wall = now
            if self._finished():
                break

    def _finish(self, failure: BaseException | None) -> BaseException | None:
        """The one ending: land if airborne, then close the open episode, then stop telemetry.
        Returns the error to report (the loop's, else one from closing the episode)."""
        outcome = {"error": "error", "link_lost": "link_lost", "low_battery": "low_battery"}.get(self.ending, "stopped")
        self.window.release()             # the session is ending: the threads need not wait for the loop
        try:
            self._land_now()
        except BaseException as exc:  # noqa: BLE001 - the landing itself failed: motors off is all that is left
            log.exception("landing failed: stopping the motors")
            failure = failure or exc
            try:
                self.cf.commander.send_stop_setpoint()
            except Exception:  # noqa: BLE001 - the link is gone: the firmware's watchdog stops it
                pass
        try:
            self._close_episode(outcome)
            if self.writer is not None:
                self.writer.drain()          # the recorder thread's queue on disk, its error raised here
        except Exception as exc:  # noqa: BLE001 - reported after the rest is cleaned up
            failure = failure or exc
        if self.onboard is not None:
            try:
                self.onboard.set_enabled(False)
            except Exception:  # noqa: BLE001 - a dead link: the drone's guidance stops with its setpoints
                pass
        self.tel.stop()
        return failure

    def _land_now(self) -> None:
        """Descend from wherever the drone is (estimate, or the last setpoint when blind), then stop."""
        if self.state != State.IDLE and not self._crashed(self.tel.snapshot()):
            if self.state != State.LANDING:
                self._tell("state_changed", State.LANDING, self.ending)
            if self.lockstep:
                def wait():
                    timeout = PERIOD_S if self.link_lost else self.cfg.lockstep_link_timeout_s
                    if not self.tel.wait_newer(self._last_ts, timeout):
                        self.link_lost = True
            else:
                wait = landing.sleep_until_next(PERIOD_S)
            # A landing the loop was flying goes on where it is: the same descent, not a new one.
            descent = self._descent if self.state == State.LANDING and self._descent is not None \
                else landing.Descent(self._z_sp)
            landing.land(self.cf.commander, self._fresh_estimate, descent, period_s=PERIOD_S, wait=wait)
        self._set_state(State.IDLE)
        self.cf.commander.send_stop_setpoint()
        self.cf.commander.send_notify_setpoint_stop()

    def _fresh_estimate(self) -> tuple[float, float] | None:
        """(z m, vz m/s) of a sample newer than the last step's, else None: the loop's own test
        (`_step`), so a landing the loop began ends the same way here."""
        obs = self.tel.snapshot()
        ts = obs.get("timestamp_ms")
        fresh = ts is not None and ts != self._last_ts
        self._last_ts = ts
        if not fresh:
            return None
        self.link_lost = False
        return obs.get("stateEstimate.z", math.nan), obs.get("stateEstimate.vz", math.nan)

    @staticmethod
    def _crashed(obs) -> bool:
        return bool(obs.get("sim.crashed", 0)) or bool(int(obs.get("supervisor.info", 0)) & (1 << 7))

    def _finished(self) -> bool:
        return self.state == State.IDLE and len(self.episodes) >= self.cfg.episodes

    # ------------------------------------------------------------------ one step
    def _step(self, events) -> None:
        obs = self.tel.snapshot()
        self._obs = obs
        ts = obs.get("timestamp_ms")
        # A rebooting simulator is silent for a moment: its reset has a timeout of its own.
        if not self.lockstep and self._reset_wait is None and self._telemetry_age_s() > self.cfg.link_timeout_s:
            self._on_link_lost()
        elif ts is not None and self.link_lost and ts != self._last_ts:
            self.link_lost, self._lost_s = False, 0.0
        new_sample = ts != self._last_ts
        if self.link_lost:
            self._lost_s += PERIOD_S
            if self._lost_s >= self.cfg.link_give_up_s:
                self.request_end("link_lost")
        self._last_ts = ts
        frame = self.pilot.poll(events, obs)
        self._handle_actions(frame.actions)
        if self.pilot.autonomous:
            self._autopilot_episodes(obs)
        self._watch_battery(obs)
        roll_cmd, pitch_cmd, yaw_cmd = frame.sticks.roll_deg, frame.sticks.pitch_deg, frame.sticks.yaw_rate_deg_s
        dt = PERIOD_S
        self._t_state += dt
        crashed = self._crashed(obs)
        if self.onboard is not None:           # the drone adds d* only while flying guided
            self.onboard.set_enabled(self.state == State.FLYING and self.guidance_on and not crashed)

        if self.state == State.IDLE:
            self.cf.commander.send_stop_setpoint()
            return
        if crashed:
            self._tell("crashed", self._ep["index"] if self._ep is not None else None,
                                  (obs.get("sim.x", obs.get("stateEstimate.x", math.nan)),
                                   obs.get("sim.y", obs.get("stateEstimate.y", math.nan)),
                                   obs.get("stateEstimate.z", math.nan)))
            if self.state == State.TAKEOFF:
                # A drone that crashes on every take-off (a start inside an obstacle) must not be
                # reset and launched again for ever.
                self._failed_takeoffs += 1
                if self._failed_takeoffs >= MAX_FAILED_TAKEOFFS:
                    self.request_end("takeoff_failed")
            self._close_episode("crashed")
            self._set_state(State.IDLE)
            self.cf.commander.send_stop_setpoint()
            return
        if self.state == State.TAKEOFF:
            z = self.z_target * min(1.0, self._t_state / (0.7 * TAKEOFF_S))
            self._send(0.0, 0.0, 0.0, z)
            if self._t_state >= TAKEOFF_S:
                self._failed_takeoffs = 0
                self._set_state(State.FLYING)
            return
        if self.state == State.LANDING:
            # The descent of every landing (teleop/landing.py): the motors stop only once the drone
            # is down, since a stop in the air is a drop.
            fresh = new_sample and not self.link_lost
            z, done = self._descent.step(obs.get("stateEstimate.z") if fresh else None,
                                         obs.get("stateEstimate.vz") if fresh else None, dt)
            if done:
                self.cf.commander.send_stop_setpoint()
                self._set_state(State.IDLE)
            else:
                self._z_sp = z
                self.cf.commander.send_hover_setpoint(0.0, 0.0, 0.0, z)
            return

        # FLYING
        self.z_target = min(Z_MAX_M, max(Z_MIN_M, self.z_target + frame.sticks.climb_m_s * dt))
        lim = self.cfg.max_angle_deg
        p_roll, p_pitch = _clip(roll_cmd, lim), _clip(pitch_cmd, lim)
        # Python floats, not [2] and [4] arrays: numpy's per-call cost was most of this step's CPU
        # (guided_action_one gives guided_action's numbers for one state).
        pilot = (p_roll, p_pitch)
        # Algorithm 1 stores (x, pi*(x)): the expert's own command, never pilot + disturbance.
        label = pilot if frame.label_deg is None else tuple(_clip(float(v), lim) for v in frame.label_deg)
        x4 = (obs["stateEstimate.x"], obs["stateEstimate.y"], obs["stateEstimate.vx"], obs["stateEstimate.vy"])
        source = self._guided if (self.guidance_on and self._guided is not None) else self._unguided
        applied, rec = guided_action_one(x4, pilot, source, self._draws, value_model=self.model, value_dbar=0.0)
        value = float(rec.value)
        filtered = False
        # The last resort decides on the V just recorded: V(x; dbar) when guided, V(x; 0) when not
        # (asked on arrays only where it engages: not engaged, it leaves the action as it is).
        if self._filter is not None and self._filter.engages_one(value):
            safe, engaged = self._filter(np.array([x4], np.float64), np.array([pilot], np.float64),
                                         value=np.array([value]))
            if engaged[0]:
                filtered = True
                applied = safe[0].tolist()
                rec.d = [0.0] * len(rec.d)
        self._shown = (value, math.hypot(float(rec.d[0]), float(rec.d[1])), filtered)
        a_roll, a_pitch = (_clip(float(v), lim) for v in applied)
        if not (math.isfinite(a_roll) and math.isfinite(a_pitch)):
            # Something downstream of the pilot gave NaN: fly the pilot (already clipped), not level.
            a_roll, a_pitch = (p_roll, p_pitch) if math.isfinite(p_roll) and math.isfinite(p_pitch) else (0.0, 0.0)
        applied = (a_roll, a_pitch)
        # With on-board guidance the drone adds d* itself: it gets the pilot's command.
        if self.onboard is not None:
            self._send(p_roll, p_pitch, yaw_cmd, self.z_target)
        else:
            self._send(a_roll, a_pitch, yaw_cmd, self.z_target)
        if self._ep is not None and new_sample:
            self._ep["gap_steps"] = 0
            self._record(obs, label, rec, value, applied, filtered, crashed)
            if self.view is not None:
                self._log_view(obs, pilot, rec, value)
        elif self._ep is not None:          # a command flown on a stale state: no frame (dataset/gaps.py)
            ep = self._ep
            ep["telemetry_missed"] += 1
            ep["gap_steps"] += 1
            ep["longest_gap_steps"] = max(ep["longest_gap_steps"], ep["gap_steps"])
        if self.hud is not None:
            self.hud.draw(self, obs, pilot, rec, value)

    def _send(self, roll_deg: float, pitch_deg: float, yaw_deg_s: float, z_m: float) -> None:
        vals = (roll_deg, pitch_deg, yaw_deg_s, z_m)
        if not all(math.isfinite(v) for v in vals):
            log.error("refusing a non-finite command %s: landing", vals)
            roll_deg, pitch_deg, yaw_deg_s = 0.0, 0.0, 0.0
            z_m = z_m if math.isfinite(z_m) else 0.0
        self._z_sp = z_m
        self.cf.commander.send_zdistance_setpoint(roll_deg, frames.wire_pitch(pitch_deg), yaw_deg_s, z_m)

    # ------------------------------------------------------------------ buttons and safety
    def _handle_actions(self, actions: set[str]) -> None:
        if "estop" in actions:
            self.cf.commander.send_stop_setpoint()
            self._close_episode("stopped")
            self._set_state(State.IDLE)
            log.warning("emergency stop")
            return
        if "gamepad_removed" in actions:
            # Nobody is flying it any more: guidance off, land and end the session; run() says so
            # once the drone is down (one line, not one here and one there).
            self.guidance_on = False
            self._unplugged_airborne = self.state != State.IDLE
            self._close_episode("pilot_lost")
            self._begin_landing("pilot_lost")
            if self.ending is None:
                self.ending = "gamepad_unplugged"
        if "quit" in actions:
            self._close_episode("stopped")
            self.request_end("quit")
        if self.ending is not None:
            return
        if "takeoff" in actions and self.state == State.IDLE and not self.link_lost:
            self.z_target = self.cfg.scene.flight_height_m
            self._set_state(State.TAKEOFF)
        if "land" in actions and self.state in (State.TAKEOFF, State.FLYING):
            self._close_episode("stopped")
            self._begin_landing("land")
        if "guidance" in actions and self._guided is not None:
            self.guidance_on = not self.guidance_on
            log.info("guidance %s", "on" if self.guidance_on else "off")
        if "episode" in actions:
            if self._ep is None:
                self._open_episode()
            else:
                self._close_episode("stopped")

    def _begin_landing(self, why: str) -> None:
        if self.state in (State.TAKEOFF, State.FLYING):
            self._descent = landing.Descent(self._z_sp)
            self._set_state(State.LANDING, why)

    def _on_link_lost(self) -> None:
        if not self.link_lost:
            log.warning("link lost: no telemetry for %.0f ms", 1000 * self.cfg.link_timeout_s)
        self.link_lost = True
        if self._ep is not None:
            self._ep["link_lost_frames"] += 1
            self._close_episode("link_lost")
        self._begin_landing("link_lost")

    def _telemetry_age_s(self) -> float:
        s = self.tel.latest.get("state")
        return math.inf if s is None else time.perf_counter() - s.received_s

    def _watch_battery(self, obs) -> None:
        # Counted in loop periods, not the wall clock: against a lockstep simulator the drone's time
        # is the loop's, whatever the machine's speed.
        vbat = obs.get("pm.vbat")
        if vbat is None or not math.isfinite(vbat) or self.state != State.FLYING or vbat >= self.cfg.low_battery_v:
            self._low_batt_s = 0.0
            return
        self._low_batt_s += PERIOD_S
        if self._low_batt_s >= self.cfg.low_battery_s:
            log.warning("low battery (%.2f V): landing", vbat)
            self._close_episode("low_battery")
            self.request_end("low_battery")

    def _set_state(self, state: str, why: str | None = None) -> None:
        if state != self.state:
            self._tell("state_changed", state, why)
        self.state = state
        self._t_state = 0.0

    def _tell(self, event: str, *args) -> None:
        """The observer's `event`; a display that fails is dropped (logged once), the flight goes on."""
        try:
            getattr(self.observer, event)(self, *args)
        except Exception as exc:  # noqa: BLE001 - showing the flight must never end it (nor a landing)
            self.observer = FlightObserver()
            log.warning("the flight display failed (%s: %s): flying on without it", type(exc).__name__, exc)

    def status(self) -> FlightStatus:
        """The latest step as the status line shows it (asked by the observer, not every step)."""
        obs, (value, d_deg, filtered) = self._obs, self._shown
        state = "crashed" if self.state == State.IDLE and self._crashed(obs) else self.state
        kept = len(self.episodes)
        return FlightStatus(
            state=state, episode=min(kept + 1, self.cfg.episodes) if self._ep is None else kept + 1,
            episodes=self.cfg.episodes, vbat_v=float(obs.get("pm.vbat", math.nan)),
            link_quality=self.tel.link_quality, link_lost=self.link_lost,
            telemetry_missed=self._ep["telemetry_missed"] if self._ep is not None else 0,
            height_m=float(obs.get("stateEstimate.z", math.nan)),
            guided=self.guidance_on and self._guided is not None, value_m=value, d_deg=d_deg, filtered=filtered)

    # ------------------------------------------------------------------ the scripted pilot's episodes
    def _autopilot_episodes(self, obs) -> None:
        if self.state == State.IDLE and self._ep is None and len(self.episodes) < self.cfg.episodes \
                and not self.link_lost:
            if not self._drone_reset(obs):
                return                       # the loop keeps sending stop setpoints meanwhile
            seed = self.cfg.seed + self._begun
            self.pilot.new_episode(seed)
            self.z_target = self.cfg.scene.flight_height_m
            self._set_state(State.TAKEOFF)
            self._pending_open = True
        if self.state == State.FLYING and self._pending_open:
            self._pending_open = False
            self._open_episode()
        if self.state == State.FLYING and self._ep is not None:
            # The goal is the pilot's stop in the box (course.geometry: held, not flown through).
            stopped = geometry.stopped_in_goal(
                obs.get("sim.x", obs["stateEstimate.x"]), obs.get("sim.y", obs["stateEstimate.y"]),
                obs.get("sim.vx", obs["stateEstimate.vx"]), obs.get("sim.vy", obs["stateEstimate.vy"]), self.cfg.scene)
            self._ep["goal_held_s"] = geometry.goal_held_s(self._ep["goal_held_s"], stopped, PERIOD_S)
            if geometry.reached_goal(self._ep["goal_held_s"]):
                self._close_episode("goal")
                self._begin_landing("goal")
            elif self._ep["frames"] * PERIOD_S >= self.cfg.episode_timeout_s:
                self._close_episode("timeout")
                self._begin_landing("timeout")

    def _has_sim_reset(self) -> bool:
        toc = self.cf.param.toc.toc
        return "sim" in toc and "reset" in toc["sim"]

    def _drone_reset(self, obs) -> bool:
        """Between scripted episodes, put a simulated drone back at the start (a real one is carried);
        True once done. Never blocks: the reset is requested, then RESET_SAMPLES telemetry samples from
        after the reboot are awaited over the next steps, so the reboot shows in the log.

        The reboot's position in the log stream is exact: the drone answers the parameter write
        after rebooting, and cflib delivers that answer on the thread that delivers the log samples,
        in order. So a lockstep drone always runs the same RESET_SAMPLES stop setpoints between the
        reboot and the take-off, however late cflib's parameter thread sends the write: the same
        seed gives the same episode. The wall-clock deadline only covers an answer that never comes."""
        if self._reset_wait is None:
            if not self._has_sim_reset():
                return True
            answered: dict[str, int] = {}

            def on_answer(_name, _value):          # cflib's incoming thread, in order with the log data
                answered.setdefault("samples", self.tel.counts["state"])

            self.cf.param.add_update_callback(group="sim", name="reset", cb=on_answer)
            self.cf.param.set_value("sim.reset", 1)
            timeout = self.cfg.lockstep_link_timeout_s if self.lockstep else RESET_TIMEOUT_S
            self._reset_wait = (answered, on_answer, time.perf_counter() + timeout)
            return False
        answered, on_answer, deadline = self._reset_wait
        since = answered.get("samples")
        if since is None or self.tel.counts["state"] - since < RESET_SAMPLES:
            if time.perf_counter() < deadline:
                return False
            log.warning("the simulator did not confirm sim.reset in time: flying on from where it is")
        self.cf.param.remove_update_callback(group="sim", name="reset", cb=on_answer)
        self._reset_wait = None
        return True

    # ------------------------------------------------------------------ recording
    def _open_episode(self) -> None:
        if self._ep is not None:
            return
        guided = self.guidance_on and self._guided is not None
        index = len(self.episodes)
        seed = self.cfg.seed + self._begun
        self._begun += 1
        if self.writer:
            index = self.writer.begin_episode(self.cfg.scene.name, self.pilot.name, seed,
                                              guided, self.cfg.dmax if guided else 0.0)
        self._ep = {"index": index, "frames": 0, "t0_ms": None, "xy": [], "values": [],
                    "link_lost_frames": 0, "last_wall": time.perf_counter(),
                    "telemetry_missed": 0, "gap_steps": 0, "longest_gap_steps": 0, "goal_held_s": 0.0}
        self._tell("episode_started", index, seed)

    def _close_episode(self, outcome: str) -> None:
        ep = self._ep
        if ep is None:
            return
        self._ep = None
        # The summary's numpy first, then the hand-over: once queued, the recorder's and the view's
        # threads convert the episode in C and hold the GIL, and this step took 15 ms waiting for it.
        vals = [v for v in ep["values"] if math.isfinite(v)]
        summary = EpisodeSummary(ep["index"], outcome, ep["frames"], self._min_clearance(ep["xy"]),
                                 float(np.mean(vals)) if vals else math.nan)
        if self.view is not None:
            self.view.end_episode()
        if not ep["frames"]:
            # Nothing recorded (stopped before the first sample, a crash on the first step): no
            # episode, and it does not count toward --episodes.
            if self.writer is not None:
                self.writer.discard_episode()
            log.warning("an episode ended (%s) before its first frame: not kept", outcome)
            self._empty_in_a_row += 1
            if self.pilot.autonomous and self._empty_in_a_row >= MAX_FAILED_TAKEOFFS:
                self.request_end("no_frames")         # the scripted pilot would begin them without end
            return
        self._empty_in_a_row = 0
        # Counted in loop periods, as the battery's: the steps are what went unrecorded.
        longest_gap_s = ep["longest_gap_steps"] * PERIOD_S
        problem = gaps.gap_problem(ep["telemetry_missed"], ep["frames"], longest_gap_s)
        if problem is not None:
            log.warning("episode %d: %s (`safegil train --skip-gappy` leaves it out)", ep["index"], problem)
        if self.writer is not None:
            self.writer.end_episode(outcome, telemetry_missed=ep["telemetry_missed"],
                                    telemetry_longest_gap_s=longest_gap_s)
        self.episodes.append(summary)
        self._tell("episode_ended", summary)

    def _min_clearance(self, xy: list) -> float:
        """The episode's closest approach, over its recorded positions at once, not per step in the
        loop; a NaN position (no estimate) counts for nothing, as in a running min from inf."""
        clear = geometry.clearance_m(np.array(xy, dtype=np.float64).reshape(-1, 2), self.cfg.scene)
        clear = clear[~np.isnan(clear)]
        return float(clear.min()) if clear.size else math.inf

    def _record(self, obs, label, rec, value, applied, filtered, crashed) -> None:
        ep = self._ep
        ts = obs["timestamp_ms"]
        ep["t0_ms"] = ts if ep["t0_ms"] is None else ep["t0_ms"]
        now = time.perf_counter()
        state, tof = observation.record_from_log(obs)
        ep["xy"].append((obs.get("sim.x", obs["stateEstimate.x"]), obs.get("sim.y", obs["stateEstimate.y"])))
        ep["values"].append(value)
        if self.writer is not None:
            self.writer.add_frame(**{
                "time.firmware": (ts - ep["t0_ms"]) / 1000.0, "observation.state": state,
                "observation.environment_state": tof,
                "action": label, "guidance.d": rec.d, "guidance.dbar": float(rec.dbar), "guidance.value": value,
                "command.applied": applied, "command.z": self.z_target, "loop.dt": now - ep["last_wall"],
                "flag.crashed": crashed, "flag.filter": filtered, "flag.link_lost": self.link_lost})
        ep["last_wall"] = now
        ep["frames"] += 1

    def _log_view(self, obs, pilot, rec, value) -> None:
        ts = obs["timestamp_ms"] / 1000.0
        xyz = (obs.get("sim.x", obs["stateEstimate.x"]), obs.get("sim.y", obs["stateEstimate.y"]),
               obs["stateEstimate.z"])
        jitter = (self.stats.periods_s[-1] - PERIOD_S) * 1000 if self.stats.periods_s else 0.0
        self.view.log_step(self._ep["index"], self._ep["frames"] - 1, ts, xyz, obs["stateEstimate.yaw"],
                           [obs[v] for v in frames.TOF_LOG_VARS],
                           disturbance_deg=(float(rec.d[0]), float(rec.d[1])),
                           series={"stick/roll_deg": float(pilot[0]), "stick/pitch_deg": float(pilot[1]),
                                   "guidance/d_roll_deg": float(rec.d[0]), "guidance/d_pitch_deg": float(rec.d[1]),
                                   "guidance/dbar": float(rec.dbar), "guidance/value_m": value,
                                   "loop/jitter_ms": jitter, "link/telemetry_age_ms": 1000 * self._telemetry_age_s()})
