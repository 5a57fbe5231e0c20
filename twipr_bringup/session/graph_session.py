"""One run of the node graph driven from this process: `GraphSession`.

`GraphSession(args)` starts `twipr-bringup ARGS` in its own process group (it gets
SIGTERM if this process dies, `twipr_bringup.processes`), a private rclpy Context with a
`GoalClient` on it (goals, /plan, /odom and the ground truth), a `PushClient` and the
/twipr/reset call on demand, and stops it all: the clients, the Context, then SIGINT to
bringup (it stops its nodes in order, the recorder last) and SIGKILL to its group if it
hangs, then SIGKILL to the groups of the nodes it announced. The demo,
`twipr-scenario --graph` and the bench's graph rows run the graph through it; the bench
observes on a Context of its own (`clients=False`) and reads bringup's output as it
comes (`capture=True`: `lines`, `pids()`).
"""

from __future__ import annotations

import contextlib
import math
import os
import signal
import subprocess
import sys
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from types import TracebackType
from typing import IO, TYPE_CHECKING, Any

from twipr_bringup.processes import (
    LineCollector,
    signal_group,
    start_group,
    started_pids,
    stop_group,
)

if TYPE_CHECKING:  # imported on use: the clients bring rclpy
    from twipr_bringup.tools.goal import GoalClient
    from twipr_bringup.tools.push import PushClient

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
    domain : ROS_DOMAIN_ID of bringup and of the clients' Context (None: this process's).
    env : more environment variables for bringup (over this process's).
    capture : read bringup's output (text) line by line into `lines` (instead of `log`).
    clients : False: no Context and no goal client (a caller that observes on its own).
    prefix : a command bringup runs under (e.g. `twipr_bringup.launch.netns.Host.argv()`:
        inside a network namespace); it must exec bringup, not fork it.

    Use as a context manager, or `start()` and `stop()`.
    """

    def __init__(self, args: Sequence[str], *, name: str = "twipr_session",
                 log: Path | None = None, stop_timeout: float = 40.0,
                 domain: int | None = None, env: Mapping[str, str] | None = None,
                 capture: bool = False, clients: bool = True,
                 prefix: Sequence[str] = ()) -> None:
        self.argv = [*prefix, *BRINGUP, *args]
        self.name = name
        self.log = log
        self.stop_timeout = stop_timeout
        self.domain = domain
        self.env = dict(env or {})
        if domain is not None:
            self.env["ROS_DOMAIN_ID"] = str(domain)
        self.capture = capture
        self.clients = clients
        self.proc: subprocess.Popen[Any] | None = None
        self.collected: LineCollector | None = None
        self.t_start = math.nan  # time.monotonic() when bringup was started [s]
        self.context: Any = None
        self.goal: GoalClient | None = None
        self._pusher: PushClient | None = None
        self._log_file: IO[bytes] | None = None
        self.returncode: int | None = None

    def start(self) -> GraphSession:
        """Start bringup, then the goal client on a fresh Context (stops what started if
        a step fails). Raises OSError if bringup cannot be started."""
        if self.proc is not None:
            raise RuntimeError("GraphSession.start() called twice")
        try:
            popen: dict[str, Any] = {}
            if self.env:
                popen["env"] = {**os.environ, **self.env}
            if self.capture:
                popen.update(stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                             stderr=subprocess.STDOUT, text=True, errors="replace")
            elif self.log is not None:
                self._log_file = self.log.open("wb")
                popen.update(stdout=self._log_file, stderr=subprocess.STDOUT)
            self.t_start = time.monotonic()
            self.proc = start_group(self.argv, **popen)
            if self.capture:
                self.collected = LineCollector(self.proc)
            if self.clients:
                import rclpy
                from rclpy.signals import SignalHandlerOptions

                from twipr_bringup.tools.goal import GoalClient

                self.context = rclpy.Context()
                rclpy.init(context=self.context, domain_id=self.domain,
                           signal_handler_options=SignalHandlerOptions.NO)
                self.goal = GoalClient(context=self.context, name=self.name)
        except BaseException:
            self.stop()
            raise
        return self

    @property
    def lines(self) -> list[str]:
        """Bringup's output lines so far (`capture`; else empty)."""
        return [] if self.collected is None else self.collected.lines

    @property
    def output(self) -> str:
        """Bringup's output so far, one string (`capture`; else empty)."""
        return "\n".join(self.lines)

    def pids(self) -> list[int]:
        """Bringup's pid and those of the nodes it announced (`capture`), e.g. for CPU
        accounting; each leads a process group of its own."""
        if self.proc is None:
            return []
        return [self.proc.pid, *started_pids(self.lines)]

    @property
    def client(self) -> GoalClient:
        """The goal client (after `start`)."""
        if self.goal is None:
            raise RuntimeError("GraphSession not started")
        return self.goal

    def pusher(self) -> PushClient:
        """The push client on the session's Context, made on first use."""
        if self._pusher is None:
            from twipr_bringup.tools.push import PushClient

            self._pusher = PushClient(context=self.context, name=f"{self.name}_push")
        return self._pusher

    def close_pusher(self) -> None:
        """Destroy the push client (a later `pusher()` makes a new one)."""
        if self._pusher is not None:
            self._pusher.destroy()
            self._pusher = None

    def reset(self, timeout: float = 10.0) -> tuple[int, str]:
        """Call /twipr/reset (`twipr_bringup.tools.reset.reset`): (exit code, message)."""
        from twipr_bringup.tools.reset import reset

        return reset(self.client.node, timeout, executor=self.client.executor)

    def stop(self) -> int | None:
        """Destroy the clients and the Context, then stop bringup: SIGINT, SIGKILL to its
        group after `stop_timeout`, and SIGKILL to the groups of the nodes it announced
        (`capture`). Returns bringup's exit code (also `returncode`). Safe to call twice
        and after a failed `start`."""
        self._close_clients()
        if self.proc is not None and self.returncode is None:
            self.returncode = stop_group(
                self.proc, ((signal.SIGINT, self.stop_timeout), (signal.SIGKILL, 5.0)))
        self._release()
        return self.returncode

    def kill(self) -> int | None:
        """SIGKILL bringup's group and its nodes' groups at once (e.g. at exit). Returns
        bringup's exit code."""
        self._close_clients()
        if self.proc is not None and self.returncode is None:
            self.returncode = stop_group(self.proc, ((signal.SIGKILL, 5.0),))
        self._release()
        return self.returncode

    def _close_clients(self) -> None:
        self.close_pusher()
        if self.goal is not None:
            self.goal.destroy()
            self.goal = None
        if self.context is not None:
            import rclpy

            rclpy.try_shutdown(context=self.context)
            self.context = None

    def _release(self) -> None:
        """After bringup exited: SIGKILL what is left of its nodes, close its output."""
        if self.proc is not None:
            for pid in started_pids(self.lines):
                signal_group(pid, signal.SIGKILL)
        if self.collected is not None and self.collected.join():
            with contextlib.suppress(OSError):
                if self.proc is not None and self.proc.stdout is not None:
                    self.proc.stdout.close()
        if self._log_file is not None:
            self._log_file.close()
            self._log_file = None

    def __enter__(self) -> GraphSession:
        return self.start()

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.stop()
