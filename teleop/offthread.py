"""Calls run in order on a thread of their own, so the 100 Hz loop only queues them.

The loop's slow neighbours (the dataset writer, teleop/recorder.py; the rerun view's episode
sends, teleop/rerun_view.py) each get one: `put(fn, *args)` queues a call and returns at once,
the thread runs the calls in the order queued. An error is not lost: the thread stops running
calls, and the next `put` (or `drain`) raises it on the caller's thread.

Whatever a queued call reads must not change after it is queued: hand it objects the loop no
longer touches (a finished episode's lists), or copies.

The threads share the loop's interpreter, and so its GIL. An episode change gives them 50-100 ms
of work at once; a thread that held the GIL when the loop woke (in a C call, or descheduled by
the OS on 2 busy cores) woke it up to 8 ms late. So they work while the loop sleeps: the loop
tells its `IdleWindow` when it goes to sleep and when it wakes, and the threads call its
`pause()` before each call and between the pieces of a long one (a dataset column, a rerun
entity: each at most about a millisecond), which waits while the loop is awake or about to be.
"""
from __future__ import annotations

import math
import os
import queue
import sys
import threading
import time

_STOP = object()

# The piece of work that may still start before the loop's deadline: the longest piece between
# two pause() calls holds the GIL about 1.3 ms (a rerun column batch of an episode's ToF rays).
GUARD_S = 0.002
# A loop that never sleeps again (stuck, or gone) must not stop the threads for ever.
MAX_PAUSE_S = 0.05


class IdleWindow:
    """When the loop's thread sleeps, so that other threads can keep their GIL-holding work to then.
    Open (no waiting) until the loop first reports; `release()` opens it for good."""

    def __init__(self):
        self._cond = threading.Condition()
        self._until = math.inf          # perf_counter() s up to which work may start

    def sleeping_until(self, wake_s: float) -> None:
        """The loop sleeps until wake_s (perf_counter s)."""
        with self._cond:
            self._until = wake_s - GUARD_S
            self._cond.notify_all()

    def awake(self) -> None:
        """The loop runs a step: no new piece of work may start."""
        self._until = -math.inf

    def release(self) -> None:
        """The loop is done: work freely."""
        with self._cond:
            self._until = math.inf
            self._cond.notify_all()

    def pause(self) -> None:
        """Wait (at most MAX_PAUSE_S) until the loop sleeps with time to spare."""
        if time.perf_counter() < self._until:
            return
        give_up = time.perf_counter() + MAX_PAUSE_S
        with self._cond:
            while time.perf_counter() >= self._until:
                left = give_up - time.perf_counter()
                if left <= 0:
                    return
                self._cond.wait(left)


def no_pause() -> None:
    pass


# The niceness these threads run at, above the loop's (Linux: per thread; raising one's own needs no
# privilege). The CPU they and rerun's own threads use at an episode change (50-100 ms on 2 cores
# shared with the simulator) then yields to the loop. Alone it did not end the late wake-ups; the
# IdleWindow did, and with it these threads no longer hold the GIL when the loop wakes.
BACKGROUND_NICE = 10


def _lower_own_priority() -> None:
    if sys.platform.startswith("linux"):          # elsewhere PRIO_PROCESS would lower the whole process
        try:
            os.setpriority(os.PRIO_PROCESS, threading.get_native_id(), BACKGROUND_NICE)
        except OSError:                          # a sandbox that forbids it: run at the loop's priority
            pass


class CallQueue:
    def __init__(self, name: str, pause=no_pause):
        """pause: called before each call (IdleWindow.pause, to run only while the loop sleeps)."""
        self._pause = pause
        self._queue: queue.SimpleQueue = queue.SimpleQueue()
        self._error: BaseException | None = None
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)
        self._thread.start()

    def put(self, fn, *args, **kwargs) -> None:
        """Queue fn(*args, **kwargs); first raise the error of an earlier call, if there was one."""
        self.raise_error()
        self._queue.put((fn, args, kwargs))

    def call(self, fn, *args, timeout_s: float = 60.0, **kwargs):
        """Run fn(*args, **kwargs) on the thread after what is queued, wait for it and return its
        result (its error raised here): for what must be made on the thread, such as objects whose
        own threads should inherit its priority."""
        done = threading.Event()
        out: dict = {}

        def run():
            try:
                out["value"] = fn(*args, **kwargs)
            except BaseException as exc:  # noqa: BLE001 - raised on the caller's thread below
                out["error"] = exc
            finally:
                done.set()
        self.put(run)
        if not done.wait(timeout_s):
            raise RuntimeError(f"the {self._thread.name} thread did not answer within {timeout_s:.0f} s")
        if "error" in out:
            raise out["error"]
        return out.get("value")

    def drain(self, timeout_s: float = 60.0) -> None:
        """Wait until every queued call has run (the thread then ends); raise a call's error."""
        if self._thread.is_alive():
            self._queue.put(_STOP)
            self._thread.join(timeout_s)
            if self._thread.is_alive():
                raise RuntimeError(f"the {self._thread.name} thread did not finish within {timeout_s:.0f} s")
        self.raise_error()

    def raise_error(self) -> None:
        if self._error is not None:
            err, self._error = self._error, None
            raise err

    def _run(self) -> None:
        _lower_own_priority()
        while True:
            item = self._queue.get()
            if item is _STOP:
                return
            if self._error is not None:
                continue                         # after a failure nothing more is run
            fn, args, kwargs = item
            try:
                self._pause()
                fn(*args, **kwargs)
            except BaseException as exc:  # noqa: BLE001 - handed to the caller's thread
                self._error = exc
