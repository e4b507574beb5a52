"""Calls run in order on a thread of their own, so the 100 Hz loop only queues them.

The loop's slow neighbours (the dataset writer, teleop/recorder.py; the rerun view's episode
sends, teleop/rerun_view.py) each get one: `put(fn, *args)` queues a call and returns at once,
the thread runs the calls in the order queued. An error is not lost: the thread stops running
calls, and the next `put` (or `drain`) raises it on the caller's thread.

Whatever a queued call reads must not change after it is queued: hand it objects the loop no
longer touches (a finished episode's lists), or copies.
"""
from __future__ import annotations

import os
import queue
import sys
import threading

_STOP = object()

# The niceness these threads run at, above the loop's (Linux: per thread). On 2 busy cores an episode's
# commit and the view's send were runnable beside the loop for 50-100 ms each; at equal weight the
# loop woke from its sleep behind them, sometimes 5 ms late. Raising one's own niceness needs no
# privilege.
BACKGROUND_NICE = 10


def _lower_own_priority() -> None:
    if sys.platform.startswith("linux"):          # elsewhere PRIO_PROCESS would lower the whole process
        try:
            os.setpriority(os.PRIO_PROCESS, threading.get_native_id(), BACKGROUND_NICE)
        except OSError:                          # a sandbox that forbids it: run at the loop's priority
            pass


class CallQueue:
    def __init__(self, name: str):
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
                fn(*args, **kwargs)
            except BaseException as exc:  # noqa: BLE001 - handed to the caller's thread
                self._error = exc
