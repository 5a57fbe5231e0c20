"""Angles, orientations and time stamps as plain numbers (no ROS imports).

One definition of each convention the project uses: angles wrap to (−π, π]; the
orientation of the body is R = Rz(yaw)·Ry(pitch) (roll 0), carried as a quaternion
(x, y, z, w); time stamps are integer nanoseconds, seconds in the cores.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

__all__ = [
    "NS_PER_S",
    "ns_to_s",
    "quaternion_to_yaw_pitch",
    "s_to_ns",
    "wrap_angle",
    "wrap_angles",
    "yaw_pitch_to_quaternion",
]

TAU = 2.0 * math.pi
NS_PER_S = 1_000_000_000


def wrap_angle(a: float) -> float:
    """Angle `a` [rad] wrapped to (−π, π] [rad]."""
    w = math.remainder(a, TAU)
    return w + TAU if w <= -math.pi else w


def wrap_angles(a: Any) -> np.ndarray:
    """Array version of `wrap_angle`: every angle [rad] wrapped to (−π, π] [rad]."""
    w = np.remainder(np.asarray(a, dtype=float) + math.pi, TAU) - math.pi  # [−π, π)
    return np.where(w <= -math.pi, w + TAU, w)


def yaw_pitch_to_quaternion(yaw: float, pitch: float) -> tuple[float, float, float, float]:
    """(yaw, pitch) [rad] -> quaternion (x, y, z, w) of R = Rz(yaw)·Ry(pitch), roll 0."""
    cy, sy = math.cos(0.5 * yaw), math.sin(0.5 * yaw)
    cp, sp = math.cos(0.5 * pitch), math.sin(0.5 * pitch)
    return (-sy * sp, cy * sp, sy * cp, cy * cp)


def quaternion_to_yaw_pitch(x: float, y: float, z: float, w: float) -> tuple[float, float]:
    """Quaternion (x, y, z, w) -> (yaw, pitch) [rad] (ZYX Euler angles, roll ignored)."""
    sinp = 2.0 * (w * y - z * x)
    pitch = math.copysign(math.pi / 2, sinp) if abs(sinp) >= 1.0 else math.asin(sinp)
    yaw = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return yaw, pitch


def s_to_ns(t: float) -> int:
    """Seconds [s] -> integer nanoseconds (rounded)."""
    return round(t * NS_PER_S)


def ns_to_s(ns: int) -> float:
    """Integer nanoseconds -> seconds [s]."""
    return ns * 1e-9
