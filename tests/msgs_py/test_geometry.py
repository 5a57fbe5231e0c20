"""One convention each for angles, orientations and stamps (twipr_msgs_py.geometry)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from twipr_msgs_py.geometry import (
    ns_to_s,
    quaternion_to_yaw_pitch,
    s_to_ns,
    wrap_angle,
    wrap_angles,
    yaw_pitch_to_quaternion,
)


@pytest.mark.parametrize(("a", "wrapped"), [
    (math.pi, math.pi), (-math.pi, math.pi), (3 * math.pi / 2, -math.pi / 2),
    (-0.25, -0.25), (4 * math.pi + 0.1, 0.1), (3 * math.pi, math.pi), (0.0, 0.0)])
def test_wrap_angle_is_half_open_minus_pi_to_pi(a, wrapped):
    assert wrap_angle(a) == pytest.approx(wrapped, abs=1e-12)
    assert -math.pi < wrap_angle(a) <= math.pi


def test_array_wrap_agrees_with_the_scalar_one():
    a = np.concatenate([np.linspace(-20, 20, 2001), [math.pi, -math.pi, 3 * math.pi]])
    w = wrap_angles(a)
    assert np.all(w > -math.pi) and np.all(w <= math.pi)
    np.testing.assert_allclose(w, [wrap_angle(v) for v in a], atol=1e-12)


def test_quaternion_round_trip_and_90_degrees():
    for yaw, pitch in [(0.0, 0.0), (1.0, 0.05), (-3.0, -0.3), (math.pi / 2, 0.0)]:
        back = quaternion_to_yaw_pitch(*yaw_pitch_to_quaternion(yaw, pitch))
        assert back == pytest.approx((yaw, pitch), abs=1e-12)
    x, y, z, w = yaw_pitch_to_quaternion(math.pi / 2, 0.0)
    assert (x, y) == (0.0, 0.0) and z == pytest.approx(w) == pytest.approx(math.sqrt(0.5))


def test_stamps_are_integer_nanoseconds():
    assert s_to_ns(3.25e-3) == 3_250_000 and ns_to_s(250_000) == pytest.approx(2.5e-4)
