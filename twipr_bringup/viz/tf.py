"""tf2_msgs/msg/TFMessage as exact CDR bytes, and the robot's transforms (no ROS imports).

tf2_msgs is not among the PyPI wheels, so /tf cannot be published on DDS here; bags and
the Foxglove bridge carry it as bytes. A TFMessage is a CDR sequence of
geometry_msgs/TransformStamped (Header, child_frame_id, Vector3, Quaternion), encoded
here by hand, little endian, with exactly rosidl's alignment (every field aligned to its
size, counted from the end of the 4-byte encapsulation header), so that rosbags (strict
about sizes), Foxglove and rclpy on a full ROS install decode it. The schema text is the
real .msg (twipr_bringup.bag.schema knows it).
"""

from __future__ import annotations

import math
import struct
from collections.abc import Sequence
from dataclasses import dataclass

from twipr_msgs_py.topics import (
    BASE_FRAME,
    IMU_FRAME,
    LEFT_WHEEL_FRAME,
    ODOM_FRAME,
    RIGHT_WHEEL_FRAME,
)
from twipr_sim.params import RobotParams

__all__ = ["Transform", "encode_string", "encode_tf", "robot_transforms",
           "static_transforms"]

_HEADER = b"\x00\x01\x00\x00"  # CDR little endian, no options
_U32 = struct.Struct("<I")
_STAMP = struct.Struct("<iI")
_SEVEN = struct.Struct("<7d")


@dataclass(frozen=True)
class Transform:
    """One parent -> child transform: translation [m] and rotation (x, y, z, w)."""

    parent: str
    child: str
    translation: tuple[float, float, float]
    rotation: tuple[float, float, float, float]


class _Out:
    """A CDR byte buffer that aligns relative to the encapsulation header's end."""

    def __init__(self) -> None:
        self.buf = bytearray(_HEADER)

    def align(self, n: int) -> None:
        self.buf += bytes((-(len(self.buf) - 4)) % n)

    def u32(self, v: int) -> None:
        self.align(4)
        self.buf += _U32.pack(v)

    def string(self, text: str) -> None:
        raw = text.encode("utf-8")
        self.u32(len(raw) + 1)
        self.buf += raw + b"\x00"


def encode_tf(stamp_ns: int, transforms: Sequence[Transform]) -> bytes:
    """The exact CDR bytes of a tf2_msgs/msg/TFMessage, every transform stamped
    `stamp_ns` [ns]."""
    out = _Out()
    out.u32(len(transforms))
    sec, nanosec = divmod(int(stamp_ns), 1_000_000_000)
    for t in transforms:
        out.align(4)
        out.buf += _STAMP.pack(sec, nanosec)
        out.string(t.parent)
        out.string(t.child)
        out.align(8)
        out.buf += _SEVEN.pack(*t.translation, *t.rotation)
    return bytes(out.buf)


def encode_string(text: str) -> bytes:
    """The exact CDR bytes of a std_msgs/msg/String."""
    out = _Out()
    out.string(text)
    return bytes(out.buf)


def _about_y(angle: float) -> tuple[float, float, float, float]:
    return (0.0, math.sin(0.5 * angle), 0.0, math.cos(0.5 * angle))


def robot_transforms(robot: RobotParams, X: float, Y: float, quaternion: Sequence[float],
                     phi_left: float, phi_right: float) -> tuple[Transform, ...]:
    """odom -> base_link (on the axle, r above the floor, oriented by `quaternion`
    (x, y, z, w): yaw and pitch) and base_link -> each wheel (angle [rad] relative to
    the body, as the encoders measure it)."""
    half = 0.5 * robot.d
    q = tuple(float(v) for v in quaternion)
    return (
        Transform(ODOM_FRAME, BASE_FRAME, (float(X), float(Y), robot.r), q),  # type: ignore[arg-type]
        Transform(BASE_FRAME, LEFT_WHEEL_FRAME, (0.0, half, 0.0), _about_y(phi_left)),
        Transform(BASE_FRAME, RIGHT_WHEEL_FRAME, (0.0, -half, 0.0), _about_y(phi_right)),
    )


def static_transforms(imu_height: float) -> tuple[Transform, ...]:
    """The fixed part: base_link -> imu_link, `imu_height` [m] up the body axis."""
    return (Transform(BASE_FRAME, IMU_FRAME, (0.0, 0.0, float(imu_height)),
                      (0.0, 0.0, 0.0, 1.0)),)
