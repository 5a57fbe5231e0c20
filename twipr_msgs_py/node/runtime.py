"""Executors and `main()`: spin the nodes until shutdown, flush, exit codes."""

from __future__ import annotations

import os
import time
from collections.abc import Callable, Sequence
from typing import Any

import rclpy
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node

from twipr_msgs_py.jit import prepare as prepare_kernels
from twipr_msgs_py.node.graph_node import GraphNode
from twipr_msgs_py.signals import on_stop_signals, restore_signals
from twipr_msgs_py.start_gate import wait_for_start

EXECUTORS = ("events", "single")
SHUTDOWN_ACK_TIMEOUT = 5.0  # [s] wall time a stopping node waits for its readers' acks (a
# reliable writer repairs a lost sample only after its next heartbeat: Fast DDS sends one
# every 3 s by default, so 2 s could end before the repair of a busy reader's tail)


def make_executor(kind: str | None = None, context: Any = None) -> Any:
    """'events' (rclpy.experimental.EventsExecutor, default) or 'single'.

    The default can be changed with the environment variable TWIPR_EXECUTOR.
    """
    kind = kind or os.environ.get("TWIPR_EXECUTOR", "events")
    if kind == "events":
        from rclpy.experimental import EventsExecutor

        return EventsExecutor(context=context)
    if kind == "single":
        return SingleThreadedExecutor(context=context)
    raise ValueError(f"executor must be one of {EXECUTORS}, got {kind!r}")


def spin_nodes(nodes: Sequence[Node], executor: Any, context: Any = None) -> None:
    """Spin `nodes` on `executor` until the context shuts down (SIGINT, SIGTERM, SIGHUP:
    `twipr_msgs_py.signals.STOP_SIGNALS`; or done).

    The executor runs in C++ (`spin_until_future_complete` on a future that the
    context's shutdown completes, in slices of 0.1 s), so no Python runs between events.
    The signal handlers run inside the next Python callback and complete the future
    too; the loop then shuts the context down from this thread (shutting down from
    another thread deadlocks the EventsExecutor).
    """
    import threading

    from rclpy.task import Future

    ctx = context if context is not None else rclpy.get_default_context()
    for n in nodes:
        executor.add_node(n)
    stop: list[int] = []
    shut_down = Future()
    ctx.on_shutdown(lambda: shut_down.set_result(True))

    def on_signal(signum: int, frame: Any) -> None:
        # runs between two bytecodes of whatever callback is running; completing the
        # future ends the C++ slice even when events never let it idle
        stop.append(signum)
        if not shut_down.done():
            shut_down.set_result(False)

    old = {}
    if threading.current_thread() is threading.main_thread():
        old = on_stop_signals(on_signal)
    try:
        while ctx.ok() and not stop:
            executor.spin_until_future_complete(shut_down, timeout_sec=0.1)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        restore_signals(old)
        deadline = time.monotonic() + SHUTDOWN_ACK_TIMEOUT
        for n in nodes:
            if isinstance(n, GraphNode):
                n.flush(deadline)
        ctx.try_shutdown()


def run_node(factory: Callable[[], Node], args: Sequence[str] | None = None,
             kernels: bool = True) -> int:
    """Jazzy main(): init, build the node, spin, clean up. Exit code 0 on a stop signal,
    2 if the node refused to start (a run config other than the plant's host's).

    `kernels`: the node calls compiled kernels, so numba is started (`jit.prepare`) while
    the process waits at its start gate (`wait_for_start`), before it joins the domain."""
    from rclpy.signals import SignalHandlerOptions

    if kernels:
        prepare_kernels()
    wait_for_start()
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    node = None
    try:
        node = factory()
        spin_nodes([node], make_executor())
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return 2 if getattr(node, "refused", None) else 0


def steady_ns() -> int:
    """Steady (monotonic) wall clock [ns]."""
    return time.monotonic_ns()
