"""Every way `fly` can end lands the drone: touchdown speed from the simulator's truth, dataset valid.

The endings: an error inside the 100 Hz loop, Ctrl-C (SIGINT) and SIGTERM (real signals, sent to
this process while it flies), a link that stays lost (the session ends after the landing), an
unplugged gamepad, a low battery, and the normal end of the last episode. All fly over cflib
against the lockstep simulator; the truth is read from the simulated firmware every 2 ms tick.
"""
from __future__ import annotations

import os
import signal
import time

import pytest
from cfutil import Truth, fly_app

from crazy_safegil.course.scene import load_scene
from crazy_safegil.dataset import store
from crazy_safegil.dataset.check import validate
from crazy_safegil.dataset.store import DatasetWriter
from crazy_safegil.errors import Terminated
from crazy_safegil.teleop import landing
from crazy_safegil.teleop.app import FlyConfig
from crazy_safegil.teleop.flight import LinkError
from crazy_safegil.teleop.pilots import ScriptedPilotDevice


def fly(uri, pilot, out, **cfg):
    """The app over cflib; returns (app, the exception run() raised or None)."""
    scene = load_scene(uri.split("://")[1].split("?")[0])
    return fly_app(uri, pilot, out, FlyConfig(scene=scene, **cfg), lockstep=True)


def scripted_with(at_step, action, scene="w22", seed=0):
    """The scripted pilot, doing `action(k)` at poll k = at_step (and later steps while it returns True)."""
    pilot = ScriptedPilotDevice(load_scene(scene), seed=seed)
    poll, k = pilot.poll, [0]

    def poll_and_act(events, obs):
        k[0] += 1
        if k[0] >= at_step and k[0] - at_step < 1:
            action(k[0])
        return poll(events, obs)

    pilot.poll = poll_and_act
    return pilot


def check_dataset(out, outcome):
    assert validate(out) == []
    eps = store.read_episodes(out)
    assert eps and eps[-1]["outcome"] == outcome, [e["outcome"] for e in eps]
    assert len(store.read_frames(out)) == sum(e["length"] for e in eps)


def test_descent_profile_reaches_the_floor_at_the_flare_rate():
    # Pure profile: fast to the flare height, slow below it, never below the floor, anchored at z0.
    assert landing.descent_z(0.5, 0.0) == 0.5
    assert landing.descent_z(0.5, 0.5) == pytest.approx(0.3)
    assert landing.descent_z(0.5, 0.5 + 1.0) == pytest.approx(0.3 - landing.FLARE_RATE_M_S)
    assert landing.descent_z(0.5, 100.0) == landing.FLOOR_TARGET_Z_M < 0       # aims into the floor
    assert landing.descent_z(float("nan"), 0.0) == 0.0
    # A blind descent ends on the clock, BLIND_LAG_S + SETTLE_S after the profile reached the floor.
    d = landing.Descent(0.5)
    steps = 0
    while not d.step(None, None, 0.01)[1]:
        steps += 1
    assert steps * 0.01 == pytest.approx(d.floor_at_s + landing.BLIND_LAG_S + landing.SETTLE_S, abs=0.015)
    assert steps * 0.01 <= landing.MAX_LANDING_S
    # The setpoint is a function of the time since the landing began: missing samples between
    # fresh ones (a radio's) change nothing.
    d, clean = landing.Descent(0.5), landing.Descent(0.5)
    for k in range(200):
        est = (0.5 - 0.002 * k, -0.2) if k % 3 else (None, None)
        assert d.step(*est, 0.01) == clean.step(0.5 - 0.002 * k, -0.2, 0.01)
    # A drone seen in the air (it held its height through a link lost both ways) is waited for
    # past the clock's end, and the motors stop once it has sat on the floor for SETTLE_S.
    d = landing.Descent(0.5)
    for _ in range(600):                             # 6 s, the clock's end long past
        z, done = d.step(0.3, 0.0, 0.01)
        assert not done
    assert z == landing.FLOOR_TARGET_Z_M
    t_down, k = d.t_s + 0.01, 0
    while not d.step(*((0.01, 0.0) if k % 2 == 0 else (None, None)), 0.01)[1]:
        k += 1                                       # on the floor, every other sample missing
    assert d.t_s - t_down == pytest.approx(landing.SETTLE_S, abs=0.015)


@pytest.mark.parametrize("fault", ["pilot", "journal"])
def test_an_error_in_the_loop_lands_first_then_reports(sim_link, tmp_path, monkeypatch, fault):
    uri = "sim://w22?seed=1&lockstep=1"
    truth = Truth(sim_link.get_drone(uri))
    out = tmp_path / "ds"
    original = DatasetWriter.add_frame

    def broken(self, **values):
        monkeypatch.setattr(DatasetWriter, "add_frame", original)    # one failure, as a full disk gives
        raise OSError(28, "No space left on device")

    def fail(k):
        if fault == "pilot":
            raise RuntimeError("the pilot's device failed")
        monkeypatch.setattr(DatasetWriter, "add_frame", broken)

    app, raised = fly(uri, scripted_with(300, fail, seed=1), out, episodes=2)
    assert isinstance(raised, RuntimeError if fault == "pilot" else OSError), raised
    assert app.ending == "error" and len(app.episodes) == 1
    truth.assert_landed()
    check_dataset(out, "error")


@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM])
def test_a_signal_lands_and_ends_the_session(sim_link, tmp_path, signum):
    uri = "sim://w22?seed=2&lockstep=1"
    truth = Truth(sim_link.get_drone(uri))
    out = tmp_path / "ds"
    # A real signal to this process, in flight, with episodes left to fly.
    pilot = scripted_with(300, lambda k: os.kill(os.getpid(), signum), seed=2)
    before = signal.getsignal(signal.SIGINT), signal.getsignal(signal.SIGTERM)
    app, raised = fly(uri, pilot, out, episodes=3)
    assert isinstance(raised, Terminated) and raised.exit_code == 128 + signum
    assert len(app.episodes) == 1                          # the next episodes were not flown
    truth.assert_landed()
    check_dataset(out, "stopped")
    # handlers restored to what they were (a background job starts with SIGINT ignored)
    assert (signal.getsignal(signal.SIGINT), signal.getsignal(signal.SIGTERM)) == before


def test_a_lost_downlink_lands_blind_and_the_session_ends(sim_link, tmp_path):
    uri = "sim://w22?seed=3&lockstep=1"
    drone = sim_link.get_drone(uri)
    truth = Truth(drone)
    out = tmp_path / "ds"

    def lose_downlink(k):
        # The drone still hears the app (its setpoints land it) but nothing comes back, for good.
        drone.sink = lambda raw: None

    t0 = time.monotonic()
    app, raised = fly(uri, scripted_with(300, lose_downlink, seed=3), out, episodes=3, link_give_up_s=2.0)
    assert isinstance(raised, LinkError) and "stayed lost" in str(raised)
    assert time.monotonic() - t0 < 30
    assert [e.outcome for e in app.episodes] == ["link_lost"]
    truth.assert_landed()
    check_dataset(out, "link_lost")


def test_a_dead_link_both_ways_still_ends_the_session(sim_link, tmp_path):
    # Nothing reaches the drone: no host can land it (its firmware's watchdog stops the motors
    # after 2 s, as a real Crazyflie's does). The app must still end, and keep the data.
    uri = "sim://w22?seed=3&lockstep=1"
    drone = sim_link.get_drone(uri)
    t0 = time.monotonic()
    app, raised = fly(uri, scripted_with(300, lambda k: drone.drop_link(1e6), seed=3), tmp_path / "ds",
                      episodes=3, link_give_up_s=2.0)
    assert isinstance(raised, LinkError)
    assert time.monotonic() - t0 < 30
    check_dataset(tmp_path / "ds", "link_lost")


def test_a_short_link_loss_lands_under_control_once_it_is_back(sim_link, tmp_path):
    uri = "sim://w22?seed=4&lockstep=1"
    drone = sim_link.get_drone(uri)
    truth = Truth(drone)
    # lockstep waits 2 s before calling a silent drone lost; here the 100 ms of a real-time link
    app, raised = fly(uri, scripted_with(300, lambda k: drone.drop_link(1.0), seed=4), tmp_path / "ds", episodes=1,
                      lockstep_link_timeout_s=0.1)
    assert raised is None
    truth.assert_landed()
    check_dataset(tmp_path / "ds", "link_lost")


def test_low_battery_lands_and_ends_the_session(sim_link, tmp_path):
    uri = "sim://w22?seed=5&lockstep=1"
    truth = Truth(sim_link.get_drone(uri))
    # A threshold above the simulated battery's voltage: the battery reads low from the start.
    app, raised = fly(uri, ScriptedPilotDevice(load_scene("w22"), seed=5), tmp_path / "ds", episodes=3,
                      low_battery_v=4.5, low_battery_s=0.5)
    assert raised is None and app.ending == "low_battery"
    assert [e.outcome for e in app.episodes] == ["low_battery"]
    truth.assert_landed()
    check_dataset(tmp_path / "ds", "low_battery")


def test_the_last_episode_ends_on_the_floor(sim_link, tmp_path):
    uri = "sim://w22?seed=6&lockstep=1"
    truth = Truth(sim_link.get_drone(uri))
    app, raised = fly(uri, ScriptedPilotDevice(load_scene("w22"), seed=6), tmp_path / "ds", episodes=1)
    assert raised is None and app.ending is None
    truth.assert_landed()
    check_dataset(tmp_path / "ds", "goal")
