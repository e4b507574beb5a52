"""Opening a cflib link the safe way: under a timeout, with one clear error.

`SyncCrazyflie.open_link()` waits forever on a link that never answers (a drone
that is off, a wrong address), so every connect of the app, the demo and the
tests goes through `connect()`.
"""
from __future__ import annotations

import logging
import threading
from pathlib import Path
from urllib.parse import urlsplit

from cflib.crazyflie import Crazyflie
from cflib.crazyflie.syncCrazyflie import SyncCrazyflie

CONNECT_TIMEOUT_S = 15.0
# cflib caches log/param TOCs by CRC here, like the Crazyflie PC client does in its own folder.
TOC_CACHE_DIR = Path.home() / ".cache" / "crazy_safegil" / "toc"


class LinkError(RuntimeError):
    """The Crazyflie could not be reached, or stopped answering."""


class _SendLock:
    """cflib's Crazyflie._send_lock, knowing which thread holds it."""

    def __init__(self):
        self._lock = threading.Lock()
        self.owner: int | None = None

    def acquire(self) -> None:
        self._lock.acquire()
        self.owner = threading.get_ident()

    def release(self) -> None:
        self.owner = None
        self._lock.release()


class _Crazyflie(Crazyflie):
    """cflib's Crazyflie.send_packet acquires its send lock and releases it without try/finally: a
    link whose send raised (the simulated firmware failing in a lockstep step) kept it held, and the
    landing's next setpoint, the ping thread and close_link then waited on it for ever, deaf to SIGTERM.
    Here the error still reaches the caller, with the lock released."""

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self._send_lock = _SendLock()

    def send_packet(self, pk, *args, **kwargs):
        try:
            super().send_packet(pk, *args, **kwargs)
        except BaseException:
            if self._send_lock.owner == threading.get_ident():
                self._send_lock.release()
            raise


# The USB ids of cflib's installation guide ("USB permissions"): Crazyradio 1915:7777, Crazyflie 0483:5740.
UDEV = ("on Linux, if it is plugged in, your user may not open it: add Bitcraze's udev rules (cflib's install docs, "
        "'USB permissions': 1915:7777 and 0483:5740, GROUP=\"plugdev\") and plug it in again")
NO_CRAZYRADIO = f"no Crazyradio found: plug in a Crazyradio (PA / 2.0); {UDEV}"


def advice(uri: str, message: str) -> str | None:
    """What to do about a link cflib could not open, from its message (`fly` and `flash` alike);
    None when there is nothing better to say than cflib's own words."""
    m = message.lower()
    denied = "access denied" in m or "insufficient permissions" in m
    if uri.startswith("radio://") and ("cannot find a crazyradio" in m or "no backend available" in m or denied):
        return NO_CRAZYRADIO
    if uri.startswith("usb://") and ("could not open" in m or "cannot find a crazyflie" in m or denied):
        return f"no Crazyflie on {uri}: connect it with a USB cable and switch it on; {UDEV}"
    if uri.startswith("udp://") and ("refused" in m or "no answer" in m):
        port = urlsplit(uri).port
        return f"no simulator on port {port}: start one with `safegil sim --udp {port}`"
    return None


def connect(uri: str, timeout_s: float = CONNECT_TIMEOUT_S,
            cache_dir: str | Path | None = TOC_CACHE_DIR) -> SyncCrazyflie:
    """Open a cflib link (TOCs downloaded or read from the cache) or raise LinkError."""
    if cache_dir is not None:
        Path(cache_dir).mkdir(parents=True, exist_ok=True)
    scf = SyncCrazyflie(uri, cf=_Crazyflie(rw_cache=None if cache_dir is None else str(cache_dir)))
    failure: list[BaseException] = []

    def target():
        try:
            scf.open_link()
        except BaseException as exc:  # noqa: BLE001 - reported below
            failure.append(exc)

    # cflib logs a refused link as a warning or an error carrying the driver's traceback text; the
    # LinkError below says it in one line, with what to do.
    cflib_log = logging.getLogger("cflib.crazyflie")
    level = cflib_log.level
    cflib_log.setLevel(logging.CRITICAL)
    t = threading.Thread(target=target, name="cf-connect", daemon=True)
    try:
        t.start()
        t.join(timeout_s)
    finally:
        cflib_log.setLevel(level)
    if t.is_alive():
        scf.cf.close_link()
        raise LinkError(f"no answer from {uri} within {timeout_s:.0f} s: "
                        f"{advice(uri, 'no answer') or 'is the Crazyflie on and in range?'}")
    if failure:
        first_line = str(failure[0]).strip().splitlines()
        said = first_line[-1] if first_line else repr(failure[0])
        hint = advice(uri, said)
        raise LinkError(f"could not connect to {uri}: {hint}" if hint else f"could not connect to {uri}: {said}")
    return scf
