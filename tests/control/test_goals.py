"""Goals validated at the door (twipr_control.goals): every field checked, named on error."""

from __future__ import annotations

import math

import pytest

from twipr_control.goals import GoalRejectedError, goal_fields, validate_goal

Q0 = (0.0, 0.0, 0.0, 1.0)  # yaw 0


def test_a_good_goal_passes_and_the_quaternion_is_normalised():
    assert validate_goal("odom", (1.0, 0.0, 0.0), Q0, (0.0, 0.0), 50.0) == (1.0, 0.0, 0.0)
    assert validate_goal("", (1.0, 2.0, 0.3), Q0, (0.0, 0.0), 50.0)[:2] == (1.0, 2.0)
    # (0, 0, 1, 1) is 90 deg once normalised (116.6 deg if read as it is)
    _, _, yaw = validate_goal("odom", (0.5, 0.5, 0.0), (0.0, 0.0, 1.0, 1.0), (0, 0), 50.0)
    assert yaw == pytest.approx(math.pi / 2)


@pytest.mark.parametrize(("frame", "pos", "quat", "field"), [
    ("map", (1, 0, 0), Q0, "header.frame_id"),
    ("odom", (math.nan, 0, 0), Q0, "pose.position.x"),
    ("odom", (0, math.inf, 0), Q0, "pose.position.y"),
    ("odom", (0, 0, -math.inf), Q0, "pose.position.z"),
    ("odom", (1, 0, 0), (0, 0, math.nan, 1), "pose.orientation.z"),
    ("odom", (1, 0, 0), (0, 0, 0, 0), "pose.orientation"),
    ("odom", (1e9, 0, 0), Q0, "pose.position"),
    ("odom", (40, 40, 0), Q0, "pose.position"),  # 56.6 m > 50 m
])
def test_a_bad_goal_is_rejected_naming_the_field(frame, pos, quat, field):
    with pytest.raises(GoalRejectedError) as exc:
        validate_goal(frame, pos, quat, (0.0, 0.0), 50.0)
    assert exc.value.field == field and str(exc.value).startswith(field + ": ")
    assert isinstance(exc.value, ValueError)


def test_the_distance_is_measured_from_the_robot():
    assert validate_goal("odom", (60.0, 0.0, 0.0), Q0, (20.0, 0.0), 50.0)[0] == 60.0
    with pytest.raises(GoalRejectedError):
        validate_goal("odom", (60.0, 0.0, 0.0), Q0, (0.0, 0.0), 50.0)


def test_goal_fields_echo_the_exact_values():
    f = goal_fields("odom", (0.1, 2.0, 0.0), (0.0, 0.0, 0.5, 0.5))
    assert f["goal position.x"] == "0.1" and f["goal orientation.w"] == "0.5"
    assert f["goal frame_id"] == "odom"
