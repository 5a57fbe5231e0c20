"""twipr_viz: the robot made visible live, for RViz over DDS and for the Foxglove app.

On DDS it publishes /robot_description (the URDF, latched) and /twipr/markers (the body,
the wheels, the goal and the planned path in frame odom). With `foxglove: true` it also
runs a Foxglove WebSocket server (twipr_bringup.viz.bridge) that forwards the graph's
topics as ROS 2 CDR, plus /tf, /tf_static and /robot_description, and takes /goal_pose
from the app through the same door as every goal (twipr_control.goals).

It costs the graph little: the periodic topics (4 kHz and 400 Hz) are not delivered to
Python one by one; a best-effort reader of depth 1 keeps only the newest sample, which a
wall-clock timer takes `view_rate` times a second. A viewer sees every periodic topic at that
rate (the 4 kHz currents and voltages too); the event topics (goals, plan, diagnostics,
ready, run config) arrive whole. Only /ground_truth/odom, /joint_states and /odom are
read always (the robot's pose, its wheels, the goal door); every other periodic topic
only while a Foxglove client is subscribed to it, since each extra reader of a 4 kHz
topic costs its publisher in the lockstep loop. The plant does not wait for this node.
"""

from __future__ import annotations

import collections
from typing import Any

from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.serialization import deserialize_message
from std_msgs.msg import String

from twipr_bringup.graph import VIZ
from twipr_bringup.viz.bridge import BridgeError, FoxgloveBridge, VizNodeParams
from twipr_bringup.viz.scene import Scene
from twipr_control.goals import GoalRejectedError, validate_goal
from twipr_control.reference import ReferenceParams
from twipr_msgs_py import convert
from twipr_msgs_py.cdr import leading_stamp_ns
from twipr_msgs_py.health import OK, WARN, Status
from twipr_msgs_py.node import GraphNode, run_node
from twipr_msgs_py.node.graph_node import steady_timer
from twipr_msgs_py.node.params import declare_sections
from twipr_msgs_py.topics import (
    GOAL_POSE,
    GROUND_TRUTH,
    JOINT_STATES,
    MARKERS,
    ODOM,
    ROBOT_DESCRIPTION,
    TF,
    TF_STATIC,
    TOPICS,
    VIZ_TOPICS,
)
from twipr_sim.params import SECTIONS as SIM_SECTIONS
from twipr_sim.params import params_from_mapping

__all__ = ["VizNode", "VizNodeParams", "main"]

PERIODIC = tuple(s for s in TOPICS if s.rate_hz is not None)  # taken at `view_rate`
ALWAYS = frozenset({GROUND_TRUTH.name, JOINT_STATES.name, ODOM.name})  # read without clients
EVENTS = tuple(s for s in TOPICS if s.rate_hz is None)  # every message





class VizNode(GraphNode):
    """Node "twipr_viz": /robot_description, /twipr/markers, the Foxglove bridge."""

    def __init__(self, node_name: str = VIZ.name, **node_args: Any) -> None:
        super().__init__(node_name, **node_args)
        values = declare_sections(self, [*SIM_SECTIONS, ReferenceParams, VizNodeParams])
        params = params_from_mapping(values)
        self.max_goal_distance = ReferenceParams.from_mapping(
            values["reference"]).max_goal_distance
        self.scene = Scene(params.robot, params.sensors, tf_rate=0.0)
        self.bridge: FoxgloveBridge | None = None
        if values["foxglove"]:
            self.bridge = FoxgloveBridge((*TOPICS, *VIZ_TOPICS), values["foxglove_host"],
                                         values["foxglove_port"])
            self.get_logger().info(f"Foxglove server on ws://{values['foxglove_host']}:"
                                   f"{self.bridge.port}")
        self.goals_accepted = self.goals_rejected = 0
        self._goal_status = Status("client goals", OK, "none yet")
        self.health.add(self._bridge_status)
        self._newest: dict[str, bytes] = {}
        self._sim_ns = 0
        self.pub_description = self.create_publisher(
            ROBOT_DESCRIPTION.msg_class, ROBOT_DESCRIPTION.name, ROBOT_DESCRIPTION.qos())
        self.pub_markers = self.create_publisher(MARKERS.msg_class, MARKERS.name,
                                                 MARKERS.qos())
        self.pub_goal = self.create_publisher(GOAL_POSE.msg_class, GOAL_POSE.name,
                                              GOAL_POSE.qos())
        # the periodic topics on a node no executor spins: DDS keeps the newest sample
        self._taps_node = Node(f"{node_name}_taps", context=self.context,
                               start_parameter_services=False, use_global_arguments=False)
        self._taps: dict[str, Any] = {}  # topic -> its newest-sample reader
        self._tap(ALWAYS)
        for spec in EVENTS:
            self.create_subscription(spec.msg_class, spec.name,
                                     lambda data, s=spec: self._on_event(s, data),
                                     spec.qos(), raw=True)
        self._client_goals: collections.deque[bytes] = (
            self.bridge.goals if self.bridge is not None else collections.deque())
        self._static_sent = False  # the URDF and /tf_static go out at the first tick
        self._timer = steady_timer(self, 1.0 / values["view_rate"], self._on_tick)

    # -- callbacks ---------------------------------------------------------------------
    def _publish_static(self) -> None:
        """The URDF (latched on DDS) and the static transforms (to Foxglove)."""
        self.pub_description.publish(String(data=self.scene.urdf))
        self._forward(self.scene.static(0))
        self._static_sent = True

    def _on_event(self, spec: Any, data: bytes) -> None:
        """A goal, a plan, diagnostics...: forwarded whole; goal and plan drawn too."""
        if self.bridge is not None:
            self.bridge.log(spec.name, data, self._sim_ns)
        self._show(self.scene.feed(spec.name, data))

    def _on_tick(self) -> None:
        """Take the newest sample of every periodic topic, forward it, redraw the robot,
        and pass the app's goals through the door."""
        if not self._static_sent:
            self._publish_static()
        self._tap(ALWAYS | (self.bridge.watched() if self.bridge is not None else set()))
        for spec in PERIODIC:
            sub = self._taps.get(spec.name)
            data = _newest(sub) if sub is not None else None
            if data is None:
                continue
            try:  # the door: bytes from any publisher on the topic
                self._on_sample(spec, data)
            except Exception as exc:
                self.health.reject(spec.name, f"{type(exc).__name__}: {exc}")
        if self.bridge is not None:
            self.bridge.server.broadcast_time(self._sim_ns)  # the app's clock: sim time
        while self._client_goals:
            self._on_client_goal(self._client_goals.popleft())

    def _on_sample(self, spec: Any, data: bytes) -> None:
        """The newest sample of a periodic topic: forwarded; the robot redrawn from the
        truth and the encoders."""
        stamp = leading_stamp_ns(data)
        out = self.scene.feed(spec.name, data)  # /tf, markers (truth); wheel angles
        if spec is GROUND_TRUTH:
            self._sim_ns = stamp
        self._show(out)
        self._newest[spec.name] = data
        if self.bridge is not None:
            self.bridge.log(spec.name, data, stamp)

    def _on_client_goal(self, data: bytes) -> None:
        """A /goal_pose from a Foxglove client: checked at the goal door, then sent on
        DDS (where the LQR checks it again); a refusal is told to the clients."""
        try:
            msg = deserialize_message(data, GOAL_POSE.msg_class)
            frame, position, orientation = convert.pose_stamped_fields(msg)
            validate_goal(frame, position, orientation, self._robot_xy(),
                          self.max_goal_distance)
        except Exception as exc:  # garbage bytes (rclpy's error) or a refused goal
            self.goals_rejected += 1
            why = str(exc) if isinstance(exc, GoalRejectedError) else \
                f"not a {GOAL_POSE.type} in CDR ({type(exc).__name__})"
            self._goal_status = Status("client goals", WARN, f"goal refused: {why}")
            self.health.reject(GOAL_POSE.name + " (Foxglove)", why)
            if self.bridge is not None:
                self.bridge.status(f"goal refused: {why}", error=True)
            return
        self.goals_accepted += 1
        self._goal_status = Status("client goals", OK, f"{self.goals_accepted} sent")
        self.pub_goal.publish(msg)

    # -- helpers -----------------------------------------------------------------------
    def _tap(self, wanted: set[str] | frozenset[str]) -> None:
        """Readers of depth 1 on the periodic topics in `wanted`, none on the others."""
        for spec in PERIODIC:
            sub = self._taps.get(spec.name)
            if spec.name in wanted and sub is None:
                self._taps[spec.name] = self._taps_node.create_subscription(
                    spec.msg_class, spec.name, lambda _m: None, _NEWEST_ONLY, raw=True)
            elif spec.name not in wanted and sub is not None:
                self._taps_node.destroy_subscription(self._taps.pop(spec.name))

    def _robot_xy(self) -> tuple[float, float]:
        data = self._newest.get(ODOM.name)
        if data is None:
            return (0.0, 0.0)
        p = deserialize_message(data, ODOM.msg_class).pose.pose.position
        return (p.x, p.y)

    def _show(self, out: list[tuple[Any, bytes]]) -> None:
        for spec, data in out:
            if spec is MARKERS:
                self.pub_markers.publish(data)
        self._forward(out)

    def _forward(self, out: list[tuple[Any, bytes]]) -> None:
        if self.bridge is None:
            return
        for spec, data in out:
            stamp = leading_stamp_ns(data) if spec is TF or spec is TF_STATIC else self._sim_ns
            self.bridge.log(spec.name, data, stamp)

    def _bridge_status(self) -> Status | None:
        if self.bridge is None:
            return None
        st = self._goal_status
        st.values["client input refused"] = self.bridge.refused
        if self.bridge.refused:
            st.values["last refusal"] = self.bridge.last_refusal
        return st

    def destroy_node(self) -> None:
        if self.bridge is not None:
            self.bridge.close()
            self.bridge = None
        self._taps_node.destroy_node()
        super().destroy_node()


_NEWEST_ONLY = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                          reliability=ReliabilityPolicy.BEST_EFFORT,
                          durability=DurabilityPolicy.VOLATILE)


def _newest(sub: Any) -> bytes | None:
    """The newest raw sample waiting on `sub`, if any (older ones are dropped)."""
    data = None
    handle = sub.handle
    with handle:
        while True:
            got = handle.take_message(sub.msg_type, True)
            if got is None:
                return data
            data = got[0]


def main(args: Any = None) -> int:
    """Console script twipr-viz (bringup starts it with --viz or --foxglove); a server
    that cannot listen is one line and exit 2."""
    import sys

    try:
        return run_node(lambda: VizNode(), args, kernels=False)
    except BridgeError as exc:
        print(f"twipr-viz: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    raise SystemExit(main())
