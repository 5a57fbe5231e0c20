"""Two-state tilt Kalman filter of the paper, Sec. 2.2.3, eq. (7)-(12).

State z = [θ, b]  # [rad, rad/s]: pitch angle and gyro bias. Model (eq. 8):

    z_k = A z_{k-1} + B u + w,   A = [[1, -ΔT], [0, 1]],  B = [ΔT, 0]ᵀ,  u = ζ (gyro)
    θy_k = C z_k + v,            C = [1, 0]               θy = accelerometer tilt

One call of `TiltKalman.update(gyro_k, angle_k)` at t_k runs the paper's four steps in
the paper's order:

    1. gain        K_k = P⁻_k Cᵀ (C P⁻_k Cᵀ + R)⁻¹                     (10)
    2. update      ẑ_k = ẑ⁻_k + K_k (θy_k − C ẑ⁻_k)                     (9)
    3. covariance  P_k = (I − K_k C) P⁻_k                               (11)
    4. project     ẑ⁻_{k+1} = A ẑ_k + B ζ_k,  P⁻_{k+1} = A P_k Aᵀ + Q   (12)

and returns the *updated* (a posteriori) angle θ̂_k, the estimate of θ(t_k). So with the
latency model of docs/architecture.md, the estimate stamped t_k uses the accelerometer
angle of t_k and the gyro samples up to t_{k-1} (the gyro of t_k is integrated over
[t_k, t_{k+1}) in step 4 and enters θ̂_{k+1}); the bias-corrected rate `rate` = ζ_k − b̂_k
uses the gyro of t_k. The arithmetic is twipr_estimation.kernel's `kalman_cycle`, the
text the compiled estimator runs too.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

from twipr_estimation.kernel import kalman_cycle
from twipr_msgs_py.errors import TwiprError

__all__ = ["KalmanError", "TiltKalman", "accel_tilt"]


class KalmanError(TwiprError, ValueError):
    """Invalid filter parameters (non-positive period or variances)."""


def accel_tilt(
    ax: float | Sequence[float], ay: float | None = None, az: float | None = None
) -> float:
    """Pitch θ [rad] from the accelerometer's specific force (body frame) [m/s²].

    At rest the specific force is +g along world up, so in the body frame of a robot
    pitched by θ (positive leaning forward, REP-103 body x forward, z up) it reads
    f = (−g sin θ, 0, g cos θ), hence θ = atan2(−f_x, f_z). Roll is zero for this robot;
    f_y (centripetal acceleration in turns) is ignored. Linear accelerations of the body
    corrupt this angle — that is what the Kalman filter's gyro path fixes.
    Accepts `accel_tilt(ax, ay, az)` or `accel_tilt((ax, ay, az))`.
    """
    if az is None:
        fx, _fy, fz = ax  # type: ignore[misc]
    else:
        fx, fz = ax, az
    return math.atan2(-float(fx), float(fz))


class TiltKalman:
    """Pitch / gyro-bias Kalman filter (paper eq. 7-12), run every ΔT = `dt`.

    Parameters
    ----------
    dt : sample time ΔT [s] (the IMU/LQR period, 2.5 ms).
    q_angle : process-noise variance of θ per step [rad²] (Q_k[0, 0]).
    q_bias : process-noise variance of the bias per step [(rad/s)²] (Q_k[1, 1]): the
        bias random walk; larger tracks a drifting bias faster but passes more noise.
    r_angle : variance of the accelerometer tilt [rad²] (R_k).
    theta0, bias0 : prior estimate ẑ⁻_0 [rad, rad/s].
    p0 : prior covariance diagonal (P⁻_0) [rad², (rad/s)²].
    """

    __slots__ = (
        "_bias",
        "_bias_prior",
        "_dt",
        "_init",
        "_p00",
        "_p01",
        "_p11",
        "_q_angle",
        "_q_bias",
        "_r",
        "_rate",
        "_theta",
        "_theta_prior",
    )

    def __init__(
        self,
        dt: float,
        q_angle: float,
        q_bias: float,
        r_angle: float,
        theta0: float = 0.0,
        bias0: float = 0.0,
        p0: tuple[float, float] = (1e-2, 1e-4),
    ) -> None:
        vals = {"dt": dt, "q_angle": q_angle, "q_bias": q_bias, "r_angle": r_angle}
        for name, v in vals.items():
            v = float(v)
            if not math.isfinite(v) or v < 0.0 or (v == 0.0 and name in ("dt", "r_angle")):
                raise KalmanError(f"{name} must be finite and positive, got {v!r}")
        p0a, p0b = (float(p0[0]), float(p0[1]))
        if not (math.isfinite(p0a) and math.isfinite(p0b)) or p0a < 0.0 or p0b < 0.0:
            raise KalmanError(f"p0 must be two finite non-negative variances, got {p0!r}")
        self._dt = float(dt)
        self._q_angle = float(q_angle)
        self._q_bias = float(q_bias)
        self._r = float(r_angle)
        self._init = (float(theta0), float(bias0), p0a, p0b)
        self.reset()

    def reset(self, theta0: float | None = None, bias0: float | None = None) -> None:
        """Back to the prior ẑ⁻_0 = (theta0, bias0), P⁻_0 = diag(p0) (None = as built)."""
        t0, b0, p0a, p0b = self._init
        theta0 = t0 if theta0 is None else float(theta0)
        bias0 = b0 if bias0 is None else float(bias0)
        self._theta_prior = theta0  # ẑ⁻_k[0] [rad]
        self._bias_prior = bias0  # ẑ⁻_k[1] [rad/s]
        self._theta = theta0  # ẑ_k[0] [rad]
        self._bias = bias0  # ẑ_k[1] [rad/s]
        self._rate = 0.0  # ζ_k − b̂_k [rad/s]
        self._p00, self._p01, self._p11 = p0a, 0.0, p0b  # P⁻_k (symmetric)

    @property
    def dt(self) -> float:
        """Sample time ΔT [s]."""
        return self._dt

    @property
    def theta(self) -> float:
        """Updated pitch estimate θ̂_k [rad] (estimate of θ at the last update's t_k)."""
        return self._theta

    @property
    def bias(self) -> float:
        """Updated gyro-bias estimate b̂_k [rad/s]."""
        return self._bias

    @property
    def rate(self) -> float:
        """Bias-corrected pitch rate ζ_k − b̂_k [rad/s] of the last update."""
        return self._rate

    @property
    def covariance(self) -> tuple[float, float, float]:
        """Prior covariance P⁻_{k+1} as (p00 [rad²], p01 [rad²/s], p11 [(rad/s)²])."""
        return (self._p00, self._p01, self._p11)

    def update(self, gyro: float, angle: float) -> float:
        """One filter cycle at t_k with gyro ζ_k [rad/s] and accel tilt θy_k [rad].

        Returns θ̂_k [rad]. Steps 1-4 of the paper in order (see module docstring).
        """
        (self._theta, self._bias, self._rate, self._theta_prior, self._bias_prior,
         self._p00, self._p01, self._p11) = kalman_cycle(
            self._theta_prior, self._bias_prior, self._p00, self._p01, self._p11, self._r,
            self._dt, self._q_angle, self._q_bias, gyro, angle)
        return self._theta

    def state(self) -> tuple[float, ...]:
        """The filter's state in twipr_estimation.kernel's layout (8 floats: priors,
        updated θ̂ and b̂, rate, P⁻)."""
        return (self._theta_prior, self._bias_prior, self._theta, self._bias, self._rate,
                self._p00, self._p01, self._p11)

    def load(self, state: Sequence[float]) -> None:
        """Take over a state in the layout of `state()` (e.g. from the compiled
        estimator's state vector)."""
        (self._theta_prior, self._bias_prior, self._theta, self._bias, self._rate,
         self._p00, self._p01, self._p11) = (float(v) for v in state)
