"""Telemetry gaps of an episode: which episodes flew too long on a stale state to be trusted.

The teleop loop (teleop/app.py) counts, per episode, the 100 Hz steps that saw no fresh state
sample (`telemetry_missed`, steps that sent a command but recorded no frame) and the longest run of
them (`telemetry_longest_gap_s`); both are stored in the episode table. One test of "too gappy"
serves `fly`'s warning, `data check`'s report and `train --skip-gappy`. Episodes recorded before
these columns existed read None: unknown, never gappy.
"""
from __future__ import annotations

# The loop and the drone both run at 100 Hz without a common clock, so a step now and then sees no
# new sample (10-20 ms). Five steps in a row is a drone flown 50 ms on commands the dataset does not
# hold, on a state it does not know: the next frame's state follows actions that were never
# recorded. (A gap beyond the link timeout, 100 ms, ends the episode as link_lost anyway.)
GAP_WARN_S = 0.05
# A fifth of the steps unseen: the recorded frames are no longer the 100 Hz trajectory flown.
MISSED_SHARE_WARN = 0.2


def gap_problem(missed: int | None, frames: int, longest_gap_s: float | None) -> str | None:
    """Why an episode's telemetry gaps exceed the thresholds ("longest gap 0.12 s > 0.05 s"),
    else None. missed: steps without a fresh sample; frames: steps recorded. None: unknown."""
    why = []
    if longest_gap_s is not None and longest_gap_s > GAP_WARN_S:
        why.append(f"longest telemetry gap {longest_gap_s:.2f} s > {GAP_WARN_S:g} s")
    if missed is not None and missed + frames > 0 and missed / (missed + frames) > MISSED_SHARE_WARN:
        why.append(f"{missed} of {missed + frames} steps without a fresh sample "
                   f"({100 * missed / (missed + frames):.0f} % > {100 * MISSED_SHARE_WARN:.0f} %)")
    return "; ".join(why) or None


def episode_gap_problem(episode: dict) -> str | None:
    """gap_problem of a row of the episode table (store.read_episodes)."""
    return gap_problem(episode.get("telemetry_missed"), int(episode.get("length") or 0),
                       episode.get("telemetry_longest_gap_s"))
