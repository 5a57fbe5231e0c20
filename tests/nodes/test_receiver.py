"""The recorder's receive thread (`BatchReceiver`) on a private rclpy Context (Fast DDS).

Messages queued on several subscriptions before a wake-up all arrive, oldest first per
topic, none lost, many per wake-up; a subscription added later is taken too; an executor
spinning the same node never runs the receiver's subscriptions.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Iterator
from typing import Any

import pytest
import rclpy
from domains import node_test_domain
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.serialization import deserialize_message
from std_msgs.msg import UInt32

from twipr_bringup.rosbag.receiver import BatchReceiver

pytestmark = pytest.mark.ros
QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=2000,
                 reliability=ReliabilityPolicy.RELIABLE)


@pytest.fixture
def ctx() -> Iterator[Context]:
    c = Context()
    rclpy.init(context=c, domain_id=node_test_domain())
    yield c
    c.try_shutdown()


def _wait(cond: Any, what: str, timeout: float = 10.0) -> None:
    deadline = time.monotonic() + timeout
    while not cond():
        assert time.monotonic() < deadline, f"timed out waiting for {what}"
        time.sleep(0.01)


def test_everything_queued_arrives_in_order_many_per_wake_up_and_no_executor_runs_it(
        ctx: Context) -> None:
    got: dict[str, list[int]] = {}
    calls: list[list[str]] = []
    lock = threading.Lock()

    def handle(batches: list[tuple[Any, list[bytes]]]) -> None:
        with lock:
            calls.append([key for key, _b in batches])
            for key, batch in batches:
                got.setdefault(key, []).extend(
                    deserialize_message(d, UInt32).data for d in batch)

    node = Node("receiver_test", context=ctx, start_parameter_services=False)
    rx = BatchReceiver(ctx, handle, burst=200)
    executed: list[str] = []
    subs = {}
    for name in ("/a", "/b", "/clock_like"):
        subs[name] = node.create_subscription(
            UInt32, name, lambda _d, n=name: executed.append(n), QOS, raw=True,
            callback_group=rx.group)
        rx.add(name, subs[name], last=name == "/clock_like")
    ex = SingleThreadedExecutor(context=ctx)  # spins the node: must leave them alone
    ex.add_node(node)
    spinner = threading.Thread(target=ex.spin, daemon=True)
    spinner.start()
    src = Node("receiver_test_source", context=ctx, start_parameter_services=False)
    pubs = {name: src.create_publisher(UInt32, name, QOS) for name in subs}
    _wait(lambda: all(p.get_subscription_count() for p in pubs.values()), "matching")
    counts = {"/a": 700, "/b": 300, "/clock_like": 50}  # /a: more than one burst
    try:
        for name, n in counts.items():  # all queued before the thread runs
            for i in range(n):
                pubs[name].publish(UInt32(data=i))
        rx.start()
        _wait(lambda: rx.taken >= sum(counts.values()), "the queued messages")
        # a subscription added while the thread waits is taken from the next wake-up on
        subs["/late"] = node.create_subscription(
            UInt32, "/late", lambda _d: executed.append("/late"), QOS, raw=True,
            callback_group=rx.group)
        rx.add("/late", subs["/late"])
        late = src.create_publisher(UInt32, "/late", QOS)
        _wait(lambda: late.get_subscription_count() > 0, "matching /late")
        for i in range(20):
            late.publish(UInt32(data=i))
        _wait(lambda: len(got.get("/late", [])) >= 20, "/late")
    finally:
        assert rx.stop()
        ex.shutdown(timeout_sec=2.0)
    assert not rx.alive and rx.failure is None
    with lock:
        for name, n in {**counts, "/late": 20}.items():
            assert got[name] == list(range(n)), name  # all, oldest first, none twice
        assert rx.wakeups < rx.taken  # many messages per wake-up
        for keys in calls:  # the `last` subscription comes after the others
            if "/clock_like" in keys:
                assert keys[-1] == "/clock_like"
    assert executed == []  # the executor never ran the receiver's subscriptions
    rx.destroy()
    src.destroy_node()
    node.destroy_node()


def test_stop_before_start_and_twice(ctx: Context) -> None:
    rx = BatchReceiver(ctx, lambda _b: None)
    assert rx.stop() and rx.stop()
    assert not rx.alive
    rx.destroy()
    rx.destroy()
