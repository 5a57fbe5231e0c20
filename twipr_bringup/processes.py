"""Child processes in their own process group: start one, signal it, stop it.

Every orchestrator of the project (the supervisor, the demo, `twipr-scenario --graph`,
the bench and its skeleton graph) starts its children with `start_group`: each child
leads a process group of its own (so a signal reaches whatever it started too, and a
Ctrl-C in the terminal reaches only the orchestrator) and, on Linux, gets SIGTERM when
the orchestrator dies (PR_SET_PDEATHSIG), so a killed orchestrator leaves no graph behind.
`stop_group` stops one: each (signal, timeout [s]) step in turn, then SIGKILL to whatever
is left in the group. `LineCollector` reads a child's output line by line, and
`started_pids` finds the children a supervisor announced in it (`started_line`). A leaf
module: no ROS, imports nothing of twipr_bringup.
"""

from __future__ import annotations

import contextlib
import ctypes
import os
import re
import signal
import subprocess
import sys
import threading
from collections.abc import Callable, Sequence
from typing import Any

__all__ = [
    "TERM_THEN_KILL",
    "LineCollector",
    "pdeathsig_hook",
    "signal_group",
    "start_group",
    "started_line",
    "started_pids",
    "stop_group",
]

_PR_SET_PDEATHSIG = 1
_LIBC: ctypes.CDLL | None = None

# the default stop: SIGTERM, 3 s to exit, then SIGKILL (5 s to be reaped)
TERM_THEN_KILL: tuple[tuple[signal.Signals, float], ...] = (
    (signal.SIGTERM, 3.0), (signal.SIGKILL, 5.0))


def _set_pdeathsig() -> None:  # in the child between fork and exec: only prctl
    if _LIBC is not None:
        _LIBC.prctl(_PR_SET_PDEATHSIG, int(signal.SIGTERM), 0, 0, 0)


def pdeathsig_hook() -> Callable[[], None] | None:
    """The pre-exec hook that makes a child get SIGTERM when its parent dies (Linux), or
    None where there is no prctl. Loads libc in the parent, before any fork."""
    global _LIBC
    if _LIBC is None and sys.platform.startswith("linux"):
        with contextlib.suppress(OSError):
            _LIBC = ctypes.CDLL(None, use_errno=True)
    return _set_pdeathsig if _LIBC is not None else None


def start_group(argv: Sequence[str], **popen: Any) -> subprocess.Popen[Any]:
    """`subprocess.Popen(argv, **popen)` leading a new process group, with SIGTERM on the
    parent's death (`pdeathsig_hook`). Raises OSError as Popen does."""
    return subprocess.Popen(list(argv), process_group=0, preexec_fn=pdeathsig_hook(),
                            **popen)


def signal_group(proc: subprocess.Popen[Any] | int, sig: int) -> None:
    """Send `sig` to the process group led by `proc` (a Popen or a pid); nothing if it is
    gone. Without the right to signal the group, signal the process alone."""
    pid = proc if isinstance(proc, int) else proc.pid
    if not isinstance(proc, int) and proc.poll() is not None:
        return
    try:
        os.killpg(pid, sig)
    except ProcessLookupError:
        pass
    except PermissionError:
        with contextlib.suppress(ProcessLookupError):
            os.kill(pid, sig)


def stop_group(proc: subprocess.Popen[Any],
               steps: Sequence[tuple[int, float]] = TERM_THEN_KILL) -> int | None:
    """Stop the child `proc` and its process group: for each (signal, timeout [s]) of
    `steps`, signal the group and wait up to timeout for `proc` to exit; then SIGKILL
    what is left in the group (grandchildren that outlived it). Returns the exit code
    (negative: the signal that ended it), None if it still had not exited."""
    for sig, timeout in steps:
        if proc.poll() is not None:
            break
        signal_group(proc, sig)
        with contextlib.suppress(subprocess.TimeoutExpired):
            proc.wait(timeout=timeout)
    with contextlib.suppress(ProcessLookupError, PermissionError):
        os.killpg(proc.pid, signal.SIGKILL)  # whatever the child left in its group
    return proc.poll()


def started_line(pid: int, label: str) -> str:
    """What a supervisor logs when it started a child (as `ros2 launch` does)."""
    return f"process started with pid [{pid}]: {label}"


_STARTED = re.compile(r"process started with pid \[(\d+)\]: (\S+)")


def started_pids(lines: Sequence[str]) -> list[int]:
    """The pids of the children `started_line` announced in `lines`, in order."""
    return [int(m.group(1)) for ln in list(lines) if (m := _STARTED.search(ln))]


class LineCollector:
    """The merged stdout/stderr of a child process, line by line, read in a daemon thread
    (so the child never blocks on a full pipe). `lines` grows while it runs."""

    def __init__(self, proc: subprocess.Popen[Any]) -> None:
        self.proc = proc
        self.lines: list[str] = []
        self._thread = threading.Thread(target=self._read, daemon=True)
        self._thread.start()

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            self.lines.append(line.rstrip("\n"))

    @property
    def output(self) -> str:
        return "\n".join(self.lines)

    def join(self, timeout: float = 5.0) -> bool:
        """Wait until the child closed its output; True if it did."""
        self._thread.join(timeout=timeout)
        return not self._thread.is_alive()
