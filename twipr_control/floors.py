"""What physics allows for a straight move: linear programs on the controllers' model.

The floors that a plan is compared with (docs/lqr_reference.md): the shortest time in
which the pitch/position subsystem of the linear model, z = [x, θ, ẋ, θ̇] with the
common-mode current i (i_L = i_R = i), can go from rest to

- rest exactly at the goal distance D (`kind="rest"`), or
- inside the ±band around D and stay there (`kind="band"`, coming to rest at D by the
  end of a tail),

with |θ| ≤ max_pitch, |i| ≤ max_current and, per wheel, the motors' voltage envelope
|R i + K_m (ẋ/r − θ̇)| ≤ (1 − margin)·V_supply (`MotorEnvelope`; None: no voltage
bound). The input is held for `dt` (zero-order hold); constraints hold at the samples.
Pure numpy/scipy (scipy.optimize.linprog, HiGHS): no rclpy.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import scipy.linalg
import scipy.optimize
import scipy.sparse as sp
from numpy.typing import ArrayLike

from twipr_control.reference import MotorEnvelope

__all__ = ["floor_time", "move_feasible"]

_IDX = [0, 1, 3, 4]  # x, θ, ẋ, θ̇ of the paper's state order


def _discrete(A: ArrayLike, B: ArrayLike, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """ZOH discretisation of the pitch/position subsystem with the common-mode input."""
    A4 = np.asarray(A, dtype=float)[np.ix_(_IDX, _IDX)]
    b4 = np.asarray(B, dtype=float)[_IDX] @ np.array([1.0, 1.0])
    M = np.zeros((5, 5))
    M[:4, :4] = A4 * dt
    M[:4, 4] = b4 * dt
    E = scipy.linalg.expm(M)
    return E[:4, :4], E[:4, 4]


def move_feasible(A: ArrayLike, B: ArrayLike, T: float, *, distance: float = 1.0,
                  kind: str = "rest",
                  motor: MotorEnvelope | None = None, margin: float = 0.0,
                  max_pitch: float = math.radians(3.0), max_current: float = 1.5,
                  band: float = 0.02, tail: float = 3.0, dt: float = 0.01) -> bool:
    """True if a move of `distance` [m] can meet `kind` by time T [s] (see module doc).

    A (6, 6), B (6, 2): the linear model (`twipr_sim.plant.linearize` of the model);
    max_pitch [rad]; max_current [A] per wheel; band [m]; tail [s]: time after T within
    which the band move comes to rest at D; dt [s]: the LP's sample time.
    """
    if kind not in ("rest", "band"):
        raise ValueError(f"kind must be 'rest' or 'band', got {kind!r}")
    Ad, bd = _discrete(A, B, dt)
    k_T = max(round(T / dt), 1)
    N = k_T + (round(tail / dt) if kind == "band" else 0)
    nz, n = 4 * N, 5 * N  # z_1..z_N, then i_0..i_{N-1}

    def zi(k: int, j: int) -> int:  # column of state j of z_k (k = 1..N)
        return 4 * (k - 1) + j

    rows, cols, vals = [], [], []
    for k in range(N):  # z_{k+1} − Ad z_k − bd i_k = 0
        for j in range(4):
            r = 4 * k + j
            rows.append(r)
            cols.append(zi(k + 1, j))
            vals.append(1.0)
            if k > 0:
                for m in range(4):
                    rows.append(r)
                    cols.append(zi(k, m))
                    vals.append(-Ad[j, m])
            rows.append(r)
            cols.append(nz + k)
            vals.append(-bd[j])
    A_eq = sp.csr_matrix((vals, (rows, cols)), shape=(4 * N, n))
    b_eq = np.zeros(4 * N)
    lo = np.full(n, -np.inf)
    hi = np.full(n, np.inf)
    for k in range(1, N + 1):
        lo[zi(k, 1)], hi[zi(k, 1)] = -max_pitch, max_pitch
    lo[nz:], hi[nz:] = -max_current, max_current
    if kind == "rest":
        for j, v in enumerate((distance, 0.0, 0.0, 0.0)):
            lo[zi(N, j)] = hi[zi(N, j)] = v
    else:
        for k in range(k_T, N + 1):
            lo[zi(k, 0)], hi[zi(k, 0)] = distance - band, distance + band
        for j, v in enumerate((distance, 0.0, 0.0, 0.0)):
            lo[zi(N, j)] = hi[zi(N, j)] = v
    A_ub = b_ub = None
    if motor is not None:  # ±(R i_k + K_m (ẋ_k/r − θ̇_k)) ≤ limit, with z_0 = 0 at k = 0
        lim = motor.limit(margin)
        rows, cols, vals = [], [], []
        for k in range(N):
            for sgn, r in ((1.0, 2 * k), (-1.0, 2 * k + 1)):
                rows.append(r)
                cols.append(nz + k)
                vals.append(sgn * motor.resistance)
                if k > 0:
                    rows += [r, r]
                    cols += [zi(k, 2), zi(k, 3)]
                    vals += [sgn * motor.torque_constant / motor.wheel_radius,
                             -sgn * motor.torque_constant]
        A_ub = sp.csr_matrix((vals, (rows, cols)), shape=(2 * N, n))
        b_ub = np.full(2 * N, lim)
    res = scipy.optimize.linprog(np.zeros(n), A_ub=A_ub, b_ub=b_ub, A_eq=A_eq, b_eq=b_eq,
                                 bounds=np.column_stack([lo, hi]), method="highs-ipm",
                                 options={"time_limit": 30.0})
    return res.status == 0


def floor_time(A: ArrayLike, B: ArrayLike, *, lo: float = 1.0, hi: float = 8.0,
               tol: float = 0.01, **kwargs: Any) -> float:
    """The shortest feasible T [s] of `move_feasible` (same keywords), by bisection to
    `tol` [s] between `lo` (infeasible) and `hi` (feasible). Raises ValueError if `hi`
    is infeasible."""
    if not move_feasible(A, B, hi, **kwargs):
        raise ValueError(f"no feasible move within {hi} s")
    while hi - lo > tol:
        mid = 0.5 * (lo + hi)
        if move_feasible(A, B, mid, **kwargs):
            hi = mid
        else:
            lo = mid
    return hi
