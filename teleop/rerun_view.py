"""The rerun view of a flight: course, drone, path, ToF rays and row, sticks, disturbance, value.

`FlightView` writes an `.rrd` file (with its blueprint: the layout, a Z-up 3D view of the
course) and, with `spawn`, streams to a live viewer as well: one `spawn_viewer` starts, listening on
127.0.0.1 only (rerun's own spawn listens on 0.0.0.0, where anyone on the pilot's network could read
the flight), and only where a window can open; else `live_note` says why and the file is all.
Only recorded frames are shown, on three timelines: `flight_time` (the drone's clock, s since its boot), `episode` and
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

import logging
import math
import os
import shutil
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from crazy_safegil.course.scene import Scene
from crazy_safegil.teleop.offthread import CallQueue, no_pause
from crazy_safegil.teleop.pilots import display_available

log = logging.getLogger(__name__)

VIEWER_PORT = 9876           # rerun's default: a viewer the user already runs there is used
VIEWER_START_S = 10.0        # a viewer not listening by then is given up (the flight is recorded anyway)
LIVE_FLUSH_S = 5.0           # a closed or stuck viewer must not hold the session at its end
FILE_FLUSH_S = 60.0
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


class ViewerUnavailable(RuntimeError):
    """No live viewer: the message says why, in a few words."""


def _listening(port: int) -> bool:
    try:
        with socket.create_connection(("127.0.0.1", port), timeout=0.2):
            return True
    except OSError:
        return False


def spawn_viewer(port: int = VIEWER_PORT, timeout_s: float = VIEWER_START_S, window: bool = True
                 ) -> tuple[str, subprocess.Popen | None]:
    """Start a rerun viewer listening on 127.0.0.1:port only; (its gRPC URL, its process) once it
    listens (a viewer already listening there is used as it is: process None). ViewerUnavailable
    when there is no display, no `rerun` executable, or it does not listen within timeout_s.
    window=False starts the server only (`rerun --serve-grpc`: a viewer connects later), which needs
    no display."""
    url = f"rerun+http://127.0.0.1:{port}/proxy"
    if window and not display_available():     # the viewer would fail in winit, its SDK waiting on it
        raise ViewerUnavailable("no display")
    if _listening(port):
        return url, None
    # The SDK's own rerun first: a viewer of another version may not read its stream.
    beside = Path(sys.executable).parent / ("rerun.exe" if sys.platform == "win32" else "rerun")
    exe = str(beside) if beside.exists() else shutil.which("rerun")
    if exe is None:
        raise ViewerUnavailable("no rerun viewer found (pip install rerun-sdk puts `rerun` beside python)")
    mode = ["--expect-data-soon"] if window else ["--serve-grpc"]
    proc = subprocess.Popen([exe, *mode, "--bind", "127.0.0.1", "--port", str(port), "--memory-limit", "75%"],
                            stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                            env={**os.environ, "RERUN_APP_ONLY": "true"},
                            start_new_session=True)     # the viewer stays open after the flight, as rr.spawn's
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if _listening(port):
            return url, proc
        if proc.poll() is not None:
            raise ViewerUnavailable(f"the rerun viewer exited (status {proc.returncode})")
        time.sleep(0.05)
    stop_viewer(proc)
    raise ViewerUnavailable(f"the rerun viewer did not listen on 127.0.0.1:{port} within {timeout_s:.0f} s")


def stop_viewer(proc: subprocess.Popen) -> None:
    """Kill a viewer spawn_viewer started, with its own children (pip's `rerun` is a wrapper that
    runs the binary in a child process)."""
    if sys.platform == "win32":
        proc.kill()
    else:
        try:
            os.killpg(proc.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
    proc.wait(5)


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
        self.live_note: str | None = None    # why a live viewer was asked for and is not there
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
            try:
                url, _ = spawn_viewer()
            except ViewerUnavailable as exc:
                self.live_note = f"{exc}: recording to {rrd_path}, open it with `rerun {rrd_path}`" \
                    if rrd_path is not None else f"{exc}: no live view"
            else:
                self.live = rr.RecordingStream(application_id)
                self.live.connect_grpc(url, default_blueprint=bp)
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
        if self.live is not None:
            self._close_live()
        if self.rec is not None:
            self.rec.flush(timeout_sec=FILE_FLUSH_S)
            self.rec.disconnect()

    def _close_live(self) -> None:
        """The live stream's last frames and its close, on a thread of their own under a bound: a
        viewer frozen mid-flight holds rerun's flush and disconnect without end."""
        def close():
            try:
                self.live.flush(timeout_sec=LIVE_FLUSH_S)
            except Exception as exc:  # noqa: BLE001 - the file has it all
                log.warning("the live viewer did not take all of the flight within %.0f s (%s): it is all in the "
                            "recording file", LIVE_FLUSH_S, exc)
            self.live.disconnect()

        t = threading.Thread(target=close, name="rerun-live-close", daemon=True)
        t.start()
        t.join(2 * LIVE_FLUSH_S)
        if t.is_alive():
            log.warning("the live viewer does not answer: left behind")
            rr.unregister_shutdown()     # rerun's exit handler would wait on it too
