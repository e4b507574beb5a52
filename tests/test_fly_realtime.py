"""Every ending of `fly` lands softly over a real-time link that loses and delays telemetry.

The lockstep tests (test_fly_endings.py) see every sample; a pilot flies over a radio, where one
sample in five may be missing, several arrive at once and whole spells go silent. These flights run
in real time over the UDP simulator behind an impaired downlink (sim/impair.py, rtflight.RADIO)
and hold every landing to the simulator's truth (cfutil.Truth): touchdown below
landing.TOUCHDOWN_MAX_M_S and no motor stop in the air. The endings are grouped into few
flights: the landings between episodes (timeout, the pilot's land button, a link lost and back,
the goal of the last episode), then the session's own endings (SIGINT in flight, SIGTERM during
a landing, a low battery).
"""
from __future__ import annotations

import os
import signal

import pytest
from rtflight import fly, udp_drone

from crazy_safegil.course.scene import load_scene
from crazy_safegil.errors import Terminated
from crazy_safegil.teleop.app import TAKEOFF_S, FlyConfig
from crazy_safegil.teleop.pilots import ScriptedPilotDevice

FLYING_STEP = int(TAKEOFF_S / 0.01) + 30       # a poll 0.3 s after the take-off ends


@pytest.fixture(scope="module")
def toc(tmp_path_factory):
    """One cflib TOC cache for these flights: the TOCs are downloaded once, not per connect."""
    return tmp_path_factory.mktemp("toc")


def scripted(plan, cfg=None, seed=0):
    """The scripted pilot with `plan`: {episode: (poll since its start, action(pilot frame))};
    cfg.episode_timeout_s is set per episode from plan's "timeout_s" entries."""
    pilot = ScriptedPilotDevice(load_scene("w22"), seed=seed)
    poll, new_episode = pilot.poll, pilot.new_episode
    at = {"episode": -1, "k": 0}

    def new_episode_(s):
        at["episode"] += 1
        at["k"] = 0
        if cfg is not None:
            cfg.episode_timeout_s = plan.get("timeout_s", {}).get(at["episode"], 30.0)
        new_episode(s)

    def poll_(events, obs):
        at["k"] += 1
        frame = poll(events, obs)
        step, action = plan.get(at["episode"], (None, None))
        if at["k"] == step:
            action(frame)
        return frame

    pilot.poll, pilot.new_episode = poll_, new_episode_
    return pilot


def test_the_landings_between_episodes_are_soft_over_a_lossy_link(tmp_path, toc):
    with udp_drone(seed=11) as (server, truth):
        cfg = FlyConfig(scene=load_scene("w22"), episodes=4, seed=11)
        plan = {"timeout_s": {0: 0.5},                                        # 0: timeout
                1: (FLYING_STEP, lambda f: f.actions.add("land")),           # 1: the pilot lands (B)
                # 2: both ways lost, then back: just after the take-off, for the drone's level-out
                # (past 0.5 s without setpoints) coasts on at its speed, into a cylinder if it is fast
                2: (FLYING_STEP - 20, lambda f: server.drone.drop_link(1.0)),
                }                                                             # 3: the last one, to the goal
        app, raised = fly(server.uri, scripted(plan, cfg, seed=11), tmp_path / "ds", cfg, cache_dir=toc)
        assert raised is None, raised
        assert [e.outcome for e in app.episodes] == ["timeout", "stopped", "link_lost", "goal"]
        truth.assert_landed()
        assert len(truth.touchdowns_m_s) >= 4            # one per landing (a re-contact counts too)


@pytest.mark.parametrize("ending", ["SIGINT", "SIGTERM", "low_battery"])
def test_the_session_endings_are_soft_over_a_lossy_link(tmp_path, toc, ending):
    kill = {"SIGINT": lambda f: os.kill(os.getpid(), signal.SIGINT),
            # SIGTERM while the drone is already landing: the session's landing goes on from there
            "SIGTERM": lambda f: f.actions.add("land")}.get(ending)
    extra = {"low_battery_v": 4.5, "low_battery_s": 0.3} if ending == "low_battery" else {}
    seed = {"SIGINT": 12, "SIGTERM": 13, "low_battery": 14}[ending]
    with udp_drone(seed=seed) as (server, truth):
        cfg = FlyConfig(scene=load_scene("w22"), episodes=2, seed=seed, **extra)
        plan = {0: (FLYING_STEP, kill)} if kill else {}
        pilot = scripted(plan, cfg, seed=seed)
        if ending == "SIGTERM":
            poll = pilot.poll

            def poll_then_term(events, obs, k=[0]):
                frame = poll(events, obs)
                k[0] += 1
                if k[0] == FLYING_STEP + 40:              # 0.4 s into the landing
                    os.kill(os.getpid(), signal.SIGTERM)
                return frame
            pilot.poll = poll_then_term
        app, raised = fly(server.uri, pilot, tmp_path / "ds", cfg, cache_dir=toc)
        if ending == "low_battery":
            assert raised is None and app.ending == "low_battery"
        else:
            assert isinstance(raised, Terminated) and app.ending == ending, (raised, app.ending)
        assert len(app.episodes) == 1
        truth.assert_landed()
