"""Telemetry gaps are data (issue 32 item 4): counted per episode by the teleop loop, stored in the
episode table, warned by `fly`, listed by `data check`, left out by `train --skip-gappy`."""
from __future__ import annotations

import logging

import pyarrow.parquet as pq
import pytest

from crazy_safegil.cli import main
from crazy_safegil.course.scene import load_scene
from crazy_safegil.dataset import gaps, store
from crazy_safegil.dataset.check import gap_report, validate
from crazy_safegil.dataset.store import DatasetWriter
from crazy_safegil.teleop.app import FlyConfig, TeleopApp
from crazy_safegil.teleop.flight import connect
from crazy_safegil.teleop.pilots import ScriptedPilotDevice
from crazy_safegil.teleop.telemetry import Telemetry
from crazy_safegil.train.policy import load_demonstrations

STALE_STEPS = 10          # 0.1 s of steps that see no new sample: beyond gaps.GAP_WARN_S


@pytest.fixture
def gappy_dataset(sim_link, tmp_path, monkeypatch, caplog):
    """Two lockstep episodes; in the first, STALE_STEPS steps in flight see the same sample again
    (a lost downlink packet, as the loop sees it), the second flies clean."""
    held = {"obs": None, "left": 0, "k": 0}
    snapshot = Telemetry.snapshot

    def stale_snapshot(self):
        obs = snapshot(self)
        if held["left"] > 0:
            held["left"] -= 1
            return held["obs"]
        return obs

    monkeypatch.setattr(Telemetry, "snapshot", stale_snapshot)
    pilot = ScriptedPilotDevice(load_scene("w22"), seed=4)
    poll = pilot.poll

    def poll_and_hold(events, obs):
        held["k"] += 1
        if held["k"] == 250:          # in flight in the first episode (take-off is 150 steps)
            held["obs"], held["left"] = obs, STALE_STEPS
        return poll(events, obs)

    pilot.poll = poll_and_hold
    out = tmp_path / "ds"
    writer = DatasetWriter(out)
    scf = connect("sim://w22?seed=4&lockstep=1", cache_dir=None)
    try:
        with caplog.at_level(logging.WARNING, logger="crazy_safegil.teleop.app"):
            TeleopApp(scf.cf, FlyConfig(scene=load_scene("w22"), episodes=2, seed=4), pilot, writer,
                      lockstep=True).run()
    finally:
        writer.close()
        scf.close_link()
    return out, [r.getMessage() for r in caplog.records]


def test_gaps_are_recorded_warned_reported_and_skipped(gappy_dataset, tmp_path, capsys):
    out, warnings = gappy_dataset
    eps = store.read_episodes(out)
    assert len(eps) == 2
    # The lockstep episode has no gap: the keys are there, and zero.
    assert eps[1]["telemetry_missed"] == 0 and eps[1]["telemetry_longest_gap_s"] == 0.0
    assert eps[0]["telemetry_missed"] == STALE_STEPS
    assert eps[0]["telemetry_longest_gap_s"] == pytest.approx(STALE_STEPS * 0.01)
    # fly: one warning line, for the gappy episode only.
    gap_lines = [w for w in warnings if "telemetry gap" in w]
    assert len(gap_lines) == 1 and gap_lines[0].startswith("episode 0:"), warnings
    # data check: a report line, not a problem.
    assert validate(out) == []
    assert main(["data", "check", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "telemetry gaps: episode 0: longest telemetry gap 0.10 s > 0.05 s" in printed
    assert "episode 1" not in printed
    # train --skip-gappy leaves it out; without the flag it is kept.
    assert [e["episode_index"] for e in load_demonstrations([out]).episodes] == [0, 1]
    demo = load_demonstrations([out], skip_gappy=True)
    assert [e["episode_index"] for e in demo.episodes] == [1] and demo.dropped["gappy_episodes"] == 1
    assert main(["train", str(out), "--out", str(tmp_path / "run"), "--skip-gappy", "--steps", "1",
                 "--hidden", "4", "--val-frac", "0", "--quiet"]) == 0
    assert "1 with telemetry gaps" in capsys.readouterr().out


def test_a_missed_share_above_the_threshold_is_gappy():
    assert gaps.gap_problem(0, 100, 0.0) is None
    assert gaps.gap_problem(20, 80, 0.01) is None                     # 20 %: at the threshold
    assert "21 of 100 steps" in gaps.gap_problem(21, 79, 0.01)


def test_episodes_without_the_keys_read_as_unknown(gappy_dataset, tmp_path):
    """An older recording (no telemetry_* columns, as before they were counted): unknown, not an
    error, and not gappy."""
    out, _ = gappy_dataset
    path = store.episode_files(out)[0]
    pq.write_table(pq.read_table(path).drop(["telemetry_missed", "telemetry_longest_gap_s"]), path)
    eps = store.read_episodes(out)
    assert all(e["telemetry_missed"] is None and e["telemetry_longest_gap_s"] is None for e in eps)
    assert validate(out) == [] and gap_report(out) == []
    assert len(load_demonstrations([out], skip_gappy=True).episodes) == 2
    # ... and a writer that was told nothing stores them as unknown.
    w = DatasetWriter(tmp_path / "new")
    w.begin_episode("w22", "scripted", 0, False, 0.0)
    w.add_frame(action=[0.0, 0.0])
    w.end_episode("goal")
    w.close()
    assert store.read_episodes(tmp_path / "new")[0]["telemetry_missed"] is None
