"""The robot as a URDF, generated from the robot parameters (no ROS imports).

One model for every viewer (RViz, Foxglove) so that what they show is the simulated
robot: `base_link` sits on the wheel axle and pitches with the body; the body's centre
of mass is `l` above it; two continuous wheel joints `d` apart, wheels of radius `r`;
an IMU `imu_height` up the body axis. Masses and inertias are the plant's (J, K of a
wheel; I1, I2, I3 of the body). The body's depth and width are only drawn, the plant
has no such numbers: they are chosen from d and l.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from xml.sax.saxutils import quoteattr

from twipr_msgs_py.topics import (
    BASE_FRAME,
    IMU_FRAME,
    LEFT_JOINT,
    LEFT_WHEEL_FRAME,
    RIGHT_JOINT,
    RIGHT_WHEEL_FRAME,
)
from twipr_sim.params import RobotParams

__all__ = ["ROBOT_NAME", "BodyShape", "body_shape", "robot_urdf", "wheel_width"]

ROBOT_NAME = "twipr"


def wheel_width(robot: RobotParams) -> float:
    """Drawn width of a wheel [m] (0.4 r, at most a quarter of d)."""
    return min(0.4 * robot.r, 0.25 * robot.d)


@dataclass(frozen=True)
class BodyShape:
    """The drawn body: a box from the axle up to 2·l, centred on the body axis."""

    depth: float  # [m] along body x
    width: float  # [m] along body y
    height: float  # [m] along body z
    center_z: float  # [m] above the axle


def body_shape(robot: RobotParams) -> BodyShape:
    """The body box of `robot`: its centre at the centre of mass height l [m]."""
    height = 2.0 * robot.l
    width = max(robot.d - 2.0 * wheel_width(robot), 0.2 * robot.d)
    return BodyShape(depth=0.5 * height, width=width, height=height, center_z=robot.l)


def _f(v: float) -> str:
    return f"{v:.9g}"


def _inertial(mass: float, ixx: float, iyy: float, izz: float, z: float = 0.0) -> str:
    return (f'    <inertial>\n      <origin xyz="0 0 {_f(z)}" rpy="0 0 0"/>\n'
            f'      <mass value="{_f(mass)}"/>\n'
            f'      <inertia ixx="{_f(ixx)}" ixy="0" ixz="0" iyy="{_f(iyy)}" iyz="0" '
            f'izz="{_f(izz)}"/>\n    </inertial>\n')


def _geometry_link(name: str, geometry: str, origin: str, color: tuple[str, str],
                   inertial: str) -> str:
    visual = (f'    <visual>\n      <origin {origin}/>\n      <geometry>{geometry}</geometry>\n'
              f'      <material name={quoteattr(color[0])}><color rgba="{color[1]}"/>'
              f'</material>\n    </visual>\n')
    collision = (f'    <collision>\n      <origin {origin}/>\n'
                 f'      <geometry>{geometry}</geometry>\n    </collision>\n')
    return f'  <link name={quoteattr(name)}>\n{visual}{collision}{inertial}  </link>\n'


def robot_urdf(robot: RobotParams, imu_height: float = 0.1) -> str:
    """The URDF (XML text) of `robot`; `imu_height` [m] places imu_link on the body axis.

    Links: base_link (the body), left_wheel, right_wheel, imu_link. Joints:
    left_wheel_joint / right_wheel_joint (continuous, axis +y, at y = ±d/2) and a fixed
    imu joint. The wheel angles are the encoders' (relative to the body, /joint_states).
    """
    body = body_shape(robot)
    r, w = robot.r, wheel_width(robot)
    half_track = 0.5 * robot.d
    box = f'<box size="{_f(body.depth)} {_f(body.width)} {_f(body.height)}"/>'
    cyl = f'<cylinder radius="{_f(r)}" length="{_f(w)}"/>'
    # body: I1 roll (x), I2 pitch (y), I3 yaw (z) about its centre of mass
    parts = [
        f'<?xml version="1.0"?>\n<robot name="{ROBOT_NAME}">\n',
        _geometry_link(BASE_FRAME, box, f'xyz="0 0 {_f(body.center_z)}" rpy="0 0 0"',
                       ("body", "0.2 0.45 0.85 1"),
                       _inertial(robot.M, robot.I1, robot.I2, robot.I3, robot.l)),
    ]
    # a wheel: J about its axle (y), K about a diameter; the cylinder's axis is z, so it
    # is turned by 90 degrees about x
    wheel_origin = f'xyz="0 0 0" rpy="{_f(math.pi / 2)} 0 0"'
    for link, joint, y in ((LEFT_WHEEL_FRAME, LEFT_JOINT, half_track),
                           (RIGHT_WHEEL_FRAME, RIGHT_JOINT, -half_track)):
        parts.append(_geometry_link(link, cyl, wheel_origin, ("wheel", "0.1 0.1 0.1 1"),
                                    _inertial(robot.m, robot.K, robot.J, robot.K)))
        parts.append(
            f'  <joint name="{joint}" type="continuous">\n'
            f'    <parent link="{BASE_FRAME}"/>\n    <child link="{link}"/>\n'
            f'    <origin xyz="0 {_f(y)} 0" rpy="0 0 0"/>\n    <axis xyz="0 1 0"/>\n'
            f'  </joint>\n')
    parts.append(f'  <link name="{IMU_FRAME}"/>\n'
                 f'  <joint name="imu_joint" type="fixed">\n'
                 f'    <parent link="{BASE_FRAME}"/>\n    <child link="{IMU_FRAME}"/>\n'
                 f'    <origin xyz="0 0 {_f(imu_height)}" rpy="0 0 0"/>\n  </joint>\n')
    parts.append("</robot>\n")
    return "".join(parts)
