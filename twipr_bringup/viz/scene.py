"""What a viewer needs, derived from the graph's raw messages: /tf, /tf_static,
/robot_description and the markers.

`Scene` is fed the raw CDR bytes of /ground_truth/odom, /joint_states, /goal_pose and
/plan (as a recorder or a bridge receives them) and answers with (TopicSpec, exact CDR
bytes) to write or forward. The recorder puts them into every bag, the viz node on DDS
and on the Foxglove bridge: one derivation for both, so a bag and the live view agree.
"""

from __future__ import annotations

import struct

from rclpy.serialization import deserialize_message

from twipr_bringup.viz import markers, tf
from twipr_msgs_py import convert
from twipr_msgs_py.cdr import JointStateReader, leading_stamp_ns, serialize
from twipr_msgs_py.topics import (
    GOAL_POSE,
    GROUND_TRUTH,
    JOINT_STATES,
    MARKERS,
    PLAN,
    ROBOT_DESCRIPTION,
    TF,
    TF_STATIC,
    TopicSpec,
)
from twipr_sim.params import RobotParams, SensorParams
from twipr_sim.urdf import robot_urdf

__all__ = ["DEFAULT_TF_RATE", "Scene"]

_U32 = struct.Struct("<I")
_SEVEN = struct.Struct("<7d")

DEFAULT_TF_RATE = 100.0  # [Hz of sim time] /tf and robot markers in a bag
Output = list[tuple[TopicSpec, bytes]]



_PAIRING = 64
"""Encoder samples kept, and ground-truth samples held, while the two topics pair up."""

class Scene:
    """The viewer's topics of one robot.

    Parameters
    ----------
    robot : the simulated robot (its shape and size).
    sensors : where the IMU sits (imu_height).
    tf_rate : /tf and robot markers per second of sim time [Hz]; 0 = on every
        /ground_truth/odom message (the caller throttles).
    """

    def __init__(self, robot: RobotParams, sensors: SensorParams,
                 tf_rate: float = DEFAULT_TF_RATE) -> None:
        self.robot = robot
        self.urdf = robot_urdf(robot, sensors.imu_height)
        self._static = tf.static_transforms(sensors.imu_height)
        self._period_ns = round(1e9 / tf_rate) if tf_rate > 0 else 0
        self._next_ns = -1  # stamp of the next /tf due [ns]
        self._wheels = (0.0, 0.0)  # newest encoder angles [rad]
        # the wheels of each /tf are the encoders of the same stamp: messages of the two
        # topics arrive in either order, so each side waits (briefly) for the other
        self._wheels_at: dict[int, tuple[float, float]] = {}  # stamp [ns] -> angles [rad]
        self._wheels_ns = -1  # stamp of the newest encoder sample [ns] (-1: none yet)
        self._waiting: list[tuple[int, float, float, tuple[float, ...]]] = []  # truth due
        self._joints = JointStateReader(
            convert.joint_state(0, convert.WHEEL_JOINTS, position=[0.0, 0.0],
                                velocity=[0.0, 0.0]), field="position")
        self._odom_cls = GROUND_TRUTH.msg_class
        self._robot_markers = markers.RobotMarkers(robot)
        self._goal_cls = GOAL_POSE.msg_class
        self._plan_cls = PLAN.msg_class
        self.pose: tuple[float, float, tuple[float, float, float, float]] | None = None

    def static(self, stamp_ns: int) -> Output:
        """/robot_description and /tf_static, stamped `stamp_ns` [ns]."""
        return [(ROBOT_DESCRIPTION, tf.encode_string(self.urdf)),
                (TF_STATIC, tf.encode_tf(stamp_ns, self._static))]

    def feed(self, topic: str, data: bytes) -> Output:
        """What the raw message `data` of `topic` gives (often nothing). Raises
        ValueError (or rclpy's errors) for bytes that are no message of the topic."""
        if topic == JOINT_STATES.name:
            self._wheels = self._joints.read(data)[1]  # type: ignore[assignment]
            stamp = leading_stamp_ns(data)
            self._wheels_at[stamp] = self._wheels
            self._wheels_ns = max(self._wheels_ns, stamp)
            if len(self._wheels_at) > _PAIRING:
                del self._wheels_at[next(iter(self._wheels_at))]  # the oldest (in order)
            out: Output = []
            while self._waiting and (self._waiting[0][0] <= stamp
                                     or len(self._waiting) > _PAIRING):
                out += self._robot(*self._waiting.pop(0))
            return out
        if topic == GROUND_TRUTH.name:
            return self._on_truth(data)
        if topic == GOAL_POSE.name:
            g = deserialize_message(data, self._goal_cls)
            _frame, position, orientation = convert.pose_stamped_fields(g)
            return [(MARKERS, serialize(markers.goal_markers(
                leading_stamp_ns(data), position, orientation)))]
        if topic == PLAN.name:
            p = deserialize_message(data, self._plan_cls)
            xy = [(s.pose.position.x, s.pose.position.y) for s in p.poses]
            return [(MARKERS, serialize(markers.plan_markers(leading_stamp_ns(data), xy)))]
        return []

    def _on_truth(self, data: bytes) -> Output:
        stamp = leading_stamp_ns(data)
        if self._period_ns:
            if stamp < self._next_ns:
                return []
            self._next_ns = (stamp // self._period_ns + 1) * self._period_ns
        X, Y, q = self._odom_pose(data)
        self.pose = (X, Y, q)
        if 0 <= self._wheels_ns < stamp:
            self._waiting.append((stamp, X, Y, q))  # its encoders are still on their way
            return []
        return self._robot(stamp, X, Y, q)

    def _robot(self, stamp: int, X: float, Y: float, q: tuple[float, ...]) -> Output:
        """/tf and the robot's markers at `stamp` [ns], the wheels from that stamp's
        encoders (the newest ones when those never came)."""
        wheels = self._wheels_at.get(stamp, self._wheels)
        transforms = tf.robot_transforms(self.robot, X, Y, q, *wheels)
        return [(TF, tf.encode_tf(stamp, transforms)),
                (MARKERS, self._robot_markers.bytes(stamp, X, Y, q))]

    def _odom_pose(self, data: bytes) -> tuple[float, float, tuple[float, float, float, float]]:
        """(X, Y, orientation) of nav_msgs/Odometry bytes: read in place (past the two
        frame id strings) when little endian and exactly sized, else deserialized."""
        if data[1] == 1 and len(data) >= 24:
            off = 12  # header, stamp
            for _ in range(2):  # header.frame_id, child_frame_id
                off += (-(off - 4)) % 4
                off += 4 + _U32.unpack_from(data, off)[0]
            off += (-(off - 4)) % 8  # pose.pose.position: doubles
            # the rest: covariance (36), twist (6 + 36 doubles); nothing else may follow
            if len(data) == off + 8 * (7 + 36 + 6 + 36):
                X, Y, _z, qx, qy, qz, qw = _SEVEN.unpack_from(data, off)
                return X, Y, (qx, qy, qz, qw)
        odom = deserialize_message(data, self._odom_cls)
        p, o = odom.pose.pose.position, odom.pose.pose.orientation
        return p.x, p.y, (o.x, o.y, o.z, o.w)
