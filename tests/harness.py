"""Test helpers for node tests on a private rclpy Context (imported by the test modules)."""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

from rclpy.context import Context
from rclpy.node import Node

from twipr_bringup.graph import DEFAULT_PARAMS_FILE
from twipr_msgs_py.node import make_executor

FILE_ARGS = ["--ros-args", "--params-file", str(DEFAULT_PARAMS_FILE)]


class Harness:
    """A test node plus an executor on the private context; records what it hears."""

    def __init__(self, ctx: Context, nodes: list[Node]) -> None:
        self.ctx = ctx
        self.node = Node("twipr_test", context=ctx)
        self.ex = make_executor("events", context=ctx)
        for n in [*nodes, self.node]:
            self.ex.add_node(n)
        self.got: dict[str, list[Any]] = {}

    def pub(self, spec: Any) -> Any:
        return self.node.create_publisher(spec.msg_class, spec.name, spec.qos())

    def also_subscribe(self, spec: Any) -> None:
        """One more reader on the topic (standing in for a second consumer)."""
        self.node.create_subscription(spec.msg_class, spec.name, lambda _m: None, spec.qos())

    def listen(self, spec: Any) -> list[Any]:
        out: list[Any] = self.got.setdefault(spec.name, [])
        self.node.create_subscription(spec.msg_class, spec.name, out.append, spec.qos())
        return out

    def spin_until(self, cond: Callable[[], bool], timeout: float = 30.0) -> bool:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            if cond():
                return True
            self.ex.spin_once(timeout_sec=0.01)
        return cond()

    def spin_for(self, seconds: float) -> None:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.ex.spin_once(timeout_sec=0.01)
