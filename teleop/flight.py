"""Opening a cflib link the safe way: under a timeout, with one clear error.

`SyncCrazyflie.open_link()` waits forever on a link that never answers (a drone
that is off, a wrong address), so every connect of the app, the demo and the
tests goes through `connect()`.
"""
from __future__ import annotations

import logging
import threading
from pathlib import Path

from cflib.crazyflie import Crazyflie
from cflib.crazyflie.syncCrazyflie import SyncCrazyflie

CONNECT_TIMEOUT_S = 15.0
# cflib caches log/param TOCs by CRC here, like the Crazyflie PC client does in its own folder.
TOC_CACHE_DIR = Path.home() / ".cache" / "crazy_safegil" / "toc"


class LinkError(RuntimeError):
    """The Crazyflie could not be reached, or stopped answering."""


def connect(uri: str, timeout_s: float = CONNECT_TIMEOUT_S,
            cache_dir: str | Path | None = TOC_CACHE_DIR) -> SyncCrazyflie:
    """Open a cflib link (TOCs downloaded or read from the cache) or raise LinkError."""
    if cache_dir is not None:
        Path(cache_dir).mkdir(parents=True, exist_ok=True)
    scf = SyncCrazyflie(uri, cf=Crazyflie(rw_cache=None if cache_dir is None else str(cache_dir)))
    failure: list[BaseException] = []

    def target():
        try:
            scf.open_link()
        except BaseException as exc:  # noqa: BLE001 - reported below
            failure.append(exc)

    # cflib logs a refused link as a warning carrying the driver's traceback text; the LinkError
    # below says it in one line.
    cflib_log = logging.getLogger("cflib.crazyflie")
    level = cflib_log.level
    cflib_log.setLevel(logging.ERROR)
    t = threading.Thread(target=target, name="cf-connect", daemon=True)
    try:
        t.start()
        t.join(timeout_s)
    finally:
        cflib_log.setLevel(level)
    if t.is_alive():
        scf.cf.close_link()
        raise LinkError(f"no answer from {uri} within {timeout_s:.0f} s: is the Crazyflie on and in range?")
    if failure:
        first_line = str(failure[0]).strip().splitlines()
        raise LinkError(f"could not connect to {uri}: {first_line[-1] if first_line else failure[0]!r}")
    return scf
