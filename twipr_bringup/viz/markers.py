"""visualization_msgs/MarkerArray of the robot, its goal and its plan, in frame odom.

RViz with fixed frame `odom` shows these without /tf (which cannot go on DDS here). The
shapes are the URDF's (twipr_sim.urdf): the body box centred `l` above the axle, pitched
with the body, the wheels on the axle `d` apart. Each marker has its own namespace and
id, so a message holding only some of them leaves the others in place.
"""

from __future__ import annotations

import math
import struct
from collections.abc import Sequence
from typing import Any

from geometry_msgs.msg import Point
from visualization_msgs.msg import Marker, MarkerArray

from twipr_msgs_py.convert import ns_to_stamp
from twipr_msgs_py.topics import ODOM_FRAME
from twipr_sim.params import RobotParams
from twipr_sim.urdf import body_shape, wheel_width

__all__ = ["RobotMarkers", "goal_markers", "plan_markers", "robot_markers", "rotate"]

Quat = tuple[float, float, float, float]  # (x, y, z, w)

_BODY_RGBA = (0.2, 0.45, 0.85, 1.0)
_WHEEL_RGBA = (0.1, 0.1, 0.1, 1.0)
_GOAL_RGBA = (0.1, 0.8, 0.2, 1.0)
_PLAN_RGBA = (1.0, 0.6, 0.0, 1.0)
_HALF_X = (math.sqrt(0.5), 0.0, 0.0, math.sqrt(0.5))  # +90 deg about x (cylinder axis -> y)


def _mul(a: Quat, b: Quat) -> Quat:
    ax, ay, az, aw = a
    bx, by, bz, bw = b
    return (aw * bx + ax * bw + ay * bz - az * by, aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw, aw * bw - ax * bx - ay * by - az * bz)


def rotate(q: Quat, v: Sequence[float]) -> tuple[float, float, float]:
    """The vector `v` rotated by the unit quaternion `q` (x, y, z, w)."""
    x, y, z, _ = _mul(_mul(q, (v[0], v[1], v[2], 0.0)), (-q[0], -q[1], -q[2], q[3]))
    return (x, y, z)


def _marker(stamp_ns: int, ns: str, kind: int, rgba: Sequence[float]) -> Any:
    m = Marker()
    m.header.stamp = ns_to_stamp(stamp_ns)
    m.header.frame_id = ODOM_FRAME
    m.ns = ns
    m.id = 0
    m.type = kind
    m.action = Marker.ADD
    m.color.r, m.color.g, m.color.b, m.color.a = (float(c) for c in rgba)
    m.pose.orientation.w = 1.0
    return m


def _place(m: Any, position: Sequence[float], q: Quat) -> None:
    p, o = m.pose.position, m.pose.orientation
    p.x, p.y, p.z = (float(v) for v in position)
    o.x, o.y, o.z, o.w = (float(v) for v in q)


def robot_markers(stamp_ns: int, robot: RobotParams, X: float, Y: float, q: Quat
                  ) -> Any:
    """MarkerArray of the body and both wheels at pose (X, Y [m], orientation `q`)."""
    body = body_shape(robot)
    axle = (X, Y, robot.r)
    out = MarkerArray()
    m = _marker(stamp_ns, "twipr/body", Marker.CUBE, _BODY_RGBA)
    c = rotate(q, (0.0, 0.0, body.center_z))
    _place(m, (axle[0] + c[0], axle[1] + c[1], axle[2] + c[2]), q)
    m.scale.x, m.scale.y, m.scale.z = body.depth, body.width, body.height
    out.markers.append(m)
    for ns, side in (("twipr/left_wheel", 1.0), ("twipr/right_wheel", -1.0)):
        m = _marker(stamp_ns, ns, Marker.CYLINDER, _WHEEL_RGBA)
        off = rotate(q, (0.0, side * 0.5 * robot.d, 0.0))
        _place(m, (axle[0] + off[0], axle[1] + off[1], axle[2] + off[2]), _mul(q, _HALF_X))
        m.scale.x = m.scale.y = 2.0 * robot.r
        m.scale.z = wheel_width(robot)
        out.markers.append(m)
    return out


class RobotMarkers:
    """`robot_markers` as exact CDR bytes, fast: the message is serialized once and its
    stamps, positions and orientations are patched in place (a few µs instead of a
    message build and a serialization). `bytes(stamp_ns, X, Y, q)` equals
    `cdr.serialize(robot_markers(stamp_ns, robot, X, Y, q))`."""

    _FIELDS = ("position.x", "position.y", "position.z", "orientation.x", "orientation.y",
               "orientation.z", "orientation.w")

    def __init__(self, robot: RobotParams) -> None:
        from twipr_msgs_py.cdr import serialize

        self.robot = robot
        msg = robot_markers(0, robot, 0.0, 0.0, (0.0, 0.0, 0.0, 1.0))
        self._n = len(msg.markers)
        for i, m in enumerate(msg.markers):  # sentinels, each once in the bytes
            m.header.stamp.sec = 1_987_654_000 + i
            m.header.stamp.nanosec = 987_654_000 + i
            for j, name in enumerate(self._FIELDS):
                part, attr = name.split(".")
                setattr(getattr(m.pose, part), attr, -1.234567891e7 - 1000.0 * i - j)
        data = serialize(msg)
        self._stamps = [_find(data, struct.pack("<iI", 1_987_654_000 + i, 987_654_000 + i))
                        for i in range(self._n)]
        self._poses = [_find(data, struct.pack("<7d", *(-1.234567891e7 - 1000.0 * i - j
                                                        for j in range(7))))
                       for i in range(self._n)]
        self._buf = bytearray(data)

    def bytes(self, stamp_ns: int, X: float, Y: float, q: Quat) -> bytes:
        """The exact CDR bytes of the robot's markers at pose (X, Y [m], orientation q)."""
        body = body_shape(self.robot)
        r, half = self.robot.r, 0.5 * self.robot.d
        c = rotate(q, (0.0, 0.0, body.center_z))
        left, right = rotate(q, (0.0, half, 0.0)), rotate(q, (0.0, -half, 0.0))
        wheel_q = _mul(q, _HALF_X)
        poses = ((X + c[0], Y + c[1], r + c[2], *q),
                 (X + left[0], Y + left[1], r + left[2], *wheel_q),
                 (X + right[0], Y + right[1], r + right[2], *wheel_q))
        sec, nanosec = divmod(int(stamp_ns), 1_000_000_000)
        buf = self._buf
        for off in self._stamps:
            _STAMP.pack_into(buf, off, sec, nanosec)
        for off, pose in zip(self._poses, poses, strict=True):
            _POSE.pack_into(buf, off, *pose)
        return bytes(buf)


_STAMP = struct.Struct("<iI")
_POSE = struct.Struct("<7d")


def _find(data: bytes, pattern: bytes) -> int:
    if data.count(pattern) != 1:
        raise RuntimeError("cannot locate a marker field in its CDR bytes")
    return data.index(pattern)


def goal_markers(stamp_ns: int, position: Sequence[float], orientation: Quat) -> Any:
    """MarkerArray with an arrow at the goal (position [m], orientation as sent)."""
    m = _marker(stamp_ns, "twipr/goal", Marker.ARROW, _GOAL_RGBA)
    _place(m, position, orientation)
    m.scale.x, m.scale.y, m.scale.z = 0.15, 0.02, 0.02
    return MarkerArray(markers=[m])


def plan_markers(stamp_ns: int, xy: Sequence[tuple[float, float]]) -> Any:
    """MarkerArray with the planned path as a line strip on the floor (X, Y [m])."""
    m = _marker(stamp_ns, "twipr/plan", Marker.LINE_STRIP, _PLAN_RGBA)
    m.scale.x = 0.005
    m.points = [Point(x=float(x), y=float(y), z=0.0) for x, y in xy]
    return MarkerArray(markers=[m])
