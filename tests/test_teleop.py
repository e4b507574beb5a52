"""The teleop app over sim:// in lockstep: recording, guidance, and every way a flight can go wrong."""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
from cfutil import Truth

from crazy_safegil.course.scene import load_scene
from crazy_safegil.dataset import store
from crazy_safegil.dataset.check import validate
from crazy_safegil.dataset.store import DatasetWriter
from crazy_safegil.teleop.app import FlyConfig, TeleopApp
from crazy_safegil.teleop.flight import connect
from crazy_safegil.teleop.pilots import GamepadPilot, ScriptedPilotDevice


def lockstep(scene="w22", seed=0):
    return f"sim://{scene}?seed={seed}&lockstep=1"


def run_app(uri, pilot, out, model=None, **cfg):
    scene = load_scene(uri.split("://")[1].split("?")[0])
    writer = DatasetWriter(out) if out is not None else None
    scf = connect(uri, cache_dir=None)
    try:
        app = TeleopApp(scf.cf, FlyConfig(scene=scene, **cfg), pilot, writer, model, lockstep=True)
        episodes = app.run()
    finally:
        if writer:
            writer.close()
        scf.close_link()
    return app, episodes


def guidance_model(directory):
    from crazy_safegil.guidance.runtime import GuidanceRuntime
    from crazy_safegil.teleop.guidance_model import RuntimeValueModel

    return RuntimeValueModel(GuidanceRuntime(directory, load_scene("w22")))


def test_scripted_flights_make_a_valid_dataset(sim_link, tmp_path):
    out = tmp_path / "ds"
    app, episodes = run_app(lockstep(), ScriptedPilotDevice(load_scene("w22")), out, episodes=2)
    assert [e.outcome for e in episodes] == ["goal", "goal"]
    assert validate(out) == []
    info = store.read_info(out)
    assert info["total_episodes"] == 2 and info["fps"] == 100
    t = store.read_frames(out)
    assert store.column(t, "observation.state").shape[1] == 9
    assert store.column(t, "observation.environment_state").shape[1] == 8
    # the ToF row where LeRobot's policies take non-image sensing, its zones named with their unit
    assert "observation.tof" not in info["features"]
    assert info["features"]["observation.environment_state"]["names"] == [f"tof_d{i}_m" for i in range(8)]
    assert (store.column(t, "observation.environment_state") < 4.0).any()     # the row, not a default
    assert not store.column(t, "guidance.has_value").any()              # no guidance: V unknown
    assert (store.column(t, "guidance.value") == 0).all()
    assert (store.column(t, "guidance.d") == 0).all()
    # The recorded pitch is the cflib user sense: flying to +x means leaning forward on average.
    assert store.column(t, "observation.state")[:, 7].mean() > 0


def test_guided_runs_record_bounded_d_and_dmax_zero_injects_nothing(sim_link, tmp_path, coarse_guidance):
    model = guidance_model(coarse_guidance)
    values = {}
    for name, dmax in (("guided", 0.4), ("zero", 0.0)):
        out = tmp_path / name
        run_app(lockstep(seed=3), ScriptedPilotDevice(load_scene("w22"), seed=3), out, model, dmax=dmax, episodes=2,
                filter_margin_m=-1.0)
        sim_link.forget(lockstep(seed=3))
        t = store.read_frames(out)
        values[name] = store.known_value(t)
        d, dbar = store.column(t, "guidance.d"), store.column(t, "guidance.dbar")
        assert np.isfinite(values[name]).all()
        assert (np.abs(d) <= dbar[:, None] * 25.0 + 1e-4).all()
        if dmax == 0.0:
            assert (d == 0).all() and (dbar == 0).all()
        else:
            assert np.abs(d).max() > 1.0
        assert validate(out) == []
    # Not asserted: guided recordings sitting lower in V (the paper's Fig. 5). With the paper's failure
    # set the scripted pilot answers the push by slowing down, and its guided V is not lower (issue 13's
    # measurement, in the demo report); that the push aims at the obstacles is tested in test_guidance.


def test_a_late_reset_write_changes_nothing_in_lockstep(sim_link, tmp_path, coarse_guidance):
    """The same seeds give the same guided episodes, frame for frame, even when cflib's parameter
    thread sends `sim.reset` late: the app counts the drone's samples from the reboot's answer."""
    import threading

    def flight(name, delay_s):
        uri = lockstep(seed=4)
        out = tmp_path / name
        writer = DatasetWriter(out)
        scf = connect(uri, cache_dir=None)
        try:
            set_value = scf.cf.param.set_value

            def late(complete_name, value):
                threading.Timer(delay_s, set_value, (complete_name, value)).start()
            scf.cf.param.set_value = late
            app = TeleopApp(scf.cf, FlyConfig(scene=load_scene("w22"), dmax=0.4, episodes=2, seed=4),
                            ScriptedPilotDevice(load_scene("w22"), seed=4), writer, guidance_model(coarse_guidance),
                            lockstep=True)
            app.run()
        finally:
            writer.close()
            scf.close_link()
            sim_link.forget(uri)
        t = store.read_frames(out)
        return {c: store.column(t, c) for c in t.column_names if c != "loop.dt"}

    prompt, late = flight("prompt", 0.0), flight("late", 0.15)
    assert prompt.keys() == late.keys()
    for name in prompt:
        assert np.array_equal(prompt[name], late[name]), name


class Timeline:
    """A gamepad flown through SDL's virtual joystick (tests/sdl_pad.py): at given steps the
    script plugs it, moves its sticks, presses its buttons or unplugs it."""

    autonomous = False
    name = "gamepad"

    def __init__(self, pad, script, on_step=None):
        self.pilot = GamepadPilot()
        self.pad, self.script, self.k, self.on_step = pad, script, 0, on_step

    @property
    def connected(self):
        return self.pilot.connected

    def poll(self, events, obs):
        frame = self.pilot.poll(events, obs)
        self.k += 1
        for act in self.script.get(self.k, []):
            act(self.pad)
        if self.on_step:
            self.on_step(self.k, frame)
        return frame


@pytest.fixture
def pad():
    from sdl_pad import VirtualPad

    p = VirtualPad("xbox")
    yield p
    p.unplug()


PLUG = lambda p: p.plug()                              # noqa: E731
UNPLUG = lambda p: p.unplug()                          # noqa: E731


def press(button):
    return lambda p: p.press(button)


def release(button):
    return lambda p: p.release(button)


def stick(axis, value):
    return lambda p: p.axis(axis, value)


def test_emergency_stop_sends_a_stop_at_once(sim_link, tmp_path, pad):
    uri = lockstep("empty")
    drone = sim_link.get_drone(uri)
    stops = []
    original = drone.fw.apply_stop
    drone.fw.apply_stop = lambda: (stops.append((drone.fw.tick, drone.fw.is_flying)), original())
    seen = {}

    def on_step(k, frame):
        if "estop" in frame.actions:
            seen["tick"] = drone.fw.tick

    # A take off, Y starts the episode with the right stick pushed forward, RB stops.
    script = {1: [PLUG], 3: [press(0)], 5: [release(0)], 200: [press(3), stick(4, -0.5)], 202: [release(3)],
              300: [press(5)]}
    app, episodes = run_app(uri, Timeline(pad, script, on_step), tmp_path / "ds")
    assert [e.outcome for e in episodes] == ["stopped"]
    flying_stops = [t for t, flying in stops if flying]
    assert flying_stops and flying_stops[0] == seen["tick"]        # the same 10 ms step
    assert store.read_episodes(tmp_path / "ds")[0]["length"] > 50
    pitch = store.column(store.read_frames(tmp_path / "ds"), "action")[:, 1]
    assert pitch.max() > 5.0                                       # the stick reached the recording


def test_gamepad_removal_turns_guidance_off_and_lands(sim_link, tmp_path, coarse_guidance, pad):
    uri = lockstep("w22")
    script = {1: [PLUG], 3: [press(0)], 5: [release(0)], 200: [press(3)], 202: [release(3)], 230: [UNPLUG]}
    model = guidance_model(coarse_guidance)
    truth = Truth(sim_link.get_drone(uri))
    # A gentle disturbance: with centred sticks nobody counters it until the landing.
    app, episodes = run_app(uri, Timeline(pad, script), tmp_path / "ds", model, episodes=1, dmax=0.05)
    assert [e.outcome for e in episodes] == ["pilot_lost"]
    assert not app.guidance_on and app.state == "idle"
    truth.assert_landed()                                            # landed, not dropped
    assert validate(tmp_path / "ds") == []


def test_an_unplugged_pad_lands_says_so_and_ends_the_session(sim_link, tmp_path, pad, caplog):
    # Three episodes asked: the unplug, not the episode count, ends the session (issue 32 item 6).
    uri = lockstep("w22")
    script = {1: [PLUG], 3: [press(0)], 5: [release(0)], 200: [press(3)], 202: [release(3)], 230: [UNPLUG]}
    truth = Truth(sim_link.get_drone(uri))
    held = {}

    def guard(k, frame):                     # a session that waits for a pad instead: ended by the test
        if k > 1500 and held["app"].ending is None:
            held["app"].request_end("test_guard")

    timeline = Timeline(pad, script, guard)
    scene = load_scene("w22")
    scf = connect(uri, cache_dir=None)
    writer = DatasetWriter(tmp_path / "ds")
    try:
        held["app"] = app = TeleopApp(scf.cf, FlyConfig(scene=scene, episodes=3), timeline, writer, lockstep=True)
        with caplog.at_level("WARNING", logger="crazy_safegil.teleop.app"):
            episodes = app.run()
    finally:
        writer.close()
        scf.close_link()
    assert app.ending == "gamepad_unplugged" and [e.outcome for e in episodes] == ["pilot_lost"]
    assert timeline.k < 230 + 1000                                   # ended after the landing, not later
    truth.assert_landed()
    said = [r.getMessage() for r in caplog.records if "unplugged" in r.getMessage()]
    assert len(said) == 1 and "landed" in said[0] and "ended" in said[0], said
    assert validate(tmp_path / "ds") == []


def test_link_loss_is_detected_and_recorded(sim_link, tmp_path, monkeypatch):
    detected = []
    on_link_lost = TeleopApp._on_link_lost

    def record_detection(self):
        detected.append(time.perf_counter())
        on_link_lost(self)

    monkeypatch.setattr(TeleopApp, "_on_link_lost", record_detection)
    uri = lockstep("w22", seed=4)
    drone = sim_link.get_drone(uri)
    pilot = ScriptedPilotDevice(load_scene("w22"), seed=4)
    poll = pilot.poll
    state = {"k": 0}

    def poll_and_cut(events, obs):
        state["k"] += 1
        if state["k"] == 400:
            drone.drop_link(1.0)
            state["t_cut"] = time.perf_counter()
        return poll(events, obs)

    pilot.poll = poll_and_cut
    # In lockstep the app waits lockstep_link_timeout_s (2 s: a loaded machine is not a lost link);
    # here the 100 ms of a real-time link, so the detection latency can be checked.
    app, episodes = run_app(uri, pilot, tmp_path / "ds", episodes=1, lockstep_link_timeout_s=0.1)
    assert episodes[0].outcome == "link_lost"
    eps = store.read_episodes(tmp_path / "ds")
    assert eps[0]["outcome"] == "link_lost"
    # Detected after the link timeout (100 ms without telemetry) and not much later: the first
    # wait for telemetry after the cut is the one that times out.
    latency = detected[0] - state["t_cut"]
    assert app.cfg.link_timeout_s == 0.1                     # docs/teleop.md: 100 ms without telemetry
    assert FlyConfig(scene=load_scene("w22")).lockstep_link_timeout_s == 2.0
    assert 0.1 <= latency < 0.1 + 0.4, latency
    # The episode ends at the cut: no frame is recorded from the dead link.
    assert eps[0]["length"] == episodes[0].frames < 400


def test_killed_process_keeps_finished_episodes(tmp_path):
    out = tmp_path / "ds"
    proc = subprocess.Popen([sys.executable, "-m", "crazy_safegil.cli", "fly", "--uri", "sim://w22?lockstep=1",
                             "--pilot", "scripted", "--episodes", "5", "--out", str(out)],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline:
            if (out / "meta" / "info.json").is_file() and store.read_info(out)["total_episodes"] >= 1:
                break
            time.sleep(0.05)
        # Kill it once the next episode's journal holds a few flushes of frames.
        while time.monotonic() < deadline:
            journals = list((out / "journal").glob("episode-*.jsonl")) if (out / "journal").is_dir() else []
            if journals and journals[0].read_text().count("\n") > 250:
                break
            time.sleep(0.02)
        proc.send_signal(signal.SIGKILL)
        proc.wait(10)
    finally:
        if proc.poll() is None:
            proc.kill()
    eps = store.read_episodes(out)
    assert eps and all(e["status"] == "complete" and e["outcome"] == "goal" for e in eps)
    n = len(eps)
    assert len(store.read_frames(out)) == sum(e["length"] for e in eps)
    assert store.recover(out) == [n]                         # the episode in flight comes back, marked
    assert store.read_episodes(out)[n]["status"] == "interrupted"
    assert validate(out) == []


def cli(*args, timeout=120):
    return subprocess.run([sys.executable, "-m", "crazy_safegil.cli", *args], capture_output=True, text=True,
                          timeout=timeout, env={**os.environ, "SDL_VIDEODRIVER": "dummy"})


def one_line_error(proc, text):
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and text in lines[0], proc.stderr


def test_bad_input_is_one_line_and_overwrites_nothing(tmp_path, coarse_guidance):
    one_line_error(cli("fly", "--uri", "carrier-pigeon://1", "--pilot", "scripted", "--out", str(tmp_path / "a")),
                   "unknown URI")
    one_line_error(cli("fly", "--uri", "sim://w22?lockstep=1", "--pilot", "gamepad", "--out", str(tmp_path / "b")),
                   "no gamepad found")
    one_line_error(cli("fly", "--uri", "sim://w11?lockstep=1", "--pilot", "scripted", "--guidance",
                       str(coarse_guidance), "--out", str(tmp_path / "c")), "built for scene 'w22'")
    ok = cli("fly", "--uri", "sim://w22?lockstep=1", "--pilot", "scripted", "--out", str(tmp_path / "d"))
    assert ok.returncode == 0, ok.stderr
    before = (tmp_path / "d" / "meta" / "info.json").read_bytes()
    one_line_error(cli("fly", "--uri", "sim://w22?lockstep=1", "--pilot", "scripted", "--out", str(tmp_path / "d")),
                   "already holds a dataset")
    assert (tmp_path / "d" / "meta" / "info.json").read_bytes() == before
    for name in "abc":
        assert not (tmp_path / name).exists()


def test_guided_labels_are_the_pilots_own_command_and_the_filter_engages_below_its_margin(sim_link, tmp_path,
                                                                                          coarse_guidance):
    """Algorithm 1 stores (x, pi*(x)): the scripted pilot's delay-free command at the recorded state,
    not the stick it moved (reaction delay, noise) and not stick + disturbance; the filter takes
    over exactly on the frames whose recorded V is below its margin, and then injects nothing."""
    from crazy_safegil.teleop.scripted import ScriptedPilot

    # 0.15 m: at 0.25 m, with the attitude lag measured against the firmware (0.125 s), the takeover
    # switched back and forth at the margin near the goal and the pilot never held the box (timeouts)
    scene, margin = load_scene("w22"), 0.15
    out = tmp_path / "ds"
    # exact sensors: the pilot sees the true state, the dataset records the estimate; here they agree
    _, episodes = run_app("sim://w22?seed=5&lockstep=1&noise=0", ScriptedPilotDevice(scene, seed=5), out,
                          guidance_model(coarse_guidance), dmax=0.5, episodes=2, filter_margin_m=margin,
                          filter_takeover=True)
    assert [e.outcome for e in episodes] == ["goal", "goal"]
    t = store.read_frames(out)
    st, act = store.column(t, "observation.state"), store.column(t, "action")
    d, applied = store.column(t, "guidance.d"), store.column(t, "command.applied")
    value, filtered = store.known_value(t), store.column(t, "flag.filter").astype(bool)
    expert = ScriptedPilot(scene)             # intent() is a function of the state alone
    intent = np.array([expert.intent(*s[[0, 1, 3, 4]].astype(np.float64)) for s in st])
    # float32 storage, and the estimator's lag behind the truth the pilot sees, move the intent a little
    err = np.abs(act - intent).max(1)
    assert np.median(err) < 0.2 and np.quantile(err, 0.95) < 1.0, (np.median(err), np.quantile(err, 0.95))
    pushed = ~filtered & (np.abs(d).max(1) > 1.0)
    assert pushed.sum() > 100
    assert (np.abs(act - applied)[pushed].max(1) > 0.5).mean() > 0.95
    assert filtered.any() and (~filtered).any()
    np.testing.assert_array_equal(filtered, value < margin)
    assert not d[filtered].any()
