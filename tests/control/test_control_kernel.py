"""The outer loop's kernel (twipr_control.kernel): compiled by numba and run as written by
CPython, the same setpoints bit for bit; its yaw wrap is twipr_msgs_py.geometry's."""

from __future__ import annotations

import math

import numpy as np

from twipr_control.kernel import KERNEL, horner, wrap_angle
from twipr_control.lqr import LqrController
from twipr_msgs_py.geometry import wrap_angle as geometry_wrap

K = np.array([[-1.4, -3.1, -3.2, -2.1, -0.33, -0.66],
              [-1.4, -3.1, 3.2, -2.1, -0.33, 0.66]])


def angles() -> list[float]:
    """Random angles, and the edges: multiples of π and 2π, their neighbours, huge ones."""
    rng = np.random.default_rng(5)
    out = [0.0, -0.0, 1e-300, -1e-300, 1e300, -1e300, 1e16, -1e16]
    for m in range(-8, 9):
        for base in (m * math.pi, m * 2.0 * math.pi):
            out += [base, math.nextafter(base, math.inf), math.nextafter(base, -math.inf)]
    out += (rng.standard_normal(2000) * 10.0).tolist()
    out += (rng.standard_normal(200) * 1e6).tolist()
    return out


def test_the_kernels_wrap_is_the_geometrys_bit_for_bit():
    compiled_wrap = KERNEL.compiled().lqr_step  # compiles the helper with it
    assert compiled_wrap is not None
    for a in angles():
        w = wrap_angle(a)
        assert w == geometry_wrap(a) and math.copysign(1.0, w) == math.copysign(
            1.0, geometry_wrap(a)), a
    # compiled: the yaw error alone (K picks ψ) through the compiled law, limit huge
    g = np.zeros(17)
    g[2], g[15] = -1.0, 1e308
    law = KERNEL.compiled().lqr_step
    for a in angles():
        i_l = law(g, 0.0, 0.0, 0.0, a, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0,
                  0.0)[0]
        assert i_l == geometry_wrap(a), a


def test_compiled_lqr_equals_python_bit_for_bit():
    rng = np.random.default_rng(6)
    numba = LqrController(K, 1.5, K_i=(0.8, 0.8), dt=2.5e-3, integral_limit=0.3)
    python = LqrController(K, 1.5, K_i=(0.8, 0.8), dt=2.5e-3, integral_limit=0.3,
                           compiled=False)
    for k in range(500):
        q = tuple((rng.standard_normal(6) * (0.5 if k % 7 else 3.0)).tolist())
        q_ref = tuple((rng.standard_normal(6) * 0.2).tolist())
        u_ff = tuple(rng.standard_normal(2).tolist())
        assert numba.step(q, q_ref, u_ff) == python.step(q, q_ref, u_ff), k
        assert (numba.xi, numba.saturated) == (python.xi, python.saturated), k
    assert numba.saturated in (True, False) and numba.xi != 0.0


def test_horner_is_the_reversed_scheme():
    c = (0.5, -1.25, 3.0, 1e-3, -7.0)
    for s in (0.0, 0.1, 1.7, -2.5):
        v = 0.0
        for a in reversed(c):
            v = v * s + a
        assert horner(c, s) == v
