"""One writer per dataset folder: an exclusive lock on DIR/.lock, held while the folder is written.

Two `fly --append` runs on one folder would each keep their own episode table and the last to
write it would drop the other's episodes; a `data check --recover` beside a live recording would
turn its journal into an "interrupted" episode. So every writer of a folder (DatasetWriter,
recover()) holds this lock, and the second one gets one line naming the holder instead. The choice
for a second pilot app on the same dataset: it is refused before it connects to a drone, and the
first one's data is untouched. flock: released by the kernel when the process dies, so a killed
recording never leaves a stale lock (the file itself stays, empty of meaning). The lock file is
opened without following a link (O_NOFOLLOW): a `.lock` planted as a symbolic link is refused,
where O_CREAT alone would write "process PID" into whatever file the link names.
"""
from __future__ import annotations

import fcntl
import os
from pathlib import Path

from crazy_safegil.errors import UserError
from crazy_safegil.files import open_nofollow

LOCK_FILE = ".lock"


class FolderBusy(UserError):
    """Another writer holds the folder."""


class FolderLock:
    def __init__(self, root: str | Path):
        self.root = Path(root)
        self.root.mkdir(parents=True, exist_ok=True)
        path = self.root / LOCK_FILE
        self._fd = open_nofollow(path, os.O_RDWR | os.O_CREAT, what="dataset lock")
        try:
            fcntl.flock(self._fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = os.pread(self._fd, 64, 0).decode(errors="replace").strip() or "another writer"
            os.close(self._fd)
            self._fd = None
            raise FolderBusy(f"{self.root} is being written by {holder}; wait for it to finish, "
                            f"or record into another --out") from None
        os.ftruncate(self._fd, 0)
        os.pwrite(self._fd, f"process {os.getpid()}\n".encode(), 0)

    def release(self) -> None:
        if self._fd is not None:
            os.close(self._fd)          # closing drops the flock
            self._fd = None

    def __enter__(self) -> "FolderLock":
        return self

    def __exit__(self, *exc) -> None:
        self.release()
