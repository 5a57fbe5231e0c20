"""The lock of a bag being recorded: ``DIR/.twipr-recording.lock`` with the writer's pid.

The writer holds an exclusive `fcntl.flock` on the file for as long as it writes the
bag, and the kernel drops it when the process ends, however it ends (SIGKILL too). So a
tool asks the lock, not the pid: a bag whose lock is held is live (`live_writer`), one
whose lock file is left but free was not finished (a killed recorder: twipr-bag-reindex).
"""

from __future__ import annotations

import fcntl
import os
from pathlib import Path

from twipr_msgs_py.errors import TwiprError

__all__ = ["LOCK_FILE", "BagLock", "BagLockedError", "live_writer"]

LOCK_FILE = ".twipr-recording.lock"


class BagLockedError(TwiprError, RuntimeError):
    """The bag folder is being written by a live process."""


def _pid_in(path: Path) -> int | None:
    try:
        return int(path.read_text().strip() or "0") or None
    except (OSError, ValueError):
        return None


def live_writer(bag_dir: str | Path) -> int | None:
    """The pid of the live process writing `bag_dir` (its lock is held), else None."""
    path = Path(bag_dir) / LOCK_FILE
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return None
    try:
        fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)
    except OSError:
        return _pid_in(path) or -1  # held: live (pid unknown if it is still being written)
    else:
        fcntl.flock(fd, fcntl.LOCK_UN)
        return None
    finally:
        os.close(fd)


class BagLock:
    """Hold the lock of `bag_dir` (raises BagLockedError if a live process holds it)."""

    def __init__(self, bag_dir: str | Path) -> None:
        self.path = Path(bag_dir) / LOCK_FILE
        fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            os.close(fd)
            pid = _pid_in(self.path)
            raise BagLockedError(f"{self.path.parent} is being recorded by another process"
                                 + (f" (pid {pid})" if pid else "")) from None
        self._fd: int | None = fd
        try:  # the pid for the message of a tool that finds the lock held
            os.ftruncate(fd, 0)
            os.write(fd, f"{os.getpid()}\n".encode())
        except OSError:  # a full disk: the lock holds without the pid
            pass

    def release(self) -> None:
        """Remove the lock file and drop the lock (idempotent)."""
        if self._fd is None:
            return
        try:
            self.path.unlink(missing_ok=True)
        except OSError:
            pass
        fcntl.flock(self._fd, fcntl.LOCK_UN)
        os.close(self._fd)
        self._fd = None
