"""Velocity commands: a smooth reference that follows (v, ω), within the motors' envelope.

Pure numpy, no rclpy. `/cmd_vel` (geometry_msgs/Twist: linear.x forward [m/s],
angular.z yaw rate [rad/s], as diff_drive_controller takes it) becomes a target (v, ω)
that `VelocityReference` reaches smoothly on the linear model:

- forward: the flat output of the pitch/position subsystem moves from its current
  (ẏ, ÿ, y⃛, y⁗) to ẏ = v with the reference generator's smoothed ramps (|ÿ| within the
  pitch bound, so the body pitch that accelerates it is planned, never stepped), then
  holds v (`twipr_control.reference.to_speed`);
- yaw: the same on ψ, to ψ̇ = ω within the yaw acceleration bound;
- the reference pose integrates the reference speed along the reference heading (arcs),
  and the LQR coordinates are re-anchored on it at every tick (x_ref = 0 in a frame at the
  reference pose), so the robot tracks the commanded path and holds where it stopped.

Targets are clipped to `CmdVelParams` and to the motors' envelope: both wheels' steady
speeds |v| + |ω| d/2 within what (1 − reference.voltage_margin)·V_supply holds, and the
transition's feedforward voltage within that share (`ReferenceGenerator.voltage_peak`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from twipr_control.reference import (
    Phase,
    ReferenceGenerator,
    RefSample,
    _horner,
    _poly_at,
    to_speed,
)
from twipr_msgs_py.errors import ParameterError
from twipr_msgs_py.params.schema import Section, param

__all__ = ["CmdVelParams", "CmdVelParamsError", "VelocityReference", "check_command"]

_CRUISE = 1.0e6  # [s] a target speed is held until the next command (or the timeout)


class CmdVelParamsError(ParameterError):
    """Invalid `cmd_vel` parameters."""


@dataclass(frozen=True)
class CmdVelParams(Section):
    """The `cmd_vel` section: velocity commands on /cmd_vel (SI units)."""

    SECTION: ClassVar[str] = "cmd_vel"
    ERROR: ClassVar[type[ParameterError]] = CmdVelParamsError

    timeout: float = param(0.5, "s", "with no command for this long (sim time) the robot "
                           "comes to a balanced stop and holds where it stands", 1e-3, 60.0)
    max_speed: float = param(0.6, "m/s", "forward speed cap (the motors' envelope usually "
                             "binds first)", 1e-3, 10.0)
    max_yaw_rate: float = param(2.0, "rad/s", "yaw-rate cap", 1e-3, 100.0)
    max_accel: float = param(0.5, "m/s^2", "forward acceleration cap (the pitch bound "
                             "reference.max_pitch usually binds first)", 1e-3, 100.0)
    max_yaw_accel: float = param(4.0, "rad/s^2", "yaw acceleration cap", 1e-3, 1000.0)
    reject_speed: float = param(5.0, "m/s", "|linear.x| beyond this is garbage: rejected at "
                                "the door, not clipped", 1e-3, 1e3)
    reject_yaw_rate: float = param(20.0, "rad/s", "|angular.z| beyond this is garbage: "
                                   "rejected at the door", 1e-3, 1e4)
    stamped: bool = param(False, "", "take geometry_msgs/TwistStamped (applied at the first "
                          "LQR tick at or after its stamp) instead of Twist")


def check_command(v: float, w: float, params: CmdVelParams) -> None:
    """The door of a velocity command: finite, and within `reject_speed` / `reject_yaw_rate`
    (beyond them it is garbage, not a wish to be clipped). Raises ValueError."""
    if not (math.isfinite(v) and math.isfinite(w)):
        raise ValueError(f"non-finite velocity command linear.x = {v!r}, angular.z = {w!r}")
    if abs(v) > params.reject_speed or abs(w) > params.reject_yaw_rate:
        raise ValueError(f"velocity command linear.x = {v:g} m/s, angular.z = {w:g} rad/s "
                         f"out of range (|v| <= {params.reject_speed:g} m/s, |w| <= "
                         f"{params.reject_yaw_rate:g} rad/s)")


@dataclass
class _Channel:
    """One channel's pieces: (t_start, t_end, flat polynomial, channel polynomials)."""

    pieces: list[tuple[float, float, np.ndarray, tuple[tuple[float, ...], ...]]]
    target: float = 0.0  # [m/s] or [rad/s]
    settle_t: float = 0.0  # [s] time the target speed is reached

    def at(self, t: float) -> tuple[int, float]:
        """(piece index, local time) at t."""
        pcs = self.pieces
        k = 0
        while k + 1 < len(pcs) and t >= pcs[k + 1][0]:
            k += 1
        t_a, t_b, _, _ = pcs[k]
        return k, min(max(t - t_a, 0.0), t_b - t_a)

    def values(self, t: float) -> tuple[float, ...]:
        k, s = self.at(t)
        return tuple(_horner(c, s) for c in self.pieces[k][3])

    def flat(self, t: float) -> tuple[float, ...]:
        """(y, ẏ, ÿ, y⃛, y⁗) at t."""
        k, s = self.at(t)
        y = self.pieces[k][2]
        return tuple(_poly_at(y, s, n) for n in range(5))


class VelocityReference:
    """Follows (v, ω) commands from a starting reference state (plain floats per tick).

    Parameters
    ----------
    gen : the reference generator whose model, bounds and envelope it uses.
    params : the `cmd_vel` section.
    t : start time [s]; pose : the reference pose (X, Y, ψ) [m, m, rad] at t.
    drive : the forward flat state (ẏ, ÿ, y⃛, y⁗) at t (zeros: at rest).
    yaw : the yaw flat state (ψ̇, ψ̈, ψ⃛, ψ⁗) at t (zeros: not turning).
    """

    def __init__(self, gen: ReferenceGenerator, params: CmdVelParams, t: float,
                 pose: tuple[float, float, float],
                 drive: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0),
                 yaw: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)) -> None:
        self.gen = gen
        self.params = params
        rp = gen.params
        self.a_max = min(params.max_accel, rp.max_pitch / abs(gen.kappa))  # [m/s²]
        self.yaw_accel = min(params.max_yaw_accel, rp.max_yaw_accel)  # [rad/s²]
        env = gen.motor
        self.v_env = gen.steady_speed()  # [m/s] steady wheel speed the envelope holds
        self.half_track = 0.5 * (env.track_width if env is not None else 0.16)  # [m]
        self._X, self._Y = float(pose[0]), float(pose[1])
        self._t = float(t)
        self._lin = self._transition_drive(t, (0.0, *drive), 0.0)
        self._asked = (0.0, 0.0)  # (v, ω) last asked, after the caps
        self._yaw = self._transition_yaw(t, (float(pose[2]), *yaw), 0.0)

    # -- commands --------------------------------------------------------------------------

    def limits(self, v: float, w: float) -> tuple[float, float, str]:
        """(v, ω) clipped to the caps and the envelope, and what was clipped ("" none)."""
        p = self.params
        why = []
        v_cap = min(p.max_speed, self.v_env)
        if abs(v) > v_cap:
            why.append(f"speed {v:+.3f} -> {math.copysign(v_cap, v):+.3f} m/s")
            v = math.copysign(v_cap, v)
        w_cap = min(p.max_yaw_rate, (self.v_env - abs(v)) / self.half_track)
        if abs(w) > w_cap:
            why.append(f"yaw rate {w:+.3f} -> {math.copysign(w_cap, w):+.3f} rad/s")
            w = math.copysign(max(w_cap, 0.0), w)
        return v, w, ", ".join(why)

    def command(self, t: float, v: float, w: float) -> tuple[float, float, str]:
        """Follow (v [m/s], ω [rad/s]) from t [s] on; returns the (v, ω) used and what the
        limits clipped (the caller reports it)."""
        v, w, why = self.limits(float(v), float(w))
        self._integrate(t)
        if v != self._asked[0]:  # a new speed (the same one again changes nothing)
            self._asked = (v, self._asked[1])
            lin = self._transition_drive(t, self._lin.flat(t), v)
            for _ in range(40):  # the transition's feedforward within the envelope
                if self._within(lin, w):
                    break
                v *= 0.97
                lin = self._transition_drive(t, self._lin.flat(t), v)
                why = why or f"speed lowered to {v:+.3f} m/s for the motors' envelope"
            self._lin = lin
        else:
            v = self._lin.target
        if w != self._asked[1]:
            self._asked = (self._asked[0], w)
            self._yaw = self._transition_yaw(t, self._yaw.flat(t), w)
        return v, w, why

    @property
    def target(self) -> tuple[float, float]:
        """(v [m/s], ω [rad/s]) being followed."""
        return self._lin.target, self._yaw.target

    def at_rest(self, t: float) -> bool:
        """Target (0, 0) reached: the reference stands still from t on."""
        return (self._lin.target == 0.0 and self._yaw.target == 0.0
                and t >= max(self._lin.settle_t, self._yaw.settle_t))

    def pose(self, t: float) -> tuple[float, float, float]:
        """The reference pose (X, Y, ψ) at t [s] (t at or after the last sample)."""
        self._integrate(t)
        return self._X, self._Y, self._yaw.values(t)[0]

    # -- the tick -------------------------------------------------------------------------

    def sample(self, t: float, ct_gain: float = 0.0) -> RefSample:
        """The reference at t [s] in LQR coordinates: a frame at the reference pose
        (x_ref = 0), the pitch, speeds and feedforward of both channels."""
        self._integrate(t)
        _, th, xd, thd, ic = self._lin.values(t)
        psi, psid, i_d = self._yaw.values(t)
        g = ct_gain * xd / self.v_env if math.isfinite(self.v_env) else 0.0
        return RefSample(t, (0.0, th, psi, xd, thd, psid), (ic - i_d, ic + i_d),
                         (self._X, self._Y, psi), "velocity", g)

    # -- internals ------------------------------------------------------------------------

    def _integrate(self, t: float) -> None:
        """Advance the reference position to t along the reference heading (midpoint)."""
        dt = t - self._t
        if dt <= 0.0:
            return
        tm = self._t + 0.5 * dt
        xd = self._lin.values(tm)[2]
        psi = self._yaw.values(tm)[0]
        self._X += xd * math.cos(psi) * dt
        self._Y += xd * math.sin(psi) * dt
        self._t = t

    def _transition_drive(self, t: float, fs: tuple[float, ...], v: float) -> _Channel:
        y = to_speed(0.0, fs[1], fs[2], fs[3], fs[4], v, self.a_max, self.gen.params.ramp_time,
                     _CRUISE)
        return self._channel(t, y, v, self.gen.drive_channels)

    def _transition_yaw(self, t: float, fs: tuple[float, ...], w: float) -> _Channel:
        y = to_speed(fs[0], fs[1], fs[2], fs[3], fs[4], w, self.yaw_accel,
                     self.gen.params.ramp_time, _CRUISE)
        return self._channel(t, y, w, self.gen.turn_channels)

    @staticmethod
    def _channel(t: float, pieces: list[tuple[float, np.ndarray]], target: float,
                 chan: object) -> _Channel:
        out = []
        for dur, y in pieces:
            out.append((t, t + dur, y, chan(y)))  # type: ignore[operator]
            t += dur
        settle = out[-2][1] if len(out) > 1 else out[-1][0]
        return _Channel(out, target, settle)

    def _within(self, lin: _Channel, w: float) -> bool:
        """The transition's feedforward voltage, plus the yaw's share, fits the envelope."""
        gen = self.gen
        env = gen.motor
        if env is None:
            return True
        pcs = tuple(p for p in lin.pieces if p[1] - p[0] < _CRUISE / 2)
        if not pcs:
            return True
        ph = Phase("drive", pcs[0][0], pcs[-1][1], (0.0, 0.0), 0.0, pcs)
        yaw_v = env.torque_constant * abs(w) * self.half_track / env.wheel_radius
        return gen.voltage_peak(ph) + yaw_v <= env.limit(gen.params.voltage_margin)
