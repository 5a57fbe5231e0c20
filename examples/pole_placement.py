"""An outer-loop controller that is not the LQR: pole placement with python-control.

It keeps the per-tick contract of docs/controller_contract.md, so the same class runs

    ClosedLoop(controller=PolePlacement).run(goal=(1, 0, 0), duration=6)   # ROS-free
    twipr-bringup --wait-for-goal --replace twipr_lqr=examples.pole_placement:PolePlacement

(run from the repository root, so `examples` imports). The feedback gain comes from
`control.place` on the linearised model (`twipr_sim.plant.linearize` of the `model`
section) with the closed-loop poles `POLES`; the reference is its own: turn towards the
goal, drive straight with a minimum-jerk profile, turn to the goal yaw. No feedforward:
the state feedback leans the body itself, so the move is slower than the LQR's.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import control
import numpy as np

from twipr_sim.model import ModelParams
from twipr_sim.plant import linearize

# closed-loop poles [1/s]: the forward subsystem (x, θ, ẋ, θ̇; both wheels alike) and the
# yaw subsystem (ψ, ψ̇; the wheels opposite), decoupled at the upright linearisation
FORWARD_POLES = (-3.0, -5.0, -12.0, -60.0)
YAW_POLES = (-6.0, -40.0)
FORWARD, YAW = [0, 1, 3, 4], [2, 5]  # their entries of q = [x, θ, ψ, ẋ, θ̇, ψ̇]
CURRENT_LIMIT = 1.5  # [A] per motor
DRIVE_SPEED = 0.40  # [m/s] mean speed of the straight leg
TURN_SPEED = 1.0  # [rad/s] mean rate of a turn


def _min_jerk(s: float) -> tuple[float, float]:
    """Position and rate of the minimum-jerk profile at phase s in [0, 1] (unit length,
    unit duration)."""
    s = min(max(s, 0.0), 1.0)
    return s**3 * (10 - 15 * s + 6 * s * s), 30 * s * s * (1 - s) ** 2


def _wrap(a: float) -> float:
    return (a + math.pi) % (2 * math.pi) - math.pi


class PolePlacement:
    """State feedback with gains from `control.place` on the forward and the yaw subsystem:
    common current a = −K_f e_f, differential current b = −K_y e_y (e = q − q_ref),
    i_left = a − b, i_right = a + b, each clipped to ±1.5 A."""

    def __init__(self, model: ModelParams, dt: float) -> None:
        A, B = linearize(model.as_robot())
        f, y = np.ix_(FORWARD, FORWARD), np.ix_(YAW, YAW)
        b_common = (B[:, 0] + B[:, 1])[FORWARD, None]  # i_left = i_right = a
        b_diff = (B[:, 1] - B[:, 0])[YAW, None]  # i_right = −i_left = b
        self.K_f = np.asarray(control.place(A[f], b_common, FORWARD_POLES)).ravel()
        self.K_y = np.asarray(control.place(A[y], b_diff, YAW_POLES)).ravel()
        self.dt = dt  # [s]
        self.legs: list[tuple[float, float, str, float, float]] = []  # (t0, T, kind, a, b)
        self.origin = (0.0, 0.0)  # start of the straight leg [m]
        self.heading = 0.0  # of the straight leg [rad]

    def reset(self, t: float, pose: tuple[float, float, float]) -> None:
        """Hold where the robot stands."""
        self.origin, self.heading = (pose[0], pose[1]), pose[2]
        self.legs = [(t, 0.0, "hold", pose[2], pose[2])]

    def goal(self, t: float, pose: tuple[float, float, float],
             goal: tuple[float, float, float]) -> Sequence[tuple[float, float, float]]:
        """Turn, drive, turn; returns the corner poses for /plan."""
        X, Y, yaw = pose
        gx, gy, gyaw = goal
        dist = math.hypot(gx - X, gy - Y)
        heading = math.atan2(gy - Y, gx - X) if dist > 1e-3 else yaw
        turn1 = _wrap(heading - yaw)
        turn2 = _wrap(gyaw - heading)
        t1 = 1.875 * abs(turn1) / TURN_SPEED  # min-jerk peak rate = 1.875 × mean
        t2 = 1.875 * dist / DRIVE_SPEED
        t3 = 1.875 * abs(turn2) / TURN_SPEED
        self.origin, self.heading = (X, Y), heading
        self.legs = [(t, t1, "turn", yaw, yaw + turn1), (t + t1, t2, "drive", 0.0, dist),
                     (t + t1 + t2, t3, "turn", yaw + turn1, yaw + turn1 + turn2)]
        return [(X, Y, yaw), (X, Y, heading), (gx, gy, heading), (gx, gy, gyaw)]

    def _reference(self, t: float) -> tuple[float, float, float, float]:
        """(x_ref [m] along the leg, ẋ_ref, ψ_ref [rad], ψ̇_ref) at t."""
        x = xd = 0.0
        psi, psid = self.legs[0][3], 0.0
        for t0, T, kind, a, b in self.legs:
            if t < t0:
                break
            p, v = _min_jerk((t - t0) / T) if T > 0 else (1.0, 0.0)
            rate = v / T if T > 0 else 0.0
            if kind == "drive":
                x, xd = a + (b - a) * p, (b - a) * rate
            else:
                psi, psid = a + (b - a) * p, (b - a) * rate
        return x, xd, psi, psid

    def step(self, t: float, est: Sequence[float]) -> tuple[float, float]:
        X, Y, yaw, pitch, x_dot, pitch_rate, yaw_rate = est
        x_ref, xd_ref, psi_ref, psid_ref = self._reference(t)
        c, s = math.cos(self.heading), math.sin(self.heading)
        x = (X - self.origin[0]) * c + (Y - self.origin[1]) * s  # along the leg [m]
        a = -float(self.K_f @ (x - x_ref, pitch, x_dot - xd_ref, pitch_rate))
        b = -float(self.K_y @ (_wrap(yaw - psi_ref), yaw_rate - psid_ref))
        return (min(max(a - b, -CURRENT_LIMIT), CURRENT_LIMIT),
                min(max(a + b, -CURRENT_LIMIT), CURRENT_LIMIT))
