"""The outer loop's ports, wired the same way on every node that is the graph's LQR.

`twipr_control.lqr_node.LqrNode` and a controller hosted in its place
(`twipr_bringup.controller.host_node`) speak the same interface: they take /odom and
/goal_pose, and publish the wheels' current setpoints (tagged with the run id, so the
current loops take only this run's) and /plan.
"""

from __future__ import annotations

from typing import Any

from twipr_msgs_py import convert
from twipr_msgs_py.cdr import CdrTemplate, FieldReader
from twipr_msgs_py.topics import CURRENT_SETPOINTS, GOAL_POSE, ODOM, PLAN

__all__ = ["wire_outer_loop_ports"]


def wire_outer_loop_ports(node: Any) -> None:
    """Create on `node` (a GraphNode with `_on_odom` and `_on_goal` callbacks): the setpoint
    template `_sp_t` and publisher `pub_sp`, `pub_plan`, and the subscriptions `sub_odom`
    and `sub_goal`. /odom comes as raw bytes (400 Hz, on the lockstep chain): `_odom_reader`
    reads its `convert.ODOM_FIELDS`."""
    node._sp_t = node.tagged(convert.joint_state(0, convert.WHEEL_JOINTS, effort=[0.0, 0.0]),
                             lambda m: CdrTemplate(m, ["effort[0]", "effort[1]"]))
    node.pub_sp = node.create_publisher(CURRENT_SETPOINTS.msg_class, CURRENT_SETPOINTS.name,
                                        CURRENT_SETPOINTS.qos())
    node.pub_plan = node.create_publisher(PLAN.msg_class, PLAN.name, PLAN.qos())
    node._odom_reader = FieldReader(convert.odometry(0, 0, 0, 0, 0, 0, 0, 0),
                                     convert.ODOM_FIELDS)
    node.sub_odom = node.create_subscription(ODOM.msg_class, ODOM.name, node._on_odom,
                                             ODOM.qos(), raw=True)
    node.sub_goal = node.create_subscription(GOAL_POSE.msg_class, GOAL_POSE.name,
                                             node._on_goal, GOAL_POSE.qos())
