"""Shared plumbing of the TWIPR nodes (rclpy side): parameters, base class, ready
protocol, counters, main().

- `declare_sections` declares a node's ROS parameters from the schema of the cores
  (`twipr_msgs_py.schema`) and returns the values for the cores' own loaders.
- `GraphNode`: the base of the graph's nodes: sim time from /clock, the run config
  check, `Health` on /diagnostics and the guard on every subscription.
- `ReadyGate`: announces the node on /twipr/ready once its endpoints are matched.
- `MissCounter`, `CountingPublisher`: late-step and published-message counters.
- `make_executor`, `spin_nodes`, `run_node`: the Jazzy `main()` pattern.

The exact-CDR fast path lives in `twipr_msgs_py.cdr` (re-exported here).
"""

from __future__ import annotations

import json
import os
import time
from collections.abc import Callable, Sequence
from typing import Any, ClassVar

import rclpy
from rcl_interfaces.msg import (
    FloatingPointRange,
    IntegerRange,
    ParameterDescriptor,
    ParameterType,
)
from rclpy.clock import Clock, ClockType
from rclpy.duration import Duration
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.publisher import Publisher
from std_msgs.msg import String

from twipr_msgs_py.cdr import (  # noqa: F401  (re-exported: the Fast messages section)
    CdrTemplate,
    JointStateReader,
    _align,
    _resolve,
    _set,
    joint_state_layout,
)
from twipr_msgs_py.errors import ParameterError
from twipr_msgs_py.health import REPORT_PERIOD, Health
from twipr_msgs_py.params_file import unflatten
from twipr_msgs_py.schema import ParamSpec, Section
from twipr_msgs_py.topics import LQR_DECIMATION, PI_PERIOD, READY, RUN_CONFIG

PERIOD_NS = round(PI_PERIOD * 1e9)  # current-loop step Ts [ns] = 250000
LQR_PERIOD_NS = PERIOD_NS * LQR_DECIMATION  # LQR / IMU / encoder period [ns] = 2.5 ms
EXECUTORS = ("events", "single")


# Patched fields of nav_msgs/Odometry (/odom and /ground_truth/odom): X, Y [m],
# quaternion (yaw, pitch), x_dot [m/s], pitch rate, yaw rate [rad/s].
ODOM_FIELDS = (
    "pose.pose.position.x", "pose.pose.position.y", "pose.pose.orientation.x",
    "pose.pose.orientation.y", "pose.pose.orientation.z", "pose.pose.orientation.w",
    "twist.twist.linear.x", "twist.twist.angular.y", "twist.twist.angular.z",
)


STAMP_HORIZON = 1.0  # [s] of sim time a message may be stamped ahead of the receiver
SHUTDOWN_ACK_TIMEOUT = 2.0  # [s] wall time a stopping node waits for its readers' acks


class NodeParameterError(ParameterError):
    """A node parameter is missing, of the wrong type or out of its range."""


# ---------------------------------------------------------------------------------------
# Parameters
# ---------------------------------------------------------------------------------------


def _float_range(lo: float | None, hi: float | None) -> FloatingPointRange:
    big = 1e300  # the descriptor needs finite bounds; "unbounded" side = ±1e300
    return FloatingPointRange(
        from_value=float(-big if lo is None else lo),
        to_value=float(big if hi is None else hi),
        step=0.0,
    )


def _int_range(lo: float | None, hi: float | None) -> IntegerRange:
    big = 2**62
    return IntegerRange(
        from_value=int(-big if lo is None else lo), to_value=int(big if hi is None else hi),
        step=1,
    )


def descriptor(spec: ParamSpec) -> ParameterDescriptor:
    """The ROS ParameterDescriptor of a declared parameter (type, description, range)."""
    default = spec.default
    desc = ParameterDescriptor(name=spec.name, description=spec.summary, read_only=True)
    if isinstance(default, bool):
        desc.type = ParameterType.PARAMETER_BOOL
    elif isinstance(default, int):
        desc.type = ParameterType.PARAMETER_INTEGER
        desc.integer_range = [_int_range(spec.min, spec.max)]
    elif isinstance(default, float):
        desc.type = ParameterType.PARAMETER_DOUBLE
        desc.floating_point_range = [_float_range(spec.min, spec.max)]
    elif isinstance(default, str):
        desc.type = ParameterType.PARAMETER_STRING
        if spec.choices:
            desc.additional_constraints = "one of: " + ", ".join(spec.choices)
    elif isinstance(default, (list, tuple)):
        if all(isinstance(v, str) for v in default):
            desc.type = ParameterType.PARAMETER_STRING_ARRAY
        elif all(isinstance(v, bool) for v in default) and default:
            desc.type = ParameterType.PARAMETER_BOOL_ARRAY
        elif all(isinstance(v, int) and not isinstance(v, bool) for v in default) and default:
            desc.type = ParameterType.PARAMETER_INTEGER_ARRAY
        else:
            desc.type = ParameterType.PARAMETER_DOUBLE_ARRAY
        limits = []
        if spec.length is not None:
            limits.append(f"{spec.length} elements")
        if spec.min is not None or spec.max is not None:
            limits.append(f"every element in [{spec.min}, {spec.max}]")
        desc.additional_constraints = ", ".join(limits)
    else:
        raise NodeParameterError(f"parameter {spec.name}: unsupported default {default!r}")
    return desc


_ARRAY_TYPES = {
    ParameterType.PARAMETER_STRING_ARRAY: Parameter.Type.STRING_ARRAY,
    ParameterType.PARAMETER_DOUBLE_ARRAY: Parameter.Type.DOUBLE_ARRAY,
    ParameterType.PARAMETER_INTEGER_ARRAY: Parameter.Type.INTEGER_ARRAY,
    ParameterType.PARAMETER_BOOL_ARRAY: Parameter.Type.BOOL_ARRAY,
}


def _coerce_override(node: Node, name: str, desc: ParameterDescriptor) -> None:
    """Make an override of a compatible type match the declared type.

    YAML and `-p x:=1` give integers where the parameter is a float (and `[1, 2]` where
    it is a float array); ROS would reject those. Anything else is left for rclpy to
    reject with its own message.
    """
    overrides = node._parameter_overrides  # Jazzy keeps the --ros-args values here
    p = overrides.get(name)
    if p is None:
        return
    v = p.value
    if desc.type == ParameterType.PARAMETER_DOUBLE and p.type_ == Parameter.Type.INTEGER:
        overrides[name] = Parameter(name, Parameter.Type.DOUBLE, float(v))
    elif (
        desc.type == ParameterType.PARAMETER_DOUBLE_ARRAY
        and p.type_ == Parameter.Type.INTEGER_ARRAY
    ):
        overrides[name] = Parameter(name, Parameter.Type.DOUBLE_ARRAY, [float(x) for x in v])


def declare_sections(node: Node, sections: Sequence[type[Section]]) -> dict[str, Any]:
    """Declare every parameter of `sections` (twipr_msgs_py.schema) on `node`.

    Each gets the descriptor of its spec (type, description with unit, range, choices);
    `--params-file` / `-p` overrides apply (an integer given for a float parameter is
    accepted). Returns the values as a nested mapping ({"robot": {...}, "seed": 0, ...}),
    ready for the cores' own `from_mapping` loaders.

    Raises
    ------
    NodeParameterError : a value of the wrong type or out of its range, naming it.
    """
    out: dict[str, Any] = {}
    for section in sections:
        for spec in section.specs():
            desc = descriptor(spec)
            _coerce_override(node, spec.name, desc)
            default = list(spec.default) if spec.is_array else spec.default
            value_default = _ARRAY_TYPES[desc.type] if spec.is_array and not default \
                else default
            try:
                value = node.declare_parameter(spec.name, value_default, desc).value
            except Exception as exc:  # rclpy raises several unrelated exception types
                raise NodeParameterError(f"parameter {spec.name}: {exc}") from exc
            if spec.is_array:
                value = list(value or [])
            try:
                clean = spec.check(value)
            except ParameterError as exc:
                raise NodeParameterError(f"parameter {exc}") from exc
            out[spec.name] = list(clean) if isinstance(clean, tuple) else clean
    return unflatten(out)


def use_sim_time(node: Node, default: bool = True) -> None:
    """Follow /clock (sim time) unless `use_sim_time` was set on the command line/file."""
    if "use_sim_time" not in node._parameter_overrides:
        node.set_parameters([Parameter("use_sim_time", Parameter.Type.BOOL, default)])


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
        self.run_config_ok = not self.run_config or self.PUBLISHES_RUN_CONFIG
        if self.run_config and self.PUBLISHES_RUN_CONFIG:
            self.create_publisher(String, RUN_CONFIG.name, RUN_CONFIG.qos()).publish(
                String(data=self.run_config))
        elif self.run_config:
            self.create_subscription(String, RUN_CONFIG.name, self._on_run_config,
                                     RUN_CONFIG.qos())

    def _on_run_config(self, msg: Any) -> None:
        mine, theirs = json.loads(self.run_config), json.loads(msg.data)
        differ = [f"{k}={mine[k]} here, {theirs[k]} on the plant's host"
                  for k in sorted(set(mine) & set(theirs)) if mine[k] != theirs[k]]
        if not differ:
            self.run_config_ok = True
            return
        self.refused = "configured differently from the plant's host: " + "; ".join(differ)
        self.get_logger().error(f"refusing to start: {self.refused}")
        self.context.try_shutdown()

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
        and the node goes on. rclpy's own subscriptions (/clock of the time source) are
        left alone.
        """
        health = getattr(self, "health", None)
        if health is None:
            return super().create_subscription(msg_type, topic, callback, qos_profile,
                                               **kwargs)
        entry = health.watch(topic)
        reject = health.reject

        def guarded(msg: Any) -> None:
            entry.received += 1
            try:
                callback(msg)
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


class CountingPublisher(Publisher):
    """An rclpy Publisher counting its successful `publish` calls (`published`)."""

    published = 0

    def publish(self, msg: Any) -> None:
        super().publish(msg)
        self.published += 1


# ---------------------------------------------------------------------------------------
# Ready protocol
# ---------------------------------------------------------------------------------------


def steady_timer(node: Node, period: float, callback: Callable[[], None]) -> Any:
    """A timer on the steady clock (fires even while sim time stands still) [s]."""
    return node.create_timer(period, callback, clock=Clock(clock_type=ClockType.STEADY_TIME))


class ReadyGate:
    """Publish the node's name on /twipr/ready once its endpoints are all matched.

    `publishers` are publishers or `(publisher, n)` pairs: a publisher needs `n` (default
    1) matched subscriptions, the number of graph consumers the lockstep chain waits for
    (the setpoints feed two current loops). On top of that it waits until it has matched
    every subscription the graph shows on its topic (a recorder, for example), so no
    first message is sent to a reader that is discovered but not yet matched; a reader
    that never matches (incompatible QoS) is given up on after `graph_grace` [s].
    `subscriptions` need at least one matched publisher. Checked every `period` [s] on
    the steady clock; `on_ready` runs once when the condition holds.
    """

    def __init__(
        self,
        node: Node,
        publishers: Sequence[Any] = (),
        subscriptions: Sequence[Any] = (),
        on_ready: Callable[[], None] | None = None,
        period: float = 0.02,
        graph_grace: float = 5.0,
    ) -> None:
        self._node = node
        self._pubs = [p if isinstance(p, tuple) else (p, 1) for p in publishers]
        self._subs = list(subscriptions)
        self._on_ready = on_ready
        self._graph_grace = graph_grace
        self._since: float | None = None  # when the minimum counts first held [s]
        self.ready = False
        self.publisher = node.create_publisher(String, READY.name, READY.qos())
        self._timer = steady_timer(node, period, self.check)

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
            return False
        if unmatched:
            self._node.get_logger().warning(
                f"subscribers on {', '.join(unmatched)} never matched; starting without them")
        self.ready = True
        self._timer.cancel()
        self._node.destroy_timer(self._timer)
        self.publisher.publish(String(data=self._node.get_name()))
        if self._on_ready is not None:
            self._on_ready()
        return True


# ---------------------------------------------------------------------------------------
# Fast messages
# ---------------------------------------------------------------------------------------
# CdrTemplate, JointStateReader, joint_state_layout (and _resolve, _set, _align) live in
# twipr_msgs_py.cdr (exact CDR encodings, no rclpy tail) and are re-exported above, so
# `from twipr_msgs_py.node_common import CdrTemplate` keeps working.


# ---------------------------------------------------------------------------------------
# Realtime statistics
# ---------------------------------------------------------------------------------------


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


# ---------------------------------------------------------------------------------------
# main()
# ---------------------------------------------------------------------------------------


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
    """Spin `nodes` on `executor` until the context shuts down (Ctrl-C, SIGTERM, done).

    The executor runs in C++ (`spin_until_future_complete` on a future that the
    context's shutdown completes, in slices of 0.1 s), so no Python runs between events.
    SIGINT/SIGTERM handlers run inside the next Python callback and complete the future
    too; the loop then shuts the context down from this thread (shutting down from
    another thread deadlocks the EventsExecutor).
    """
    import signal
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
        for sig in (signal.SIGINT, signal.SIGTERM):
            old[sig] = signal.signal(sig, on_signal)
    try:
        while ctx.ok() and not stop:
            executor.spin_until_future_complete(shut_down, timeout_sec=0.1)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        for sig, handler in old.items():
            signal.signal(sig, handler)
        deadline = time.monotonic() + SHUTDOWN_ACK_TIMEOUT
        for n in nodes:
            if isinstance(n, GraphNode):
                n.flush(deadline)
        ctx.try_shutdown()


def run_node(factory: Callable[[], Node], args: Sequence[str] | None = None) -> int:
    """Jazzy main(): init, build the node, spin, clean up. Exit code 0 on Ctrl-C/SIGTERM,
    2 if the node refused to start (a run config other than the plant's host's)."""
    from rclpy.signals import SignalHandlerOptions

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
