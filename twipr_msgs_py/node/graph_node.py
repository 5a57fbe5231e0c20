"""`GraphNode`: the base of the graph's nodes (sim time, run config, health, the door)."""

from __future__ import annotations

import json
import time
from collections.abc import Callable, Sequence
from typing import Any, ClassVar

from rcl_interfaces.msg import ParameterDescriptor
from rclpy.clock import Clock, ClockType
from rclpy.duration import Duration
from rclpy.event_handler import PublisherEventCallbacks, SubscriptionEventCallbacks
from rclpy.node import Node
from rclpy.publisher import Publisher
from rclpy.serialization import deserialize_message
from std_msgs.msg import String

from twipr_msgs_py.convert import IMU_RAW_FIELDS as IMU_RAW_FIELDS  # re-exported (owner)
from twipr_msgs_py.convert import ODOM_FIELDS as ODOM_FIELDS
from twipr_msgs_py.health import ERROR, OK, REPORT_PERIOD, WARN, Health, Status
from twipr_msgs_py.node.commander import CommandGates
from twipr_msgs_py.node.params import use_sim_time
from twipr_msgs_py.topics import (
    CLOCK,
    RUN_CONFIG,
    RUN_ID_KEY,
    RUN_IDENTITY_KEYS,
    describe_run,
    run_order,
)
from twipr_msgs_py.topics import LQR_PERIOD_NS as LQR_PERIOD_NS  # re-exported (owner: topics)
from twipr_msgs_py.topics import PERIOD_NS as PERIOD_NS

STAMP_HORIZON = 1.0  # [s] of sim time a message may be stamped ahead of the receiver



def steady_timer(node: Node, period: float, callback: Callable[[], None]) -> Any:
    """A timer on the steady clock (fires even while sim time stands still) [s]."""
    return node.create_timer(period, callback, clock=Clock(clock_type=ClockType.STEADY_TIME))


class GraphNode(Node):
    """Base of the graph nodes: rclpy's Node constructor, then sim time and run config.

    Subclasses take `(node_name=<their default>, **node_args)` and pass both on; the
    keywords are rclpy's `context`, `cli_args`, `parameter_overrides`. With SIM_TIME
    (default) stamps and ROS time follow the plant's /clock (`use_sim_time`); the plant,
    which publishes /clock, sets it False.

    Run config (parameter `run_config`, JSON, set by bringup): the plant
    (PUBLISHES_RUN_CONFIG) publishes it latched on /twipr/run_config; every other node
    compares its own with it before it announces itself ready, and refuses to start (one
    error line, context shut down, `refused` set) if a shared key differs: the host with
    the plant decides. Nodes started without one skip the check.

    One graph per domain: the run config names the run (`run_id`, its start; a host
    without the plant learns it from the plant's). A run config of another run means
    another graph on the domain: if that run started first, this node refuses with one
    line naming it (whenever it hears it: on a loaded host discovery takes seconds);
    otherwise the other run's messages are ignored and it is reported (`<node>: run`
    ERROR). Commands are taken only from the run's own publishers (`commands`,
    `twipr_msgs_py.node.commander`).
    """

    SIM_TIME: ClassVar[bool] = True
    PUBLISHES_RUN_CONFIG: ClassVar[bool] = False

    def __init__(self, node_name: str, *, context: Any = None,
                 cli_args: Sequence[str] | None = None,
                 parameter_overrides: Sequence[Any] | None = None) -> None:
        super().__init__(node_name, context=context, cli_args=cli_args,
                         parameter_overrides=parameter_overrides)
        # after rclpy's own publishers (/parameter_events): only the node's topics count
        self.counted_publishers: list[CountingPublisher] = []
        self._matched_listeners: list[Callable[[], Any]] = []
        if self.SIM_TIME:
            use_sim_time(self)
        self.run_config: str = self.declare_parameter(
            "run_config", "", ParameterDescriptor(
                description="JSON of what every node must agree on (set by bringup)",
                read_only=True)).value
        self._stamp_limit_ns = -1  # stamps up to this passed the door (check_stamp) [ns]
        self.health = Health(self, self.sim_time)
        self._health_timer = steady_timer(self, REPORT_PERIOD, self.health.publish)
        self.refused: str | None = None  # why this node refused to start
        config = json.loads(self.run_config) if self.run_config else {}
        self.run_id: str = str(config.get(RUN_ID_KEY) or "")  # "" = not known (yet)
        self._run_desc = describe_run(config) if self.run_id else ""
        self._run = config  # the run config of this node's run (learned on a remote host)
        self.other_runs: dict[str, str] = {}  # later runs heard: run id -> description
        self._senders: dict[str, tuple[float, str]] = {}  # topic -> (asked [s], names)
        self._tagged: list[Tagged] = []
        self.commands = CommandGates(self)
        if self.SIM_TIME and self.run_config:
            self.commands.gate(CLOCK.name)  # rclpy's time source takes it: named, not gated
        if self.run_config:
            self.health.add(self._run_status)
        self.run_config_ok = not self.run_config or self.PUBLISHES_RUN_CONFIG
        if self.run_config and self.PUBLISHES_RUN_CONFIG:
            self.create_publisher(String, RUN_CONFIG.name, RUN_CONFIG.qos()).publish(
                String(data=self.run_config))
        if self.run_config:  # the plant too: another plant's is another graph
            self.create_subscription(String, RUN_CONFIG.name, self._on_run_config,
                                     RUN_CONFIG.qos())

    def _on_run_config(self, msg: Any) -> None:
        if self.refused:
            return  # stopping already
        mine, theirs = json.loads(self.run_config), json.loads(msg.data)
        run = str(theirs.get(RUN_ID_KEY) or "")
        if not self.run_id and run and not self.PUBLISHES_RUN_CONFIG:
            self._join(run, theirs)  # a host without the plant: the plant names the run
        if run != self.run_id:
            self._other_run(run, theirs)
            return
        if self.PUBLISHES_RUN_CONFIG:
            return  # the plant's own, heard back
        differ = [f"{k}={mine[k]} here, {theirs[k]} on the plant's host"
                  for k in sorted(set(mine) & set(theirs) - set(RUN_IDENTITY_KEYS))
                  if mine[k] != theirs[k]]
        if not differ:
            self.run_config_ok = True
            self._notify_matched()
            return
        self.refuse("configured differently from the plant's host: " + "; ".join(differ))

    def refuse(self, why: str) -> None:
        """Refuse to start: one error line, the context shut down (exit code 2)."""
        self.refused = why
        self.get_logger().error(f"refusing to start: {why}")
        self.context.try_shutdown()

    def _join(self, run: str, config: dict[str, Any]) -> None:
        self.run_id, self._run_desc, self._run = run, describe_run(config), config
        self.get_logger().info(f"joining {self._run_desc}")
        self.commands.retag()
        for obj in self._tagged:
            obj.retag()

    def _other_run(self, run: str, config: dict[str, Any]) -> None:
        desc = describe_run(config)
        if run_order(config) < run_order(self._run):  # it was there first: we go
            self.refuse(f"another graph runs on this ROS_DOMAIN_ID: {desc}")
        elif run not in self.other_runs:
            self.other_runs[run] = desc
            self.get_logger().error(f"another graph on this ROS_DOMAIN_ID: {desc}; its "
                                    "messages are ignored")
            self.health.publish()

    def _run_status(self) -> Status:
        values = {"run id": self.run_id}
        if self.other_runs:
            others = "; ".join(self.other_runs.values())
            if self.count_publishers(RUN_CONFIG.name) <= 1:  # only our plant's left
                return Status("run", WARN, f"{self._run_desc}; another graph was on this "
                              f"domain: {others} (gone)", values)
            return Status("run", ERROR, f"{self._run_desc or 'no run yet'}; another graph on "
                          f"this domain: {others} (ignored)", values)
        return Status("run", OK, self._run_desc or "waiting for the plant's run", values)

    def senders(self, topic: str) -> str:
        """Who publishes `topic` (node names from the graph, this node's own left out),
        for logging a goal or a push with its sender; asked at most once a second."""
        cache = self._senders
        now = time.monotonic()
        if topic not in cache or now - cache[topic][0] >= 1.0:
            names = sorted({i.node_name for i in self.get_publishers_info_by_topic(topic)
                            if i.node_name != self.get_name()})
            cache[topic] = (now, " or ".join(names) if names else "an unknown node")
        return cache[topic][1]

    def tagged(self, msg: Any, build: Callable[[Any], Any]) -> Tagged:
        """`build(msg)` (a CdrTemplate or a JointStateReader of a command message) with
        header.frame_id = the run id, built again when this node learns the run id."""
        obj = Tagged(self, msg, build)
        self._tagged.append(obj)
        return obj

    def on_matched(self, listener: Callable[[], Any]) -> None:
        """Call `listener()` whenever one of this node's endpoints is matched or unmatched
        (rmw matched events), and when the run config is confirmed."""
        self._matched_listeners.append(listener)

    def _notify_matched(self, _info: Any = None) -> None:
        for listener in self._matched_listeners:
            listener()

    def sim_time(self) -> float:
        """The node's sim time [s] (its ROS clock, /clock for use_sim_time nodes)."""
        return self.get_clock().now().nanoseconds * 1e-9

    def check_stamp(self, stamp_ns: int, what: str) -> None:
        """The door for stamps: one more than STAMP_HORIZON ahead of the node's sim time
        would make every later message look old; raises ValueError (the guard counts it)."""
        if stamp_ns <= self._stamp_limit_ns:
            return  # the common case on the 4 kHz path: one integer compare
        # sim time only moves forward, so an older limit is a safe lower bound: recompute
        self._stamp_limit_ns = int((self.sim_time() + STAMP_HORIZON) * 1e9)
        if stamp_ns > self._stamp_limit_ns:
            raise ValueError(f"{what} stamped {stamp_ns * 1e-9:.6g} s, more than "
                             f"{STAMP_HORIZON:g} s ahead of sim time {self.sim_time():.6g} s")

    def create_subscription(self, msg_type: Any, topic: str, callback: Callable[[Any], None],
                            qos_profile: Any, **kwargs: Any) -> Any:
        """rclpy's create_subscription with the callback guarded at the door.

        Each message is counted for /diagnostics; one whose callback raises (a malformed
        or out-of-range message the node rejects) is counted as rejected and reported,
        and the node goes on. A typed subscription takes the serialized bytes and
        deserializes them inside the guard, so bytes that are no message of the type
        (rclpy's RMWError) are rejected and counted as well. rclpy's own subscriptions
        (/clock of the time source) are left alone.
        """
        health = getattr(self, "health", None)
        if health is None:
            return super().create_subscription(msg_type, topic, callback, qos_profile,
                                               **kwargs)
        entry = health.watch(topic)
        reject = health.reject
        kwargs.setdefault("event_callbacks",
                          SubscriptionEventCallbacks(matched=self._notify_matched))
        if kwargs.get("raw"):
            def guarded(msg: Any) -> None:
                entry.received += 1
                try:
                    callback(msg)
                except Exception as exc:  # the door: nothing from outside kills a node
                    reject(topic, f"{type(exc).__name__}: {exc}")
        else:
            # typed: take the bytes and deserialize here, so that bytes which are not a
            # message of this type are counted and reported too (rmw would drop them
            # silently before the callback); the same cost as rmw's own deserialization
            kwargs["raw"] = True

            def guarded(msg: Any) -> None:
                entry.received += 1
                try:
                    callback(deserialize_message(msg, msg_type))
                except Exception as exc:  # the door: nothing from outside kills a node
                    reject(topic, f"{type(exc).__name__}: {exc}")

        return super().create_subscription(msg_type, topic, guarded, qos_profile, **kwargs)

    def create_publisher(self, *args: Any, **kwargs: Any) -> Any:
        """rclpy's create_publisher with a `CountingPublisher` (unless another class is
        asked for); ReadyGate's /twipr/ready publisher is counted too."""
        counted = getattr(self, "counted_publishers", None)
        if counted is None:  # rclpy's Node.__init__ (/parameter_events)
            return super().create_publisher(*args, **kwargs)
        kwargs.setdefault("publisher_class", CountingPublisher)
        kwargs.setdefault("event_callbacks", PublisherEventCallbacks(matched=self._notify_matched))
        pub = super().create_publisher(*args, **kwargs)
        if isinstance(pub, CountingPublisher):
            counted.append(pub)
        return pub

    def published_counts(self) -> dict[str, int]:
        """Messages published so far per topic (summed over this node's publishers)."""
        out: dict[str, int] = {}
        for pub in self.counted_publishers:
            out[pub.topic_name] = out.get(pub.topic_name, 0) + pub.published
        return out

    def report_published(self) -> None:
        """Log ``published: /topic=N ...`` (one line; bringup prefixes it with the node)."""
        counts = " ".join(f"{t}={n}" for t, n in self.published_counts().items())
        self.get_logger().info(f"published: {counts}")

    def flush(self, deadline: float) -> None:
        """Wait (until the monotonic `deadline` [s]) until every reader has acknowledged
        what this node published: a reliable writer that goes away drops what is still
        unacknowledged, and a recorder would lose the run's last instants."""
        for pub in getattr(self, "counted_publishers", ()):
            left = deadline - time.monotonic()
            if left <= 0 or not self.context.ok():
                return
            pub.wait_for_all_acked(Duration(nanoseconds=int(left * 1e9)))

    def destroy_node(self) -> None:
        if getattr(self, "counted_publishers", None):  # once (may be called again)
            try:
                self.report_published()
            finally:
                self.counted_publishers = []
        super().destroy_node()


class Tagged:
    """An object built from a command message whose header.frame_id is the node's run id
    (`GraphNode.tagged`); `pack` / `read` are the built object's own (no extra call)."""

    def __init__(self, node: GraphNode, msg: Any, build: Callable[[Any], Any]) -> None:
        self._node, self._msg, self._build = node, msg, build
        self.retag()

    def retag(self) -> None:
        self._msg.header.frame_id = self._node.run_id
        self.obj = self._build(self._msg)
        for name in ("pack", "read"):
            if hasattr(self.obj, name):
                setattr(self, name, getattr(self.obj, name))


class CountingPublisher(Publisher):
    """An rclpy Publisher counting its successful `publish` calls (`published`)."""

    published = 0

    def publish(self, msg: Any) -> None:
        super().publish(msg)
        self.published += 1


class MissCounter:
    """Counts missed periods (realtime mode) and reports them every `period` [s]."""

    def __init__(self, node: Node, what: str, period: float = 5.0, enabled: bool = True
                 ) -> None:
        self._node = node
        self.what = what  # e.g. "voltage command late for its step"
        self.count = 0  # misses so far
        self.total = 0  # opportunities so far
        self._reported = 0
        self._timer = steady_timer(node, period, self.report) if enabled else None

    def report(self, final: bool = False) -> None:
        if final or self.count != self._reported:
            self._reported = self.count
            self._node.get_logger().info(
                f"{'final: ' if final else ''}{self.count} of {self.total} {self.what}"
            )
