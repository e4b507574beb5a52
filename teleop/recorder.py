"""The dataset writer on a thread of its own, so the 100 Hz loop never waits for a disk.

Committing an episode writes parquet and JSON files and the journal is fsynced every few frames:
tens of milliseconds each, which on the loop's thread were missed periods (up to 90 ms). The loop
calls the same four methods as on a `DatasetWriter` (begin_episode, add_frame, end_episode,
discard_episode); each only queues the call (teleop/offthread.py), and the thread runs them in
order. Episode indices are counted here as the writer would assign them, so `begin_episode`
still answers at once.

A writer error is not lost: the thread stops writing, and the next call (or `drain`) raises it.
"""
from __future__ import annotations

from crazy_safegil.dataset.store import DatasetWriter
from crazy_safegil.teleop.offthread import CallQueue, no_pause


class Recorder:
    def __init__(self, writer: DatasetWriter, pause=no_pause):
        """pause: waits while the loop is awake (offthread.IdleWindow.pause): before each call and
        between the pieces of an episode's commit."""
        self.writer = writer
        self._pause = pause
        self._next_index = writer.num_episodes
        self._calls = CallQueue("dataset-recorder", pause)

    def begin_episode(self, scene: str, pilot: str, seed: int, guided: bool, dmax: float) -> int:
        self._calls.put(self.writer.begin_episode, scene, pilot, seed, guided, dmax)
        return self._next_index

    def add_frame(self, **values) -> None:
        self._calls.put(self.writer.add_frame, **values)

    def end_episode(self, outcome: str, status: str = "complete", **gaps) -> int:
        """gaps: DatasetWriter.end_episode's telemetry_missed and telemetry_longest_gap_s."""
        self._calls.put(self.writer.end_episode, outcome, status, pause=self._pause, **gaps)
        index, self._next_index = self._next_index, self._next_index + 1
        return index

    def discard_episode(self) -> None:
        self._calls.put(self.writer.discard_episode)

    def drain(self, timeout_s: float = 60.0) -> None:
        """Wait until every queued call has run (the writer can then be closed); raise its error."""
        self._calls.drain(timeout_s)
