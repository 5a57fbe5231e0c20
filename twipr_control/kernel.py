"""The outer loop's per-tick arithmetic, written once (no rclpy): the LQR law with its
integral action and clipping, the wrap of the yaw error, and the reference's polynomial
evaluation.

One text, run two ways (twipr_msgs_py.jit): `KERNEL.python` as written by CPython, the
reference, and `KERNEL.compiled()`, njit(cache=True). `LqrController.step`
(twipr_control.lqr) runs the entry point `lqr_step`, compiled by default (the LQR node and
the ROS-free runner alike; `compiled=False` as written), and `Plan.sample`
(twipr_control.reference) evaluates its channels with the helper `horner`. No fastmath:
both runs give the same floats bit for bit (tests/control/test_control_kernel.py compares
them with ==). Every helper lives in this file (numba's disk cache is keyed per file).

`wrap_angle` is twipr_msgs_py.geometry.wrap_angle's result by another route that numba
compiles (math.remainder is not supported there): C's fmod, which is exact, then one
subtraction of 2π that is exact by Sterbenz's lemma; the tests compare both with ==.
"""

from __future__ import annotations

import math

from twipr_msgs_py.jit import Kernel

__all__ = ["GAINS_SIZE", "KERNEL", "horner", "wrap_angle"]

KERNEL = Kernel()

# gains vector (float64): K row-major (2 × 6), k_ξ of the left and the right motor
# [A/(m s)], |ξ| bound [m s] (0: no integral action), current limit [A], LQR period [s]
G_K, G_KI, G_XI_MAX, G_LIM, G_DT = 0, 12, 14, 15, 16
GAINS_SIZE = 17

_PI = math.pi
_TAU = 2.0 * math.pi


@KERNEL.primitive
def _fmod(a, b):
    """C's fmod(a, b) (exact): math.fmod in CPython, np.fmod compiled."""
    return math.fmod(a, b)


def _fmod_overload(a, b):
    """numba's `_fmod`: np.fmod (C's fmod)."""
    import numpy as np

    def impl(a, b):
        return np.fmod(a, b)
    return impl


_fmod.overload = _fmod_overload  # type: ignore[attr-defined]


@KERNEL.helper
def wrap_angle(a):
    """Angle a [rad] wrapped to (−π, π] [rad] (twipr_msgs_py.geometry.wrap_angle).

    r = fmod(a, 2π) is exact, |r| < 2π; IEEE's remainder is r itself for |r| < π and
    r ∓ 2π beyond (exact: Sterbenz); a tie (|r| = π) is π."""
    r = _fmod(a, _TAU)
    if r > _PI:
        r = r - _TAU
    elif r < -_PI:
        r = r + _TAU
    if r <= -_PI:
        r = r + _TAU
    return r


@KERNEL.helper
def horner(c, s):
    """The polynomial with coefficients c (lowest order first) at s: Horner's scheme from
    the highest coefficient down (twipr_control.reference's channels)."""
    v = 0.0
    for j in range(len(c) - 1, -1, -1):
        v = v * s + c[j]
    return v


@KERNEL.entry
def _lqr_step(g, xi, q0, q1, q2, q3, q4, q5, r0, r1, r2, r3, r4, r5, f0, f1):
    """One step of the LQR law (`LqrController.step`): i = u_ff − K (q − q_ref) − k_ξ ξ,
    the yaw error wrapped, each setpoint clipped to ±limit; then ξ += dt·(x − x_ref)
    unless a setpoint was clipped, clamped to ±|ξ| bound (g: the gains vector, module
    docstring; xi: ξ [m s]; q, q_ref: [x, θ, ψ, ẋ, θ̇, ψ̇]; f: the feedforward [A]).

    Returns (i_L [A], i_R [A], clipped, the new ξ [m s])."""
    e0 = q0 - r0
    e1 = q1 - r1
    e2 = wrap_angle(q2 - r2)
    e3 = q3 - r3
    e4 = q4 - r4
    e5 = q5 - r5
    i_l = f0 - (g[0] * e0 + g[1] * e1 + g[2] * e2 + g[3] * e3 + g[4] * e4 + g[5] * e5)
    i_r = f1 - (g[6] * e0 + g[7] * e1 + g[8] * e2 + g[9] * e3 + g[10] * e4 + g[11] * e5)
    xi_max = g[G_XI_MAX]
    if xi_max > 0.0:
        i_l = i_l - g[G_KI] * xi
        i_r = i_r - g[G_KI + 1] * xi
    lim = g[G_LIM]
    sat = False
    if i_l > lim:
        i_l = lim
        sat = True
    elif i_l < -lim:
        i_l = -lim
        sat = True
    if i_r > lim:
        i_r = lim
        sat = True
    elif i_r < -lim:
        i_r = -lim
        sat = True
    if xi_max > 0.0 and not sat:  # conditional integration, then the clamp
        xi = xi + g[G_DT] * e0
        xi = xi_max if xi > xi_max else (-xi_max if xi < -xi_max else xi)
    return i_l, i_r, sat, xi
