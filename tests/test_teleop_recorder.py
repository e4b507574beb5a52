"""The recorder thread writes what the loop queued, in order, and hands a writer error back."""
from __future__ import annotations

import os
import sys
import threading
import time

import pytest
from test_dataset import frame

from crazy_safegil.dataset import store
from crazy_safegil.dataset.store import DatasetWriter
from crazy_safegil.teleop.recorder import Recorder


def test_queued_episodes_are_written_as_a_direct_writer_would(tmp_path):
    writer = DatasetWriter(tmp_path / "ds")
    rec = Recorder(writer)
    indices = []
    for e, frames in enumerate((30, 0, 12)):
        indices.append(rec.begin_episode("w22", "scripted", e, True, 0.3))
        for k in range(frames):
            rec.add_frame(**frame(k))
        if frames:
            rec.end_episode("goal")
        else:
            rec.discard_episode()
    rec.drain()
    writer.close()
    assert indices == [0, 1, 1]                  # a discarded episode frees its index, as in the writer
    eps = store.read_episodes(tmp_path / "ds")
    assert [e["length"] for e in eps] == [30, 12] and [e["seed"] for e in eps] == [0, 2]


def test_a_writer_error_reaches_the_loop(tmp_path):
    rec = Recorder(DatasetWriter(tmp_path / "ds"))
    rec.add_frame(**frame(0))                    # no episode begun: the writer raises on its thread
    with pytest.raises(RuntimeError, match="begin_episode"):
        rec.drain()


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="per-thread niceness is Linux's")
def test_background_threads_run_below_the_loop_and_rerun_inherits_it(tmp_path):
    """The recorder's and the view's threads, and rerun's own writer threads opened from the view's
    thread, are niced BACKGROUND_NICE above the loop's thread; the loop's own priority is untouched."""
    from crazy_safegil.course.scene import load_scene
    from crazy_safegil.teleop.offthread import BACKGROUND_NICE, CallQueue
    from crazy_safegil.teleop.rerun_view import FlightView

    def nice_of(tid: int) -> int:
        return int(open(f"/proc/self/task/{tid}/stat").read().rsplit(")", 1)[1].split()[16])

    own = os.getpriority(os.PRIO_PROCESS, threading.get_native_id())
    q = CallQueue("probe")
    assert q.call(lambda: os.getpriority(os.PRIO_PROCESS, threading.get_native_id())) == min(own + BACKGROUND_NICE, 19)
    with pytest.raises(ZeroDivisionError):
        q.call(lambda: 1 / 0)
    q.drain()
    def threads() -> dict[int, str]:
        out = {}
        for t in os.listdir("/proc/self/task"):
            try:
                out[int(t)] = open(f"/proc/self/task/{t}/comm").read().strip()
            except FileNotFoundError:        # a thread that ended since the listing (another test's)
                pass
        return out

    before = threads()                       # other tests' rerun streams may still be alive
    view = FlightView(load_scene("w22"), tmp_path / "f.rrd")
    try:
        writers = [tid for tid, name in threads().items()
                   if tid not in before and name.startswith(("file_writer", "ChunkBatcher"))]
        assert writers and all(nice_of(tid) == min(own + BACKGROUND_NICE, 19) for tid in writers)
    finally:
        view.close()
    assert os.getpriority(os.PRIO_PROCESS, threading.get_native_id()) == own


def test_idle_window_lets_background_work_start_only_while_the_loop_sleeps():
    from crazy_safegil.teleop.offthread import GUARD_S, MAX_PAUSE_S, IdleWindow

    window = IdleWindow()
    t = time.perf_counter()
    window.pause()                                   # open until the loop first reports
    assert time.perf_counter() - t < MAX_PAUSE_S / 2
    window.awake()                                   # the loop runs a step
    started = []
    worker = threading.Thread(target=lambda: (window.pause(), started.append(time.perf_counter())))
    worker.start()
    time.sleep(0.02)
    assert not started                               # waits while the loop is awake
    slept = time.perf_counter()
    window.sleeping_until(slept + 1.0)
    worker.join(1.0)
    assert started and started[0] >= slept           # and starts once it sleeps
    # Too close to the loop's wake-up for a new piece: wait, but never for longer than MAX_PAUSE_S.
    window.sleeping_until(time.perf_counter() + GUARD_S / 2)
    t = time.perf_counter()
    window.pause()
    assert MAX_PAUSE_S * 0.9 <= time.perf_counter() - t < 1.0
    window.release()                                 # the session is over: no more waiting
    t = time.perf_counter()
    window.pause()
    assert time.perf_counter() - t < MAX_PAUSE_S / 2


def test_the_recorder_and_the_view_pause_between_the_pieces_of_an_episode(tmp_path):
    """An episode's commit and its rerun send are cut into pieces, each preceded by a pause() (the
    loop's IdleWindow): counted here, a call's own pause included."""
    from crazy_safegil.course.scene import load_scene
    from crazy_safegil.dataset import schema
    from crazy_safegil.teleop.rerun_view import FlightView

    pauses = []
    rec = Recorder(DatasetWriter(tmp_path / "ds"), pause=lambda: pauses.append("writer"))
    rec.begin_episode("w22", "scripted", 0, True, 0.3)
    for k in range(20):
        rec.add_frame(**frame(k))
    rec.end_episode("goal")
    rec.drain()
    rec.writer.close()
    # begin + 20 frames + end, and inside the commit at least one pause per column and statistic
    assert pauses.count("writer") >= 22 + 2 * len(schema.FEATURES)
    view = FlightView(load_scene("w22"), tmp_path / "f.rrd")
    view.pause = lambda: pauses.append("view")
    for k in range(20):
        view.log_step(0, k, k / 100, (0.1 * k, 0.0, 0.5), 0.0, [1000.0] * 8, series={"guidance/value_m": 0.3})
    view.close()
    assert pauses.count("view") >= 8
