"""Take every message that is ready on many raw subscriptions at once, in a thread of its own.

``BatchReceiver(context, handle)``; create the subscriptions with ``raw=True`` and
``callback_group=receiver.group``, `add` them, `start`, and `stop` before anything is
destroyed. ``handle([(key, [bytes, ...]), ...])`` is called from the receive thread once
per wake-up with what each ready subscription held (oldest first per subscription).

An rclpy executor rebuilds its wait set in Python at every ``spin_once`` and runs one
callback per wake-up: across processes that costs a recorder more than the message itself.
Here one wait set holds all the subscriptions plus a guard condition (stop, a subscription
added); after each wake-up every ready subscription is emptied with ``take_message`` in a
loop (a few us per message) and the batches go to ``handle`` in one call. The
subscriptions sit in a callback group (`NotExecuted`) that rclpy's executors leave out of
their wait sets, so the node that owns them can still be spun for its timers and its
other subscriptions.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Hashable
from contextlib import ExitStack
from typing import Any

from rclpy.callback_groups import CallbackGroup
from rclpy.guard_condition import GuardCondition
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy

WAIT_NS = 100_000_000  # [ns] longest wait before the thread looks at `stop` again
SETTLE = 0.004  # [s] pause after a wake-up that took few messages (more per wake-up)
SETTLE_BELOW = 256  # messages: a wake-up taking fewer is followed by the pause

Batches = list[tuple[Any, list[bytes]]]


class NotExecuted(CallbackGroup):
    """A callback group that no rclpy executor runs: ``can_execute`` is False, so the
    executors leave its entities out of their wait sets (a `BatchReceiver` takes them)."""

    def can_execute(self, entity: Any) -> bool:
        return False

    def beginning_execution(self, entity: Any) -> bool:
        return False

    def ending_execution(self, entity: Any) -> None:
        pass


class BatchReceiver:
    """One thread waiting on one wait set over raw subscriptions; see the module docstring.

    Parameters
    ----------
    context : rclpy.context.Context
        The context of the subscriptions' node.
    handle : callable
        ``handle(batches)``, called from the receive thread with ``[(key, [bytes...])]``
        in the order the subscriptions were added (those added with ``last=True`` last).
    burst : int
        Messages taken from one subscription per wake-up, at most (the rest comes at
        the next wake-up, which then is immediate).
    settle : float
        [s] pause after a wake-up that took fewer than `SETTLE_BELOW` messages: a
        trickle is then taken a few messages at a time instead of one (0: none).
    name : str
        The thread's name.
    """

    def __init__(self, context: Any, handle: Callable[[Batches], None], *,
                 burst: int = 1000, settle: float = SETTLE,
                 name: str = "batch_receiver") -> None:
        self.group = NotExecuted()
        self._context = context
        self._handle = handle
        self._burst = max(1, int(burst))
        self._settle = max(0.0, float(settle))
        self._guard = GuardCondition(None, None, context=context)
        self._entries: list[tuple[Hashable, Any, bool]] = []  # (key, subscription, last)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)
        self.wakeups = 0  # wake-ups that took at least one message
        self.taken = 0  # messages taken
        self.failure: BaseException | None = None  # what ended the thread early
        self.cpu = 0.0  # [s] CPU time of the thread, once it ended
        self._destroyed = False

    def add(self, key: Hashable, subscription: Any, *, last: bool = False) -> None:
        """Take from `subscription` too (from the next wake-up on); its messages are
        handed over as ``(key, batch)``; ``last`` ones come after the others."""
        self._entries.append((key, subscription, last))
        self._guard.trigger()

    def start(self) -> None:
        self._thread.start()

    @property
    def alive(self) -> bool:
        """The thread runs (it may be inside rcl)."""
        return self._thread.is_alive()

    def stop(self, timeout: float = 5.0) -> bool:
        """Stop the thread and wait for it (at most `timeout` [s]); True if it is out.
        Nothing it uses (subscriptions, node, context) may be destroyed before."""
        self._stop.set()
        if self._thread.ident is None:  # never started
            return True
        try:
            self._guard.trigger()
        except Exception:  # the guard condition or the context is gone already
            pass
        self._thread.join(timeout)
        return not self._thread.is_alive()

    def destroy(self) -> None:
        """Destroy the guard condition (after `stop`; once)."""
        if not self.alive and not self._destroyed:
            self._destroyed = True
            self._guard.destroy()

    # -- the receive thread ------------------------------------------------------------
    def _run(self) -> None:
        try:
            self._loop()
            self.cpu = time.thread_time()
        except BaseException as exc:
            if self._stop.is_set() or not self._context.ok():
                return  # the context went away under the wait: the end anyway
            self.failure = exc  # the thread ends; its owner reports `failure`
            raise

    def _loop(self) -> None:
        context = self._context
        burst_range = range(self._burst)
        known = -1
        with ExitStack() as held:
            while not self._stop.is_set() and context.ok():
                if len(self._entries) != known:  # (re)build the wait set
                    held.close()
                    entries = list(self._entries)
                    known = len(entries)
                    entries.sort(key=lambda e: e[2])  # stable: the `last` ones at the end
                    takes = []
                    for key, sub, _last in entries:
                        h = sub.handle
                        held.enter_context(h)  # not destroyed while the thread uses it
                        takes.append((key, h, h.pointer, h.take_message, sub.msg_type))
                    guard = self._guard.handle
                    held.enter_context(guard)
                    held.enter_context(context.handle)
                    wait_set = _rclpy.WaitSet(len(takes), 1, 0, 0, 0, 0, context.handle)
                    handles = [t[1] for t in takes]
                wait_set.clear_entities()
                for h in handles:
                    wait_set.add_subscription(h)
                wait_set.add_guard_condition(guard)
                wait_set.wait(WAIT_NS)
                ready = wait_set.get_ready_entities("subscription")
                if not ready:
                    continue
                batches: Batches = []
                n = 0
                for key, _h, pointer, take, msg_type in takes:
                    if pointer not in ready:
                        continue
                    batch: list[bytes] = []
                    append = batch.append
                    for _ in burst_range:
                        got = take(msg_type, True)
                        if got is None:
                            break
                        append(got[0])
                    if batch:
                        batches.append((key, batch))
                        n += len(batch)
                if not batches:
                    continue
                self.wakeups += 1
                self.taken += n
                self._handle(batches)
                if n < SETTLE_BELOW and self._settle:
                    time.sleep(self._settle)
