"""The outer loop's per-tick logic, once: estimate → setpoints (no rclpy).

`OuterLoopCore.tick` is what the LQR node runs on each /odom and the ROS-free runner runs
at each LQR tick, so both take goals, re-time the plan and disarm alike:

1. a goal handed to `take_goal` is planned from the estimated pose of this tick;
2. balance first (`BalanceParams`): while the robot drives, a setpoint that the motors
   cannot give (the LQR clipped it, or R·i + K_m·ω exceeds the supply) for
   `saturation_time`, or a tracking error beyond `pitch_error` / `position_error`
   (a push, a bump, an unknown load), stops the plan (`ReferenceGenerator.stop`: it
   brakes to rest): the LQR then balances instead of chasing a plan it can no longer
   follow. Once the robot is at rest again and upright for
   `settle_time`, the same goal is planned anew from where it stands;
3. the reference sample and the LQR step;
4. a fall (|pitch| beyond `safety.crash_angle`) disarms: NaN setpoints ("no command")
   until `hold` (a reset) arms it again.

Each tick returns the setpoints and the events the caller reports (`TickEvents`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import ClassVar

from twipr_control.lqr import LqrController, OuterLoop
from twipr_control.reference import Plan, ReferenceGenerator, RefSample, lqr_state
from twipr_control.velocity import CmdVelParams, VelocityReference
from twipr_msgs_py.errors import ParameterError
from twipr_msgs_py.params.schema import Section, param
from twipr_msgs_py.topics import LQR_PERIOD

__all__ = ["BalanceParams", "BalanceParamsError", "LqrNodeParams", "OuterLoopCore", "TickEvents"]

_DEG = math.pi / 180.0
_NAN = math.nan


class BalanceParamsError(ParameterError):
    """Invalid `balance` parameters."""


@dataclass(frozen=True)
class LqrNodeParams(Section):
    """Parameters of the LQR node itself."""

    plan_resolution: float = param(0.05, "s", "time between the poses of /plan", 1e-3, 10.0)
    plan_max_poses: int = param(2000, "", "most poses in one /plan (long plans get a coarser "
                                "resolution)", 2, 100000)


@dataclass(frozen=True)
class BalanceParams(Section):
    """The `balance` section: when the outer loop stops chasing its plan (SI units)."""

    SECTION: ClassVar[str] = "balance"
    ERROR: ClassVar[type[ParameterError]] = BalanceParamsError

    enabled: bool = param(True, "", "re-time the plan when the motors saturate or the "
                          "tracking error leaves its bound (false: always follow the plan)")
    pitch_error: float = param(math.radians(5.0), "rad", "|theta - theta_ref| beyond which "
                               "the plan is stopped (balance first)", 1e-3, 1.0)
    position_error: float = param(0.1, "m", "|x - x_ref| along the path beyond which the "
                                  "plan is stopped (balance first)", 1e-3, 100.0)
    saturation_time: float = param(0.01, "s", "how long a setpoint may stay beyond what the "
                                   "motors give (clipped, or R i + K_m w > supply) before "
                                   "the plan is stopped", 0.0, 10.0)
    resume_pitch_error: float = param(math.radians(1.0), "rad", "|theta - theta_ref| below "
                                      "which the robot counts as balanced again", 1e-4, 1.0)
    resume_speed: float = param(0.05, "m/s", "|x_dot| below which the robot counts as at "
                                "rest again", 1e-4, 10.0)
    settle_time: float = param(0.2, "s", "time balanced and at rest before the goal is "
                               "planned anew", 0.0, 100.0)


@dataclass
class TickEvents:
    """What one tick did that its caller reports (None / empty: nothing).

    plan: a new plan (a goal taken, a stop, a resume) to publish on /plan;
    fell: the |pitch| [rad] that disarmed the loop at this tick;
    retimed: why the plan was stopped (balance first), for a WARN;
    resumed: True when the goal was planned anew after a stop;
    rejected: why a waiting goal could not be planned; mode, command, clipped,
    timed_out, command_ignored: velocity commands (docs/velocity.md).
    """

    plan: Plan | None = None
    fell: float | None = None
    retimed: str = ""
    resumed: bool = False
    rejected: str = ""
    mode: str = ""  # "velocity" / "goal" when the mode changed at this tick
    command: tuple[float, float] | None = None  # the (v, ω) taken [m/s, rad/s]
    clipped: str = ""  # what the limits clipped of it
    timed_out: bool = False  # no command for cmd_vel.timeout: stopping
    command_ignored: bool = False  # a command while disarmed (fallen)


class OuterLoopCore:
    """Goals, plan, balance first, LQR and disarm for one robot (plain floats).

    Parameters
    ----------
    outer : the designed outer loop (`twipr_control.lqr.make_outer_loop`).
    crash_angle : |pitch| [rad] beyond which the loop disarms (`safety.crash_angle`).
    balance : the `balance` section (None: defaults).
    dt : LQR period [s] (the integrator's step).
    cmd_vel : the `cmd_vel` section (None: defaults).
    compiled : the LQR law compiled by numba (default; False: as written, the same floats).
    """

    def __init__(self, outer: OuterLoop, crash_angle: float,
                 balance: BalanceParams | None = None, dt: float = LQR_PERIOD,
                 cmd_vel: CmdVelParams | None = None, *, compiled: bool = True) -> None:
        self.outer = outer
        self.cmd_vel = cmd_vel if cmd_vel is not None else CmdVelParams()
        self.velocity: VelocityReference | None = None  # velocity mode (None: goals)
        self._command: tuple[float, float] | None = None  # (v, ω) for the next tick
        self._command_t = 0.0  # [s] tick the last command was taken at
        self.crash_angle = float(crash_angle)  # [rad]
        self.balance = balance if balance is not None else BalanceParams()
        self.dt = float(dt)  # [s]
        self.generator: ReferenceGenerator = outer.generator()
        self.controller: LqrController = outer.controller(self.dt, compiled=compiled)
        self.armed = True
        self.fallen_at: float | None = None  # [s]
        self.stopped_for: tuple[float, float, float] | None = None  # goal to resume
        self.retimes = 0  # plans stopped by balance first
        self._goal: tuple[float, float, float] | None = None
        self._saturated_for = 0.0  # [s]
        self._settled_for = 0.0  # [s]
        self._last = (0.0, 0.0)  # setpoints of the previous tick [A]
        self.sample: RefSample | None = None  # of the last tick

    # -- inputs between ticks --------------------------------------------------------------

    def take_goal(self, goal: tuple[float, float, float] | None) -> None:
        """Plan to `goal` (X, Y, ψ) [m, m, rad] at the next tick (None: drop a waiting
        one)."""
        self._goal = goal

    @property
    def goal_waiting(self) -> bool:
        """A goal is waiting for the next tick."""
        return self._goal is not None

    def take_velocity(self, v: float, w: float) -> None:
        """Follow (v [m/s], ω [rad/s]) from the next tick (the caller checked both are
        finite and within `cmd_vel.reject_*`): a goal being followed is cancelled."""
        self._command = (float(v), float(w))

    @property
    def mode(self) -> str:
        """"velocity" while following commands, else "goal" (a plan or a hold)."""
        return "velocity" if self.velocity is not None else "goal"

    def hold(self, t: float, pose: tuple[float, float, float]) -> Plan:
        """Hold `pose` from t [s] on, integrator emptied, armed (a reset or a respawn)."""
        plan = self.generator.reset(t, pose)
        self.controller.reset()
        self.armed = True
        self.fallen_at = None
        self.stopped_for = None
        self.velocity = None
        self._command = None
        self._saturated_for = self._settled_for = 0.0
        self._last = (0.0, 0.0)
        return plan

    # -- the tick --------------------------------------------------------------------------

    def tick(self, t: float, X: float, Y: float, yaw: float, pitch: float, x_dot: float,
             pitch_rate: float, yaw_rate: float) -> tuple[float, float, TickEvents]:
        """Setpoints (i_L, i_R) [A] for the estimate of time t [s] (NaN, NaN: disarmed).

        X, Y [m], yaw, pitch [rad], x_dot [m/s], pitch_rate, yaw_rate [rad/s]: the
        estimate as /odom carries it. A goal the generator cannot plan is dropped and
        named in `TickEvents.rejected`.
        """
        ev = TickEvents()
        if self.armed and abs(pitch) > self.crash_angle:
            self.armed = False
            self.fallen_at = t
            self._goal = None
            self.stopped_for = None
            self.velocity = None
            ev.fell = pitch
        if not self.armed:
            if self._command is not None:
                self._command = None
                ev.command_ignored = True
            self._last = (_NAN, _NAN)
            return _NAN, _NAN, ev
        gen = self.generator
        if self._command is not None or self.velocity is not None:
            self._velocity_mode(t, (X, Y, yaw), ev)
        if self.velocity is not None:
            sample = self.velocity.sample(t, gen.params.cross_track_gain)
            q = lqr_state(X, Y, yaw, x_dot, pitch, pitch_rate, yaw_rate, sample)
            if self.balance.enabled:
                self._balance_velocity(t, q, sample, ev)
            i_l, i_r = self.controller.step(q, sample.q_ref, sample.u_ff)
            self._last = (i_l, i_r)
            self.sample = sample
            return i_l, i_r, ev
        if self._goal is not None:
            goal, self._goal = self._goal, None
            try:
                ev.plan = gen.plan(t, (X, Y, yaw), goal)
            except ValueError as exc:  # GoalError: the robot goes on as it did
                ev.rejected = f"goal {goal} cannot be planned: {exc}"
            else:
                self.stopped_for = None
                self._settled_for = 0.0
        sample = gen.sample(t)
        q = lqr_state(X, Y, yaw, x_dot, pitch, pitch_rate, yaw_rate, sample)
        if self.balance.enabled:
            self._balance_first(t, q, sample, (X, Y, yaw), ev)
            if ev.plan is not None and (ev.retimed or ev.resumed):
                sample = gen.sample(t)
                q = lqr_state(X, Y, yaw, x_dot, pitch, pitch_rate, yaw_rate, sample)
        i_l, i_r = self.controller.step(q, sample.q_ref, sample.u_ff)
        self._last = (i_l, i_r)
        self.sample = sample
        return i_l, i_r, ev

    def _velocity_mode(self, t: float, pose: tuple[float, float, float],
                       ev: TickEvents) -> None:
        """Commands in, timeout, hand-over to a goal, and the stop that ends the mode."""
        gen = self.generator
        vel = self.velocity
        if self._command is not None:
            v, w = self._command
            self._command = None
            if vel is None:  # take over from the plan's reference state, continuously
                kind, fs = gen.current_plan.flat_state(t)
                ref_pose = gen.sample(t).pose()
                rest = (0.0, 0.0, 0.0, 0.0)
                now = (fs[1], fs[2], fs[3], fs[4])  # the flat output's 1st-4th derivatives
                drive = now if kind == "drive" else rest
                yaw = now if kind == "turn" else rest
                vel = self.velocity = VelocityReference(gen, self.cmd_vel, t, ref_pose,
                                                        drive, yaw)
                self.stopped_for = None
                self._goal = None  # a command cancels a goal
                ev.mode = "velocity"
            used_v, used_w, why = vel.command(t, v, w)
            ev.command = (used_v, used_w)
            ev.clipped = why
            self._command_t = t
        if vel is None:
            return
        if self._goal is not None and vel.target != (0.0, 0.0):
            vel.command(t, 0.0, 0.0)  # a goal takes over: stop first, then plan it
        elif (vel.target != (0.0, 0.0)
              and t - self._command_t > self.cmd_vel.timeout + 1e-12):
            vel.command(t, 0.0, 0.0)
            ev.timed_out = True
        if vel.at_rest(t):  # stopped: hold where the reference stands
            self.velocity = None
            ev.plan = gen.reset(t, vel.pose(t))
            ev.mode = "goal"

    def _balance_velocity(self, t: float, q: tuple[float, ...], sample: RefSample,
                          ev: TickEvents) -> None:
        """Balance first in velocity mode: saturation or a pitch error stops the robot."""
        vel = self.velocity
        b = self.balance
        if vel is None or vel.target == (0.0, 0.0):
            self._saturated_for = 0.0
            return
        self._saturated_for = self._saturated_for + self.dt if self._over_supply(q) else 0.0
        e_th = q[1] - sample.q_ref[1]
        if self._saturated_for > b.saturation_time + 1e-12:
            why = f"the motors saturated for {self._saturated_for * 1e3:.1f} ms"
        elif abs(e_th) > b.pitch_error:
            why = f"pitch error {e_th / _DEG:+.2f} deg beyond {b.pitch_error / _DEG:.2f} deg"
        else:
            return
        vel.command(t, 0.0, 0.0)
        self._saturated_for = 0.0
        self.retimes += 1
        ev.retimed = why

    def _over_supply(self, q: tuple[float, ...]) -> bool:
        """The last setpoints need more than the supply at the estimated wheel speeds,
        or the LQR clipped them."""
        if self.controller.saturated:
            return True
        env = self.outer.motor
        if env is None:
            return False
        r, half = env.wheel_radius, 0.5 * env.track_width
        w_l = (q[3] - q[5] * half) / r - q[4]
        w_r = (q[3] + q[5] * half) / r - q[4]
        v_l = env.wheel_voltage(self._last[0], 0.0, w_l)
        v_r = env.wheel_voltage(self._last[1], 0.0, w_r)
        return max(abs(v_l), abs(v_r)) > env.supply_voltage

    def _balance_first(self, t: float, q: tuple[float, ...], sample: RefSample,
                       pose: tuple[float, float, float], ev: TickEvents) -> None:
        b = self.balance
        gen = self.generator
        if self.stopped_for is not None:  # stopped: wait to be at rest and upright
            calm = (gen.done(t) and abs(q[1] - sample.q_ref[1]) < b.resume_pitch_error
                    and abs(q[3]) < b.resume_speed)
            self._settled_for = self._settled_for + self.dt if calm else 0.0
            if self._settled_for >= b.settle_time - 1e-12:
                goal, self.stopped_for = self.stopped_for, None
                self._settled_for = 0.0
                self.controller.reset()
                ev.plan = gen.plan(t, pose, goal)
                ev.resumed = True
            return
        if sample.phase != "drive":
            self._saturated_for = 0.0
            return
        self._saturated_for = self._saturated_for + self.dt if self._over_supply(q) else 0.0
        e_th = q[1] - sample.q_ref[1]
        e_x = q[0] - sample.q_ref[0]
        if self._saturated_for > b.saturation_time + 1e-12:
            why = f"the motors saturated for {self._saturated_for * 1e3:.1f} ms"
        elif abs(e_th) > b.pitch_error:
            why = (f"pitch error {e_th / _DEG:+.2f} deg beyond "
                   f"{b.pitch_error / _DEG:.2f} deg")
        elif abs(e_x) > b.position_error:
            why = f"position error {e_x:+.3f} m beyond {b.position_error:.3f} m"
        else:
            return
        goal = gen.current_plan.goal
        ev.plan = gen.stop(t)
        self.stopped_for = goal
        self._saturated_for = self._settled_for = 0.0
        self.controller.reset()
        self.retimes += 1
        ev.retimed = why
