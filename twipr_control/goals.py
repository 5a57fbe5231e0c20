"""Goals validated at the door: every value of an outside goal is checked before use.

A goal arrives as plain numbers (the LQR node maps geometry_msgs/PoseStamped onto them):
frame id, position (x, y, z) [m] and orientation quaternion (x, y, z, w). It is accepted
only if the frame is `odom` (or empty), every value is finite, the quaternion is not
zero, and the goal lies within `max_distance` of the robot. The quaternion is normalised
before its yaw is read. A rejection names the field and the reason.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

from twipr_control.reference import GoalError
from twipr_msgs_py.geometry import quaternion_to_yaw_pitch

__all__ = ["ACCEPTED_FRAMES", "GoalRejectedError", "goal_fields", "validate_goal"]

ACCEPTED_FRAMES = ("odom", "")


class GoalRejectedError(GoalError):
    """A goal that fails a check at the door; `field` names the message field."""

    def __init__(self, field: str, reason: str) -> None:
        super().__init__(f"{field}: {reason}")
        self.field = field
        self.reason = reason


def validate_goal(frame_id: str, position: Sequence[float], orientation: Sequence[float],
                  robot_xy: Sequence[float], max_distance: float
                  ) -> tuple[float, float, float]:
    """The goal (X [m], Y [m], yaw [rad]) if it passes every check.

    Parameters
    ----------
    frame_id : the goal's header.frame_id.
    position : (x, y, z) [m] of pose.position.
    orientation : (x, y, z, w) of pose.orientation, any non-zero length.
    robot_xy : where the robot is (X, Y) [m]: the distance is measured from here.
    max_distance : farthest accepted goal [m].

    Raises
    ------
    GoalRejectedError : naming the first field that fails.
    """
    if frame_id not in ACCEPTED_FRAMES:
        raise GoalRejectedError("header.frame_id",
                           f"frame {frame_id!r}: goals must be in 'odom' (or empty)")
    for name, v in zip("xyz", position, strict=True):
        if not math.isfinite(v):
            raise GoalRejectedError(f"pose.position.{name}", f"not finite ({v!r})")
    for name, v in zip("xyzw", orientation, strict=True):
        if not math.isfinite(v):
            raise GoalRejectedError(f"pose.orientation.{name}", f"not finite ({v!r})")
    norm = math.hypot(*orientation)  # no overflow for huge components
    if not norm > 1e-9:
        raise GoalRejectedError("pose.orientation", "zero quaternion: no heading")
    qx, qy, qz, qw = (v / norm for v in orientation)
    X, Y = float(position[0]), float(position[1])
    distance = math.hypot(X - robot_xy[0], Y - robot_xy[1])
    if not distance <= max_distance:
        raise GoalRejectedError("pose.position", f"{distance:.3g} m from the robot, more than "
                                            f"reference.max_goal_distance = {max_distance:g} m")
    yaw, _pitch = quaternion_to_yaw_pitch(qx, qy, qz, qw)
    return X, Y, yaw


def goal_fields(frame: str, position: Any, orientation: Any,
                stamp_ns: int | None = None) -> dict[str, str]:
    """The goal as received, exactly (repr of each float), for /diagnostics: a client
    finds the verdict on its own goal by these values. With `stamp_ns` [ns] (the
    message's header stamp) the verdict names the message, not only its pose: an earlier
    verdict on the same pose (rejected before a reset) is not taken for a new one."""
    out = {"goal frame_id": frame}
    if stamp_ns is not None:
        out["goal stamp [ns]"] = str(int(stamp_ns))
    for name, v in zip(("x", "y", "z"), position, strict=True):
        out[f"goal position.{name}"] = repr(float(v))
    for name, v in zip(("x", "y", "z", "w"), orientation, strict=True):
        out[f"goal orientation.{name}"] = repr(float(v))
    return out
