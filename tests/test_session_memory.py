"""A long session's memory stays bounded (docs/teleop.md): nothing the app, the dataset writer or the
view keeps grows with every loop step or keeps an episode's statistics as Python objects.

Many short scripted episodes through `session.fly` (recorder and rerun view included) against the
lockstep simulator; the Python heap (sys.getallocatedblocks, with the recorder's and the view's
queues drained) is compared between two episode ends. The loop's per-step lists (period, CPU time:
two floats a step) and the writer's per-episode statistics rows (~600 objects an episode) grew it
by ~1,600 blocks an episode.
"""
from __future__ import annotations

import gc
import sys

from crazy_safegil.course.scene import load_scene
from crazy_safegil.teleop.app import LOOP_STATS_STEPS, FlyConfig, TeleopApp
from crazy_safegil.teleop.pilots import ScriptedPilotDevice
from crazy_safegil.teleop.session import fly

WARM_UP, MEASURED = 8, 16
BLOCKS_PER_EPISODE = 100      # what an episode may leave behind: its summary, its slim table row


def test_a_long_session_keeps_no_per_step_or_per_episode_statistics(sim_link, tmp_path, monkeypatch):
    blocks: dict[int, int] = {}
    close = TeleopApp._close_episode

    def close_and_count(self, outcome):
        close(self, outcome)
        n = len(self.episodes)
        if n in (WARM_UP, WARM_UP + MEASURED):
            self.writer._calls.call(lambda: None)          # what was queued has been written
            self.view._sends.call(lambda: None)            # ... and sent
            gc.collect()
            blocks[n] = sys.getallocatedblocks()

    monkeypatch.setattr(TeleopApp, "_close_episode", close_and_count)
    scene = load_scene("w22")
    cfg = FlyConfig(scene=scene, episodes=WARM_UP + MEASURED, episode_timeout_s=0.05)
    session = fly("sim://w22?lockstep=1&noise=0&id=memory", cfg, ScriptedPilotDevice(scene), tmp_path / "ds",
                  toc_cache=None, rrd_path=tmp_path / "f.rrd", forget_sim=True)
    assert len(session.episodes) == WARM_UP + MEASURED
    per_episode = (blocks[WARM_UP + MEASURED] - blocks[WARM_UP]) / MEASURED
    print(f"Python heap: {per_episode:+.0f} blocks an episode")
    assert per_episode < BLOCKS_PER_EPISODE, per_episode
    assert len(session.stats.periods_s) <= LOOP_STATS_STEPS and session.stats.periods_s.count > 10_000
