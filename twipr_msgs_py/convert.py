"""Converters between standard messages and plain numbers (seconds, floats, arrays).

Nodes call these so the cores never see a ROS type. Stamps become seconds here; angles
are radians. Conversions are exact where the message allows (float64 fields).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from builtin_interfaces.msg import Time as TimeMsg
from geometry_msgs.msg import PoseStamped, Quaternion
from nav_msgs.msg import Odometry
from sensor_msgs.msg import Imu, JointState

from twipr_msgs_py.geometry import quaternion_to_yaw_pitch, yaw_pitch_to_quaternion
from twipr_msgs_py.topics import LEFT_JOINT, RIGHT_JOINT

WHEEL_JOINTS = [LEFT_JOINT, RIGHT_JOINT]

# The float64 fields patched (`cdr.CdrTemplate`) and read (`cdr.FieldReader`) of
# nav_msgs/Odometry (/odom and /ground_truth/odom): X, Y [m], quaternion (yaw, pitch),
# x_dot [m/s], pitch rate, yaw rate [rad/s].
ODOM_FIELDS = (
    "pose.pose.position.x", "pose.pose.position.y", "pose.pose.orientation.x",
    "pose.pose.orientation.y", "pose.pose.orientation.z", "pose.pose.orientation.w",
    "twist.twist.linear.x", "twist.twist.angular.y", "twist.twist.angular.z",
)
# Patched fields of sensor_msgs/Imu on /imu/data_raw (the plant's MPU6050 sample): gyro
# (x, y, z) [rad/s], then specific force (x, y, z) [m/s^2].
IMU_RAW_FIELDS = (
    "angular_velocity.x", "angular_velocity.y", "angular_velocity.z",
    "linear_acceleration.x", "linear_acceleration.y", "linear_acceleration.z",
)


def stamp_to_ns(stamp: TimeMsg) -> int:
    """Header stamp -> integer nanoseconds (exact)."""
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def ns_to_stamp(ns: int) -> TimeMsg:
    """Integer nanoseconds -> header stamp (exact)."""
    sec, nanosec = divmod(int(ns), 1_000_000_000)
    return TimeMsg(sec=sec, nanosec=nanosec)


def stamp_to_sec(stamp: TimeMsg) -> float:
    """Header stamp -> seconds [s]."""
    return stamp.sec + stamp.nanosec * 1e-9


def step_to_ns(k: int, period_ns: int) -> int:
    """Time of current-loop step k in integer nanoseconds (no float drift)."""
    return int(k) * int(period_ns)


def quaternion_msg(yaw: float, pitch: float) -> Quaternion:
    x, y, z, w = yaw_pitch_to_quaternion(yaw, pitch)
    return Quaternion(x=x, y=y, z=z, w=w)


def joint_state(
    stamp_ns: int,
    names: Sequence[str],
    position: Sequence[float] = (),
    velocity: Sequence[float] = (),
    effort: Sequence[float] = (),
) -> JointState:
    """Build a JointState (used for wheel encoders, motor currents and voltages)."""
    msg = JointState()
    msg.header.stamp = ns_to_stamp(stamp_ns)
    msg.name = list(names)
    msg.position = [float(v) for v in position]
    msg.velocity = [float(v) for v in velocity]
    msg.effort = [float(v) for v in effort]
    return msg


def wheel_efforts(msg: JointState) -> tuple[float, float]:
    """(left, right) values of `effort` of a two-wheel JointState, matched by joint name."""
    if list(msg.name) == WHEEL_JOINTS:
        return float(msg.effort[0]), float(msg.effort[1])
    values = dict(zip(msg.name, msg.effort, strict=True))
    return float(values[LEFT_JOINT]), float(values[RIGHT_JOINT])


def odometry(
    stamp_ns: int,
    X: float,
    Y: float,
    yaw: float,
    pitch: float,
    x_dot: float,
    pitch_rate: float,
    yaw_rate: float,
    frame_id: str = "odom",
    child_frame_id: str = "base_link",
) -> Odometry:
    """Odometry with pose (X, Y [m], yaw/pitch [rad]) and twist in base_link.

    twist.linear.x = forward speed ẋ [m/s], twist.angular.y = θ̇, twist.angular.z = ψ̇
    [rad/s].
    """
    msg = Odometry()
    msg.header.stamp = ns_to_stamp(stamp_ns)
    msg.header.frame_id = frame_id
    msg.child_frame_id = child_frame_id
    msg.pose.pose.position.x = float(X)
    msg.pose.pose.position.y = float(Y)
    msg.pose.pose.orientation = quaternion_msg(yaw, pitch)
    msg.twist.twist.linear.x = float(x_dot)
    msg.twist.twist.angular.y = float(pitch_rate)
    msg.twist.twist.angular.z = float(yaw_rate)
    return msg


def odometry_values(msg: Odometry) -> tuple[float, float, float, float, float, float, float]:
    """Odometry -> (X, Y, yaw, pitch, x_dot, pitch_rate, yaw_rate) in SI units."""
    p, q, tw = msg.pose.pose.position, msg.pose.pose.orientation, msg.twist.twist
    return odometry_fields_values(p.x, p.y, q.x, q.y, q.z, q.w, tw.linear.x, tw.angular.y,
                                  tw.angular.z)


def odometry_fields_values(x: float, y: float, qx: float, qy: float, qz: float, qw: float,
                           x_dot: float, pitch_rate: float, yaw_rate: float
                           ) -> tuple[float, float, float, float, float, float, float]:
    """The fields of `twipr_msgs_py.node.ODOM_FIELDS` (as a `cdr.FieldReader` reads them
    from raw bytes) -> (X, Y, yaw, pitch, x_dot, pitch_rate, yaw_rate), as
    `odometry_values`."""
    yaw, pitch = quaternion_to_yaw_pitch(qx, qy, qz, qw)
    return (x, y, yaw, pitch, x_dot, pitch_rate, yaw_rate)


def imu(
    stamp_ns: int,
    gyro: Sequence[float],
    accel: Sequence[float],
    frame_id: str = "imu_link",
    pitch: float | None = None,
) -> Imu:
    """Imu message; orientation is marked unknown (covariance[0] = -1) unless pitch given."""
    msg = Imu()
    msg.header.stamp = ns_to_stamp(stamp_ns)
    msg.header.frame_id = frame_id
    msg.angular_velocity.x, msg.angular_velocity.y, msg.angular_velocity.z = map(float, gyro)
    a = msg.linear_acceleration
    a.x, a.y, a.z = map(float, accel)
    if pitch is None:
        msg.orientation_covariance[0] = -1.0
    else:
        msg.orientation = quaternion_msg(0.0, pitch)
    return msg


def imu_values(msg: Imu) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
    """Imu -> (gyro (x, y, z) [rad/s], accel (x, y, z) [m/s^2])."""
    w, a = msg.angular_velocity, msg.linear_acceleration
    return (w.x, w.y, w.z), (a.x, a.y, a.z)


def goal_values(msg: PoseStamped) -> tuple[float, float, float]:
    """PoseStamped goal -> (X [m], Y [m], yaw [rad]) in the message's frame."""
    p, q = msg.pose.position, msg.pose.orientation
    yaw, _ = quaternion_to_yaw_pitch(q.x, q.y, q.z, q.w)
    return p.x, p.y, yaw


def pose_stamped_fields(msg: PoseStamped
                        ) -> tuple[str, tuple[float, float, float],
                                   tuple[float, float, float, float]]:
    """PoseStamped -> (frame_id, position (x, y, z) [m], orientation (x, y, z, w)), raw."""
    p, q = msg.pose.position, msg.pose.orientation
    return msg.header.frame_id, (p.x, p.y, p.z), (q.x, q.y, q.z, q.w)


def goal_pose(X: float, Y: float, yaw: float, stamp_ns: int = 0, frame_id: str = "odom"
              ) -> PoseStamped:
    """PoseStamped goal as RViz's "2D Goal Pose" tool sends it (frame odom)."""
    msg = PoseStamped()
    msg.header.stamp = ns_to_stamp(stamp_ns)
    msg.header.frame_id = frame_id
    msg.pose.position.x = float(X)
    msg.pose.position.y = float(Y)
    msg.pose.orientation = quaternion_msg(yaw, 0.0)
    return msg


def path(stamp_ns: int, poses: Sequence[tuple[float, float, float]], frame_id: str = "odom"
         ) -> Any:
    """nav_msgs/Path of (X [m], Y [m], yaw [rad]) poses, all stamped `stamp_ns` (RViz)."""
    from nav_msgs.msg import Path

    msg = Path()
    msg.header.stamp = ns_to_stamp(stamp_ns)
    msg.header.frame_id = frame_id
    out = []
    for X, Y, yaw in poses:
        out.append(goal_pose(X, Y, yaw, stamp_ns, frame_id))
    msg.poses = out
    return msg
