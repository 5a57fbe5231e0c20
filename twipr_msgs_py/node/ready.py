"""`ReadyGate`: a node announces itself on /twipr/ready once its endpoints are matched."""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from typing import Any

from rclpy.node import Node
from std_msgs.msg import String

from twipr_msgs_py.node.graph_node import steady_timer
from twipr_msgs_py.topics import READY, RUN_CONFIG, tag_run


class ReadyGate:
    """Publish the node's name (and run id, `tag_run`) on /twipr/ready once its
    endpoints are all matched.

    Driven by matched events (`GraphNode.on_matched`), not by polling.

    Parameters
    ----------
    node : GraphNode
        The node whose endpoints are watched.
    publishers : sequence of Publisher or (Publisher, int)
        Each needs `n` (default 1) matched subscriptions: the graph consumers the
        lockstep chain waits for. On top of that it waits until it has matched every
        subscription the graph shows on its topic (a recorder, for example), so no first
        message goes to a reader that is discovered but not yet matched.
    subscriptions : sequence of Subscription
        Each needs at least one matched publisher.
    on_ready : callable, optional
        Runs once, when the condition first holds.
    graph_grace : float
        A reader that never matches (incompatible QoS) is given up on after this [s].
    """

    def __init__(
        self,
        node: Node,
        publishers: Sequence[Any] = (),
        subscriptions: Sequence[Any] = (),
        on_ready: Callable[[], None] | None = None,
        graph_grace: float = 5.0,
    ) -> None:
        self._node = node
        self._pubs = [p if isinstance(p, tuple) else (p, 1) for p in publishers]
        self._subs = list(subscriptions)
        self._on_ready = on_ready
        self._graph_grace = graph_grace
        self._since: float | None = None  # when the minimum counts first held [s]
        self._grace_timer: Any = None
        self.ready = False
        self.publisher = node.create_publisher(String, READY.name, READY.qos())
        node.on_matched(self.check)
        # matched events of endpoints created before the gate are delivered too; one
        # check from the executor covers a node whose endpoints need nothing
        self._first = steady_timer(node, 1e-3, self._first_check)

    def missing(self) -> list[str]:
        """Topics of this node without their minimum matches (for log messages)."""
        out = [p.topic_name for p, n in self._pubs if p.get_subscription_count() < n]
        out += [s.topic_name for s in self._subs if s.get_publisher_count() == 0]
        if not getattr(self._node, "run_config_ok", True):
            out.append(RUN_CONFIG.name)
        return out

    def _graph_unmatched(self) -> list[str]:
        node = self._node
        return [p.topic_name for p, _ in self._pubs
                if p.get_subscription_count() < node.count_subscribers(p.topic_name)]

    def _first_check(self) -> None:
        self._first.cancel()
        self._node.destroy_timer(self._first)
        self.check()

    def _on_grace(self) -> None:
        self._grace_timer.cancel()
        self.check()

    def check(self) -> bool:
        """Announce readiness if every endpoint is matched; returns `ready`."""
        if self.ready:
            return True
        if self.missing():
            self._since = None
            return False
        now = time.monotonic()
        if self._since is None:
            self._since = now
        unmatched = self._graph_unmatched()
        if unmatched and now - self._since < self._graph_grace:
            if self._grace_timer is None:  # re-checked when the grace ends, or on a match
                self._grace_timer = steady_timer(self._node, self._graph_grace, self._on_grace)
            return False
        if unmatched:
            self._node.get_logger().warning(
                f"subscribers on {', '.join(unmatched)} never matched; starting without them")
        self.ready = True
        if self._grace_timer is not None:
            self._grace_timer.cancel()
            self._node.destroy_timer(self._grace_timer)
        commands = getattr(self._node, "commands", None)
        if commands is not None:  # the graph has formed: its command publishers are known
            commands.learn()
        # "<node> <run id>": a latched announcement of another run is never taken for ours
        self.publisher.publish(String(data=tag_run(self._node.get_name(),
                                                   getattr(self._node, "run_id", ""))))
        if self._on_ready is not None:
            self._on_ready()
        return True
