"""The signals that stop a process of the project, all through the same orderly stop.

SIGINT (Ctrl-C), SIGTERM (a supervisor, `kill`) and SIGHUP (the terminal went away) each
run the process's one stop handler: bringup stops its children in order, a node flushes
and reports what it published, the recorder finishes its bag. No rclpy here (the
supervisor is ROS-free).
"""

from __future__ import annotations

import signal
from collections.abc import Callable
from typing import Any

__all__ = ["STOP_SIGNALS", "on_stop_signals", "restore_signals"]

STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)


def on_stop_signals(handler: Callable[[int, Any], None]) -> dict[int, Any]:
    """Install `handler(signum, frame)` for every stop signal (main thread only); returns
    the previous handlers, for `restore_signals`."""
    return {sig: signal.signal(sig, handler) for sig in STOP_SIGNALS}


def restore_signals(old: dict[int, Any]) -> None:
    """Put back the handlers `on_stop_signals` replaced."""
    for sig, handler in old.items():
        signal.signal(sig, handler)
