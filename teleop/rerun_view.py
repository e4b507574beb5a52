"""The rerun view of a flight: course, drone, path, ToF rays and row, sticks, disturbance, value.

`FlightView` writes an `.rrd` file (with its blueprint: the layout, a Z-up 3D view of the
course) and, with `spawn`, streams to a live viewer as well. Only recorded frames are shown,
on three timelines: `flight_time` (the drone's clock, s since its boot), `episode` and
`frame` (the dataset's episode_index and frame_index). Entity paths:

    world                                         Z up (the Crazyflie world frame: x forward, y left)
    world/arena, world/cylinders, world/start, world/goal     the course (static)
    world/episode_NNNNNN/drone, .../tof, .../disturbance      pose, 8 ToF rays, push arrow per frame
    world/episode_NNNNNN/path                     the episode's whole path, from its first frame
    tof/episode_NNNNNN                            the ToF row, zones d0..d7 as 8 series (m)
    series/<group>/<name>/episode_NNNNNN          sticks, d, dbar, V, loop jitter, telemetry age

Every episode has its own entities, so no series line joins two episodes, and the episode's
frames are buffered and sent as columns when it ends: one chunk per entity and episode,
which is what `rerun rrd stats` counts as optimal (it warns when a recording holds at least
2x and 200 chunks more than its lower bound). A cleared `world/episode_NNNNNN` after its last
frame hides the episode's drone once it is over. The live viewer gets the same columns every
LIVE_EVERY frames instead.

The loop's thread only appends each frame to the episode's lists: building and sending the
columns (20-55 ms for an episode, a stalled loop when it ran there) happens on the view's own
thread (teleop/offthread.py), which gets the finished episode's lists (the live viewer: copies).
An error in a send is raised by the next call.
"""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from crazy_safegil.course.scene import Scene
from crazy_safegil.teleop.offthread import CallQueue, no_pause

TOF_FOV_DEG = 45.0
LIVE_EVERY = 10              # frames per batch to a live viewer (10 Hz at 100 Hz)
DRONE_HALF_SIZE_M = (0.05, 0.05, 0.015)
BLUE, YELLOW, RED, GREY = (40, 120, 230), (250, 200, 0), (230, 40, 40), (120, 120, 120)
SERIES_STYLE = {             # series name -> (legend, colour)
    "stick/roll_deg": ("roll", (31, 119, 180)), "stick/pitch_deg": ("pitch", (255, 127, 14)),
    "guidance/d_roll_deg": ("d roll", (31, 119, 180)), "guidance/d_pitch_deg": ("d pitch", (255, 127, 14)),
    "guidance/value_m": ("V", (44, 160, 44)), "guidance/dbar": ("dbar", (148, 103, 189)),
    "loop/jitter_ms": ("jitter", (127, 127, 127)), "link/telemetry_age_ms": ("telemetry age", (214, 39, 40)),
}


def _zone_colour(i: int, zones: int) -> tuple[int, int, int]:
    """Left zone yellow to right zone purple."""
    f = i / max(zones - 1, 1)
    return (round(250 - 150 * f), round(200 - 160 * f), round(0 + 200 * f))


def blueprint(scene: Scene) -> rrb.Blueprint:
    lo, hi = scene.arena_lo_m, scene.arena_hi_m
    centre = ((lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2, 0.3)
    eye = rrb.EyeControls3D(position=(lo[0] - 1.0, lo[1] - 1.5, 2.5), look_target=centre, eye_up=(0.0, 0.0, 1.0))
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Spatial3DView(name="course", origin="world", eye_controls=eye),
            rrb.Vertical(
                rrb.TimeSeriesView(name="pilot sticks (deg)", origin="series/stick"),
                rrb.TimeSeriesView(name="disturbance (deg)",
                                   contents=["series/guidance/d_roll_deg/**", "series/guidance/d_pitch_deg/**"]),
                rrb.TimeSeriesView(name="value V (m) and dbar",
                                   contents=["series/guidance/value_m/**", "series/guidance/dbar/**"]),
                rrb.TimeSeriesView(name="ToF row d0..d7 (m)", origin="tof"),
                rrb.TimeSeriesView(name="loop jitter, telemetry age (ms)",
                                   contents=["series/loop/**", "series/link/**"]),
            ),
            column_shares=[3, 2],
        ),
        rrb.TimePanel(timeline="flight_time"),
    )


class FlightView:
    def __init__(self, scene: Scene, rrd_path: str | Path | None, spawn: bool = False,
                 application_id: str = "crazy_safegil"):
        self.scene = scene
        self.rec = self.live = None
        self._episode: int | None = None
        self._rows: list[tuple] = []
        self._series: dict[str, list[float]] = {}
        self._live_sent = 0
        # Set by the app that runs a real-time loop beside the view (offthread.IdleWindow.pause):
        # called before each send and between an episode's entities.
        self.pause = no_pause
        # Every rerun call runs on the view's thread (set_time is per thread), the streams' opening
        # too: rerun's own encoder and writer threads then inherit that thread's lower priority
        # (teleop/offthread.py) and do not hold up the loop after an episode's send.
        self._sends = CallQueue("rerun-view", lambda: self.pause())
        try:
            self._sends.call(self._open, rrd_path, spawn, application_id)
        except BaseException:
            self._sends.drain()
            raise

    def _open(self, rrd_path: str | Path | None, spawn: bool, application_id: str) -> None:
        bp = blueprint(self.scene)
        self.rec = rr.RecordingStream(application_id)
        if rrd_path is not None:
            Path(rrd_path).parent.mkdir(parents=True, exist_ok=True)
            self.rec.save(str(rrd_path), default_blueprint=bp)
        if spawn:
            self.live = rr.RecordingStream(application_id)
            self.live.spawn(default_blueprint=bp)
        for stream in self._streams():
            self._log_scene(stream)

    def _streams(self):
        return [s for s in (self.rec, self.live) if s is not None]

    def _log_scene(self, rec: rr.RecordingStream) -> None:
        s = self.scene
        lo, hi = s.arena_lo_m, s.arena_hi_m
        rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        rec.log("world/arena", rr.Boxes3D(mins=[[lo[0], lo[1], 0.0]],
                                          sizes=[[hi[0] - lo[0], hi[1] - lo[1], s.ceiling_m]], colors=[GREY]),
                static=True)
        if s.cylinders:
            rec.log("world/cylinders", rr.Cylinders3D(
                lengths=[s.ceiling_m] * len(s.cylinders), radii=[c.radius_m for c in s.cylinders],
                centers=[[c.x_m, c.y_m, s.ceiling_m / 2] for c in s.cylinders], colors=[[200, 80, 60]]), static=True)
        for name, (blo, bhi), colour in (("start", (s.start_lo_m, s.start_hi_m), (90, 140, 220)),
                                         ("goal", (s.goal_lo_m, s.goal_hi_m), (60, 180, 90))):
            rec.log(f"world/{name}", rr.Boxes3D(mins=[[blo[0], blo[1], 0.0]],
                                                sizes=[[bhi[0] - blo[0], bhi[1] - blo[1], 0.02]], colors=[colour]),
                    static=True)

    def log_step(self, episode: int, frame: int, t_s: float, xyz, yaw_deg: float, tof_mm,
                 disturbance_deg=(0.0, 0.0), series: dict[str, float] | None = None) -> None:
        """One recorded frame (kept until its episode ends; a live viewer gets batches)."""
        if episode != self._episode:
            self.end_episode()
            self._episode = episode
        k = len(self._rows)
        self._rows.append((frame, t_s, *xyz, yaw_deg, *tof_mm, *disturbance_deg))
        lists, series = self._series, series or {}
        for name, value in series.items():
            values = lists.get(name)
            if values is None:           # a series new in this episode: NaN before it (not a default
                values = lists[name] = [math.nan] * k    # built on every call: k floats a series a step)
            values.append(math.nan if value is None else float(value))
        if len(lists) != len(series):    # a series this frame lacks
            for values in lists.values():
                if len(values) < k + 1:
                    values.append(math.nan)
        if self.live is not None and k + 1 - self._live_sent >= LIVE_EVERY:
            # Copies: the loop goes on appending to the episode's lists while the thread sends.
            self._sends.put(self._send, self.live, self._episode, list(self._rows),
                            {name: values[self._live_sent:] for name, values in self._series.items()},
                            self._live_sent, True)
            self._live_sent = k + 1

    def end_episode(self) -> None:
        """Send the open episode's frames, then clear its 3D entities after its last frame (queued:
        the view's thread sends them)."""
        if self._episode is None:
            self._sends.raise_error()
            return
        if self._rows:
            self._sends.put(self._send_episode, self._episode, self._rows, self._series, self._live_sent)
        self._episode, self._rows, self._series, self._live_sent = None, [], {}, 0

    def _send_episode(self, episode: int, rows: list[tuple], series: dict[str, list[float]], live_sent: int) -> None:
        """The view's thread: a finished episode's frames to the file (and the rest of them to a live
        viewer), then the clear of its 3D entities after its last frame."""
        self._send(self.rec, episode, rows, series, 0, False)
        if self.live is not None and live_sent < len(rows):
            self._send(self.live, episode, rows, {name: values[live_sent:] for name, values in series.items()},
                       live_sent, True)
        frame, t_s = rows[-1][:2]
        ep = f"episode_{episode:06d}"
        for stream in self._streams():
            stream.set_time("flight_time", duration=t_s + 1.0 / 100)
            stream.set_time("episode", sequence=episode + 1)
            stream.set_time("frame", sequence=int(frame) + 1)
            stream.log(f"world/{ep}", rr.Clear(recursive=True))

    def _send(self, rec: rr.RecordingStream, episode: int, rows: list[tuple], series: dict[str, list[float]],
              start: int, live: bool) -> None:
        """The view's thread: frames start.. of an episode's rows as columns (one chunk per entity);
        series holds the series values from frame start on."""
        a = np.array(rows[start:], dtype=np.float64)
        self.pause()
        n = len(a)
        ep = f"episode_{episode:06d}"
        frame, t, xyz, yaw = a[:, 0].astype(np.int64), a[:, 1], a[:, 2:5], np.radians(a[:, 5])
        tof_m, d = a[:, 6:14] / 1000.0, a[:, 14:16]

        def times(mask=slice(None)):
            return [rr.TimeColumn("flight_time", duration=t[mask]),
                    rr.TimeColumn("episode", sequence=np.full(len(t[mask]), episode)),
                    rr.TimeColumn("frame", sequence=frame[mask])]

        quat = np.stack([np.zeros(n), np.zeros(n), np.sin(yaw / 2), np.cos(yaw / 2)], axis=1)
        self.pause()
        rr.send_columns(f"world/{ep}/drone", times(), rr.Boxes3D.columns(
            centers=xyz, quaternions=quat, half_sizes=np.tile(DRONE_HALF_SIZE_M, (n, 1)),
            colors=np.tile(BLUE, (n, 1))), recording=rec)
        zones = tof_m.shape[1]
        self.pause()
        ang = yaw[:, None] + np.radians(TOF_FOV_DEG / 2 - (np.arange(zones) + 0.5) * TOF_FOV_DEG / zones)
        rays = np.stack([tof_m * np.cos(ang), tof_m * np.sin(ang), np.zeros_like(tof_m)], axis=2).reshape(-1, 3)
        rr.send_columns(f"world/{ep}/tof", times(), rr.Arrows3D.columns(
            origins=np.repeat(xyz, zones, axis=0), vectors=rays,
            colors=np.tile(YELLOW, (n * zones, 1))).partition([zones] * n), recording=rec)
        # A roll/pitch lean pushes the drone by g tan(angle); drawn as 0.1 m per 10 deg.
        push = np.stack([0.01 * d[:, 1], -0.01 * d[:, 0], np.zeros(n)], axis=1)
        self.pause()
        rr.send_columns(f"world/{ep}/disturbance", times(), rr.Arrows3D.columns(
            origins=xyz, vectors=push, colors=np.tile(RED, (n, 1))), recording=rec)
        # (A bar chart per frame cannot be sent as columns: rerun 0.41 has no batches of tensors.)
        if start == 0:
            rec.log(f"tof/{ep}", rr.SeriesLines(names=[f"d{i}" for i in range(zones)],
                                                colors=[_zone_colour(i, zones) for i in range(zones)]), static=True)
        self.pause()
        rr.send_columns(f"tof/{ep}", times(), rr.Scalars.columns(scalars=tof_m.reshape(-1)).partition([zones] * n),
                        recording=rec)
        # The whole path at the episode's first frame (live: the path so far, at the newest frame).
        self.pause()
        path = np.array(rows, dtype=np.float64)[:, 2:5] if live else xyz
        first = slice(n - 1, n) if live else slice(0, 1)
        rr.send_columns(f"world/{ep}/path", times(first), rr.LineStrips3D.columns(
            strips=[path], colors=[BLUE]), recording=rec)
        for name, values in series.items():
            self.pause()
            v = np.array(values, dtype=np.float64)
            ok = np.isfinite(v)
            if not ok.any():
                continue
            path = f"series/{name}/{ep}"
            if start == 0:
                label, colour = SERIES_STYLE.get(name, (name, GREY))
                rec.log(path, rr.SeriesLines(names=label, colors=[colour]), static=True)
            rr.send_columns(path, times(ok), rr.Scalars.columns(scalars=v[ok]), recording=rec)

    def close(self) -> None:
        self.end_episode()
        self._sends.drain()
        for stream in self._streams():
            stream.flush()
            stream.disconnect()
