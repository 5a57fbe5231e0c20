"""twipr_viz over DDS, as RViz sees it: the URDF latched on /robot_description, and the
robot, the goal and the plan as markers in frame odom, following the ground truth."""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from typing import Any

import pytest
from harness import FILE_ARGS, Harness

from twipr_bringup.viz.viz_node import VizNode
from twipr_msgs_py import convert
from twipr_msgs_py.topics import (
    GOAL_POSE,
    GROUND_TRUTH,
    JOINT_STATES,
    MARKERS,
    PLAN,
    ROBOT_DESCRIPTION,
)

pytestmark = pytest.mark.ros


def _body(markers: list[Any]) -> Any | None:
    for array in reversed(markers):
        for m in array.markers:
            if m.ns == "twipr/body":
                return m
    return None


def test_viz_node_shows_the_robot_over_dds(ctx: Any) -> None:
    node = VizNode(context=ctx, cli_args=[*FILE_ARGS, "-p", "view_rate:=50.0",
                                          "-p", "robot.com_height:=0.1"])
    h = Harness(ctx, [node])
    try:
        desc = h.listen(ROBOT_DESCRIPTION)  # latched: a late reader gets it
        markers = h.listen(MARKERS)
        gt_pub, js_pub = h.pub(GROUND_TRUTH), h.pub(JOINT_STATES)
        goal_pub, plan_pub = h.pub(GOAL_POSE), h.pub(PLAN)
        assert h.spin_until(lambda: bool(desc))
        body = ET.fromstring(desc[0].data).find("link[@name='base_link']/inertial/origin")
        assert body.get("xyz") == "0 0 0.1"  # the node's robot parameters
        # bytes that are no Odometry on the truth's topic: rejected at the door, counted

        def garbage_rejected() -> bool:
            gt_pub.publish(b"\x00\x01\x00\x00 no odometry")
            entry = node.health.inputs.get(GROUND_TRUTH.name)
            return entry is not None and entry.rejected > 0

        assert h.spin_until(garbage_rejected)
        # the robot at X = 0.4 m, leaning forward by 0.1 rad; the viewer takes the newest
        pitch = 0.1

        def truth_seen() -> bool:
            gt_pub.publish(convert.odometry(2_500_000, 0.4, 0.0, 0.0, pitch, 0.0, 0.0, 0.0))
            js_pub.publish(convert.joint_state(2_500_000, convert.WHEEL_JOINTS, [1.0, 1.0],
                                               [0.0, 0.0]))
            b = _body(markers)
            return b is not None and b.pose.position.x > 0.4

        assert h.spin_until(truth_seen)
        b = _body(markers)
        assert b.header.frame_id == "odom"
        # the body's centre is l up the pitched axis from the axle (r above the floor)
        assert b.pose.position.x == pytest.approx(0.4 + 0.1 * math.sin(pitch))
        assert b.pose.position.z == pytest.approx(0.033 + 0.1 * math.cos(pitch))
        namespaces = {m.ns for a in markers for m in a.markers}
        assert {"twipr/left_wheel", "twipr/right_wheel"} <= namespaces

        def goal_and_plan_seen() -> bool:
            goal_pub.publish(convert.goal_pose(1.0, 0.5, 0.0))
            plan_pub.publish(convert.path(0, [(0.0, 0.0, 0.0), (1.0, 0.5, 0.0)]))
            got = {m.ns for a in markers for m in a.markers}
            return {"twipr/plan", "twipr/goal"} <= got

        assert h.spin_until(goal_and_plan_seen)
        line = next(m for a in markers for m in a.markers if m.ns == "twipr/plan")
        assert [(p.x, p.y) for p in line.points] == [(0.0, 0.0), (1.0, 0.5)]
    finally:
        node.destroy_node()
