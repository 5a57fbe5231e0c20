"""Safety limits shared by the plant, the controllers and the metrics: the crash angle.

The crash angle is measured from gravity (not from the floor normal), so a robot on a
slope is judged by how far it leans from upright.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import ClassVar

from twipr_msgs_py.params.schema import Section, param


@dataclass(frozen=True)
class SafetyParams(Section):
    """Fall detection (like ArduPilot's CRASH_ANGLE)."""

    SECTION: ClassVar[str] = "safety"

    crash_angle: float = param(
        math.radians(30.0), "rad", "|pitch from gravity| beyond which the robot counts as "
        "fallen: the controllers disarm (0 A, 0 V) and /diagnostics says ERROR 'fallen'",
        0.05, math.pi / 2)


def upright_pitch(yaw: float, floor_slope: float) -> float:
    """The pitch from the floor normal at which the body stands upright [rad].

    The world's up direction projected into the body's pitch plane (heading ĥ, floor
    normal ẑ) has the components (sin α cos ψ, cos α), so upright is
    θ = atan(tan α cos ψ): +α facing uphill, −α downhill, 0 across the slope.

    Parameters
    ----------
    yaw : float
        Heading ψ [rad] in odom.
    floor_slope : float
        Floor angle α rising along odom +X [rad].
    """
    return math.atan(math.tan(floor_slope) * math.cos(yaw))


def pitch_from_gravity(theta: float, yaw: float, floor_slope: float) -> float:
    """The body's lean from upright in its pitch plane [rad].

    Parameters
    ----------
    theta : float
        Pitch from the floor normal [rad] (the plant's θ).
    yaw : float
        Heading ψ [rad] in odom.
    floor_slope : float
        Floor angle rising along odom +X [rad].

    Returns
    -------
    float
        θ minus the floor's slope along the heading, `upright_pitch` [rad].
    """
    return theta - upright_pitch(yaw, floor_slope)
