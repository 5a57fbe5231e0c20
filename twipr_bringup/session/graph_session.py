"""One run of the node graph driven from this process: `GraphSession`.

`GraphSession(args)` starts `twipr-bringup ARGS` in its own process group (it gets
SIGTERM if this process dies, `twipr_bringup.processes`), a private rclpy Context with a
`GoalClient` on it (goals, /plan, /odom and the ground truth), a `PushClient` and the
/twipr/reset call on demand, and stops it all: the clients, the Context, then SIGINT to
bringup (it stops its nodes in order, the recorder last) and SIGKILL to its group if it
hangs. The demo and `twipr-scenario --graph` run the graph through it.
"""

from __future__ import annotations

import signal
import subprocess
import sys
from collections.abc import Sequence
from pathlib import Path
from types import TracebackType
from typing import IO, Any

from twipr_bringup.processes import start_group, stop_group
from twipr_bringup.tools.goal import GoalClient
from twipr_bringup.tools.push import PushClient
from twipr_bringup.tools.reset import reset

__all__ = ["BRINGUP", "GraphSession"]

BRINGUP = (sys.executable, "-m", "twipr_bringup.launch.bringup")  # twipr-bringup


class GraphSession:
    """twipr-bringup and the clients that drive it, started and stopped together.

    Parameters
    ----------
    args : twipr-bringup's command line, e.g. ``["--clock", "lockstep", "--wait-for-goal"]``.
    name : the goal client's node name (the push client's is ``name + "_push"``).
    log : write bringup's output to this file (None: to this process's stdout/stderr).
    stop_timeout : wall seconds bringup has to stop after SIGINT before SIGKILL [s].

    Use as a context manager, or `start()` and `stop()`.
    """

    def __init__(self, args: Sequence[str], *, name: str = "twipr_session",
                 log: Path | None = None, stop_timeout: float = 40.0) -> None:
        self.argv = [*BRINGUP, *args]
        self.name = name
        self.log = log
        self.stop_timeout = stop_timeout
        self.proc: subprocess.Popen[bytes] | None = None
        self.context: Any = None
        self.goal: GoalClient | None = None
        self._pusher: PushClient | None = None
        self._log_file: IO[bytes] | None = None
        self.returncode: int | None = None

    def start(self) -> GraphSession:
        """Start bringup, then the goal client on a fresh Context (stops what started if
        a step fails). Raises OSError if bringup cannot be started."""
        import rclpy
        from rclpy.signals import SignalHandlerOptions

        if self.proc is not None:
            raise RuntimeError("GraphSession.start() called twice")
        try:
            if self.log is not None:
                self._log_file = self.log.open("wb")
            out = {} if self._log_file is None else {"stdout": self._log_file,
                                                     "stderr": subprocess.STDOUT}
            self.proc = start_group(self.argv, **out)
            self.context = rclpy.Context()
            rclpy.init(context=self.context, signal_handler_options=SignalHandlerOptions.NO)
            self.goal = GoalClient(context=self.context, name=self.name)
        except BaseException:
            self.stop()
            raise
        return self

    @property
    def client(self) -> GoalClient:
        """The goal client (after `start`)."""
        if self.goal is None:
            raise RuntimeError("GraphSession not started")
        return self.goal

    def pusher(self) -> PushClient:
        """The push client on the session's Context, made on first use."""
        if self._pusher is None:
            self._pusher = PushClient(context=self.context, name=f"{self.name}_push")
        return self._pusher

    def close_pusher(self) -> None:
        """Destroy the push client (a later `pusher()` makes a new one)."""
        if self._pusher is not None:
            self._pusher.destroy()
            self._pusher = None

    def reset(self, timeout: float = 10.0) -> tuple[int, str]:
        """Call /twipr/reset (`twipr_bringup.tools.reset.reset`): (exit code, message)."""
        return reset(self.client.node, timeout, executor=self.client.executor)

    def stop(self) -> int | None:
        """Destroy the clients and the Context, then stop bringup: SIGINT, SIGKILL to its
        group after `stop_timeout`. Returns bringup's exit code (also `returncode`).
        Safe to call twice and after a failed `start`."""
        import rclpy

        self.close_pusher()
        if self.goal is not None:
            self.goal.destroy()
            self.goal = None
        if self.context is not None:
            rclpy.try_shutdown(context=self.context)
            self.context = None
        if self.proc is not None and self.returncode is None:
            self.returncode = stop_group(
                self.proc, ((signal.SIGINT, self.stop_timeout), (signal.SIGKILL, 5.0)))
        if self._log_file is not None:
            self._log_file.close()
            self._log_file = None
        return self.returncode

    def __enter__(self) -> GraphSession:
        return self.start()

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.stop()
