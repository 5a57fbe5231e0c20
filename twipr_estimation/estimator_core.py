"""`EstimatorCore`: the estimator per IMU/encoder pair with the reset rule, one text for the
estimator node and the ROS-free runner.

From the first pair stamped at or after a reset (`resets.pending_ns`, the protocol of
`twipr_msgs_py.node.reset.ResetHook`) a fresh estimator runs (the filters start as at
start-up) on the counts relative to those of that pair, and its output is placed in the
frame of the last estimate before the reset: X, Y and yaw go on from where they were (the
plant keeps the position and the heading when it stands the robot up). No rclpy.
"""

from __future__ import annotations

import math
from collections.abc import Callable

from twipr_estimation.odometry import StateEstimate, StateEstimator, Vector3
from twipr_msgs_py.topics import Resets

__all__ = ["EstimatorCore"]


class EstimatorCore:
    """`StateEstimator` updates plus the reset's frame bookkeeping.

    Parameters
    ----------
    make : callable
        A fresh `StateEstimator` (`make_state_estimator` with the run's parameters).
    resets : ResetHook-like
        `pending_ns` [ns] (a reset not applied yet) and `apply()`.
    """

    def __init__(self, make: Callable[[], StateEstimator], resets: Resets) -> None:
        self._make = make
        self.resets = resets
        self.estimator = make()
        self.last_stamp = -1  # stamp of the last estimate [ns]
        self.pose = (0.0, 0.0, 0.0)  # (X [m], Y [m], yaw [rad]) of the last estimate
        # after a reset: counts at the first pair, and the frame of the estimate before
        # it (X, Y, yaw, cos yaw, sin yaw, X and Y of the fresh estimator's first estimate)
        self._count0 = (0, 0)
        self._shift: list[float] | None = None
        # the last `update` applied a reset: the frame (X, Y, yaw) it went on from
        self.rearmed_at: tuple[float, float, float] | None = None

    def update(self, stamp: int, gyro: Vector3, accel: Vector3, count_l: int,
               count_r: int) -> tuple[float, float, float, StateEstimate]:
        """The estimate of the pair stamped `stamp` [ns]: (X [m], Y [m], yaw [rad], the
        estimator's own estimate, for pitch, x_dot, pitch_rate, yaw_rate)."""
        self.rearmed_at = None
        if stamp >= self.resets.pending_ns:
            self._rearm(count_l, count_r)
        c0 = self._count0
        e = self.estimator.update(gyro, accel, count_l - c0[0], count_r - c0[1])
        X, Y, yaw = e.X, e.Y, e.yaw
        sh = self._shift
        if sh is not None:  # after a reset: go on from the estimate before it
            X0, Y0, yaw0, c, s, x1, y1 = sh
            if x1 != x1:  # NaN: the first estimate after the reset is the origin
                sh[5], sh[6] = x1, y1 = X, Y
            dx, dy = X - x1, Y - y1
            X, Y, yaw = X0 + c * dx - s * dy, Y0 + s * dx + c * dy, yaw0 + yaw
        self.pose = (X, Y, yaw)
        self.last_stamp = stamp
        return X, Y, yaw, e

    def _rearm(self, count_l: int, count_r: int) -> None:
        """A reset: a fresh estimator from this pair on, in the frame of the last estimate
        (position and heading kept, as the plant keeps them)."""
        self.resets.apply()
        if self.last_stamp < 0:  # a fresh node (a respawn): nothing to re-initialise
            return
        X0, Y0, yaw0 = self.pose
        self.estimator = self._make()
        self._count0 = (count_l, count_r)
        self._shift = [X0, Y0, yaw0, math.cos(yaw0), math.sin(yaw0), math.nan, math.nan]
        self.rearmed_at = (X0, Y0, yaw0)
