"""LQR outer loop of the TWIPR (paper Sec. 4, eq. 25-32). Pure numpy/scipy, no rclpy.

State (paper eq. 4) `q = [x, θ, ψ, ẋ, θ̇, ψ̇]`  # [m, rad, rad, m/s, rad/s, rad/s]
Input (paper eq. 5) `u = [i_L, i_R]`         # [A] current setpoints of the two motors

Sign convention (as in python-control and the paper): the regulator is `u = −K q`, with
K the 2×6 gain minimising `∫ qᵀQq + uᵀRu dt` on `q̇ = A q + B u`.

Q of the paper (eq. 30 vs eq. 32)
---------------------------------
Eq. (30) prints `Q = diag(4, 3, 2, 3.5, 0.001, 0.9)`, but with that Q the yaw gain comes
out as ±1.000, not the ±3.16 printed in eq. (32); every other entry of eq. (32) is
reproduced. The yaw part of the model is the decoupled chain `ψ̇ = ψ̇`,
`ψ̈ = a66 ψ̇ + b61 (i_L − i_R)`; for such a chain the LQR gain on the position state is
`sqrt(Q_ψ / (R_L + R_R))·(±1)` *whatever* a66 and b61 are (the ARE's constant term), so
with R = I it is `sqrt(Q_ψ / 2)`. The printed 3.16 is `sqrt(10)` to three digits, i.e.
`Q_ψ = 2·3.16² = 19.97 ≈ 20`: the gain pins the weight down independently of any
modelling detail, and `20 → 2` is a dropped digit, whereas `1.00 → 3.16` is no plausible
typesetting slip. The ψ̇ gain does not decide it (0.659 for Q_ψ = 20, 0.648 for 2, printed
0.65). We therefore take eq. (32) as the truth and eq. (30) as misprinted:
`DEFAULT_Q = diag(4, 3, 20, 3.5, 0.001, 0.9)` reproduces all twelve entries of eq. (32)
within 0.012; `PAPER_Q` (the literal eq. 30) is kept for comparison.

Integral action (beyond the paper, docs/robustness.md)
-----------------------------------------------------
A slope, a body whose balance point is off the model's, or an accelerometer bias need a
steady current or a steady lean; state feedback alone pays for it with a steady position
error (3° of slope: 4.7 cm). With `lqr.integral_weight` q_ξ > 0 the LQR is designed on
the model augmented with ξ = ∫(x − x_ref) dt [m·s]:

    [ξ̇]   [0  e₁ᵀ] [ξ]   [0]
    [q̇] = [0   A ] [q] + [B] u,     Q_a = diag(q_ξ, Q),  R as before,

(the ARE of `design_lqr`; the same K as python-control's `lqr`, which a test checks),
giving `u = −K q − k_ξ ξ`. The regulator integrates the
along-track error of the LQR coordinates every LQR period, and stops integrating
(conditional integration) while a setpoint is clipped, with |k_ξ ξ| clamped to
`lqr.integral_limit` [A] (anti-windup). q_ξ = 0 is the paper's LQR exactly.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from functools import cached_property
from typing import TYPE_CHECKING, Any, ClassVar

import numpy as np
from numpy.typing import ArrayLike

from twipr_control import kernel
from twipr_control.reference import (
    MotorEnvelope,
    ReferenceGenerator,
    ReferenceParams,
    load_reference_params,
)
from twipr_msgs_py.errors import ParameterError, TwiprError
from twipr_msgs_py.params.schema import Section, param
from twipr_msgs_py.topics import LQR_PERIOD

if TYPE_CHECKING:
    from twipr_sim.model import ModelParams
    from twipr_sim.params import RobotParams

__all__ = [
    "DEFAULT_CURRENT_LIMIT",
    "DEFAULT_INTEGRAL_LIMIT",
    "DEFAULT_INTEGRAL_WEIGHT",
    "DEFAULT_Q",
    "DEFAULT_R",
    "PAPER_K",
    "PAPER_Q",
    "LqrController",
    "LqrDesign",
    "LqrDesignError",
    "LqrParams",
    "LqrParamsError",
    "OuterLoop",
    "augment_integral",
    "design_lqr",
    "design_lqr_integral",
    "load_lqr_params",
    "make_outer_loop",
]

STATE_NAMES = ("x", "theta", "psi", "x_dot", "theta_dot", "psi_dot")

#: Eq. (30) as printed: weights on [x, θ, ψ, ẋ, θ̇, ψ̇]  # [1/m², 1/rad², 1/rad², s²/m², ...]
PAPER_Q = np.diag([4.0, 3.0, 2.0, 3.5, 0.001, 0.9])
#: Eq. (30) with the yaw weight that reproduces eq. (32) (Q_ψ = 20, see module docstring).
DEFAULT_Q = np.diag([4.0, 3.0, 20.0, 3.5, 0.001, 0.9])
#: Eq. (31): R = I  # [1/A²]
DEFAULT_R = np.eye(2)
#: Eq. (32) as printed, for tests and comparison (u = −K q)  # [A/m, A/rad, A/rad, A·s/m, ...]
PAPER_K = np.array(
    [
        [-1.41, -3.09, -3.16, -2.14, -0.33, -0.65],
        [-1.41, -3.09, 3.16, -2.14, -0.33, 0.65],
    ]
)
#: Current setpoint limit per motor  # [A]
DEFAULT_CURRENT_LIMIT = 1.5
#: Weight q_ξ on ξ = ∫(x − x_ref) dt in the augmented LQR (docs/robustness.md)  # [1/(m² s²)]
DEFAULT_INTEGRAL_WEIGHT = 4.0
#: Anti-windup: largest |k_ξ ξ| per motor  # [A]
DEFAULT_INTEGRAL_LIMIT = 0.3



class LqrDesignError(TwiprError, ValueError):
    """The LQR problem is ill-posed (shapes, Q, R, stabilisability)."""


class LqrParamsError(ParameterError):
    """The `lqr` section of the parameter file is invalid."""


@dataclass(frozen=True)
class LqrDesign:
    """Result of `design_lqr`: the regulator is `u = −K q`.

    K: (m, n) state-feedback gain; S: (n, n) stabilising solution of the Riccati
    equation (paper P_c, eq. 27); poles: (n,) closed-loop eigenvalues of A − B K [1/s].
    With integral action (`design_lqr_integral`): K_i (m,) gain on ξ = ∫(x − x_ref) dt
    [A/(m·s)] (the regulator is u = −K q − K_i ξ), integral_weight q_ξ, and S, Q, poles
    those of the augmented (n+1)-state problem. Without: K_i = 0, integral_weight 0.
    """

    K: np.ndarray
    S: np.ndarray
    poles: np.ndarray
    Q: np.ndarray
    R: np.ndarray
    K_i: np.ndarray | None = None
    integral_weight: float = 0.0

    def __post_init__(self) -> None:
        if self.K_i is None:
            object.__setattr__(self, "K_i", np.zeros(self.K.shape[0]))


def _as_weight(W: ArrayLike, n: int, name: str) -> np.ndarray:
    """Coerce a weight to an (n, n) float matrix; a 1-D sequence (or scalar) is a diagonal."""
    try:
        arr = np.asarray(W, dtype=float)
    except (TypeError, ValueError) as exc:
        raise LqrDesignError(f"{name} must be numeric, got {W!r}") from exc
    if arr.ndim == 0:
        arr = np.full(n, float(arr))
    if arr.ndim == 1:
        if arr.shape[0] != n:
            raise LqrDesignError(f"{name} diagonal must have {n} entries, got {arr.shape[0]}")
        arr = np.diag(arr)
    if arr.shape != (n, n):
        raise LqrDesignError(f"{name} must be {n}x{n} (or a diagonal of {n}), got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise LqrDesignError(f"{name} contains non-finite entries")
    return arr


def _check_stabilisable(A: np.ndarray, B: np.ndarray) -> None:
    """PBH test: rank [A − λI, B] = n for every eigenvalue λ with Re λ ≥ 0."""
    n = A.shape[0]
    for lam in np.linalg.eigvals(A):
        if lam.real >= -1e-9:
            M = np.hstack([A - lam * np.eye(n), B])
            if np.linalg.matrix_rank(M, tol=1e-9 * max(1.0, np.abs(M).max())) < n:
                raise LqrDesignError(
                    f"(A, B) is not stabilisable: the mode at λ = {lam:.4g} is uncontrollable"
                )


def design_lqr(A: ArrayLike, B: ArrayLike, Q: ArrayLike = DEFAULT_Q,
               R: ArrayLike = DEFAULT_R) -> LqrDesign:
    """Continuous-time LQR (paper eq. 25-27) for `q̇ = A q + B u`, regulator `u = −K q`.

    A: (n, n), B: (n, m); Q: (n, n) symmetric positive semi-definite or its diagonal;
    R: (m, m) symmetric positive definite or its diagonal. Inputs are coerced to float
    arrays. Returns `LqrDesign(K, S, poles)` with `K = R⁻¹ Bᵀ S` (eq. 26) and S the
    stabilising solution of `S B R⁻¹ Bᵀ S − S A − Aᵀ S = Q` (eq. 27).
    Raises `LqrDesignError` (a ValueError) with the reason when the problem is ill-posed.
    """
    try:
        A = np.atleast_2d(np.asarray(A, dtype=float))
        B = np.asarray(B, dtype=float)
    except (TypeError, ValueError) as exc:
        raise LqrDesignError(f"A and B must be numeric arrays: {exc}") from exc
    if A.ndim != 2 or A.shape[0] != A.shape[1]:
        raise LqrDesignError(f"A must be square, got shape {A.shape}")
    n = A.shape[0]
    if B.ndim == 1:
        B = B.reshape(n, 1) if B.shape[0] == n else B
    if B.ndim != 2 or B.shape[0] != n:
        raise LqrDesignError(f"B must have {n} rows (like A), got shape {B.shape}")
    m = B.shape[1]
    if not (np.all(np.isfinite(A)) and np.all(np.isfinite(B))):
        raise LqrDesignError("A and B must be finite")
    Q = _as_weight(Q, n, "Q")
    R = _as_weight(R, m, "R")
    if not np.allclose(Q, Q.T, rtol=1e-10, atol=1e-12):
        raise LqrDesignError("Q must be symmetric")
    if not np.allclose(R, R.T, rtol=1e-10, atol=1e-12):
        raise LqrDesignError("R must be symmetric")
    qmin = float(np.linalg.eigvalsh(Q).min())
    if qmin < -1e-10 * max(1.0, float(np.abs(Q).max())):
        raise LqrDesignError(f"Q must be positive semi-definite (smallest eigenvalue {qmin:.3g})")
    rmin = float(np.linalg.eigvalsh(R).min())
    if rmin <= 0.0:
        raise LqrDesignError(f"R must be positive definite (smallest eigenvalue {rmin:.3g})")
    _check_stabilisable(A, B)
    import scipy.linalg  # here: the parameter schema above is read without scipy (0.4 s)

    try:
        S = scipy.linalg.solve_continuous_are(A, B, Q, R)
    except (np.linalg.LinAlgError, ValueError) as exc:
        raise LqrDesignError(
            f"no stabilising Riccati solution (is (Q, A) detectable?): {exc}"
        ) from exc
    S = 0.5 * (S + S.T)
    K = np.linalg.solve(R, B.T @ S)
    poles = np.linalg.eigvals(A - B @ K)
    if not np.all(poles.real < 0.0):
        raise LqrDesignError(
            "the Riccati solution does not stabilise A − BK (a mode on the imaginary axis is "
            "unobservable from Q); add weight on it"
        )
    return LqrDesign(K=K, S=S, poles=poles, Q=Q, R=R)


def design_lqr_integral(A: ArrayLike, B: ArrayLike, Q: ArrayLike = DEFAULT_Q,
                        R: ArrayLike = DEFAULT_R,
                        integral_weight: float = DEFAULT_INTEGRAL_WEIGHT) -> LqrDesign:
    """LQR with integral action on the position x (state 0), designed as an augmented LQR.

    Parameters
    ----------
    A, B, Q, R : as `design_lqr` (n = 6 states [x, θ, ψ, ẋ, θ̇, ψ̇], m = 2 inputs [A]).
    integral_weight : q_ξ ≥ 0, the weight on ξ = ∫(x − x_ref) dt [1/(m² s²)]; 0 gives
        `design_lqr(A, B, Q, R)` with K_i = 0.

    Returns
    -------
    LqrDesign
        K (m, n) on q, K_i (m,) on ξ [A/(m·s)]; S, Q, poles of the (n+1)-state problem
        `[ξ̇; q̇] = [[0, e₁ᵀ], [0, A]] [ξ; q] + [0; B] u` (`augment_integral`),
        Q_a = diag(q_ξ, Q): the design python-control's `lqr(A_a, B_a, Q_a, R)` gives,
        solved with scipy's ARE like `design_lqr`.

    Raises
    ------
    LqrDesignError
        Bad shapes or weights, or a problem without a stabilising solution.
    """
    base = design_lqr(A, B, Q, R)  # validates A, B, Q, R
    q_i = float(integral_weight)
    if not (np.isfinite(q_i) and q_i >= 0.0):
        raise LqrDesignError(f"integral_weight must be finite and >= 0, got {integral_weight!r}")
    if q_i == 0.0:
        return base
    Aa, Ba = augment_integral(A, B)
    Qa = np.zeros(Aa.shape)
    Qa[0, 0] = q_i
    Qa[1:, 1:] = base.Q
    # the same ARE as python-control's `lqr` (tests/control/test_lqr.py checks that), with
    # scipy: importing python-control costs ~2.5 s, at every LQR node start
    d = design_lqr(Aa, Ba, Qa, base.R)
    return LqrDesign(K=d.K[:, 1:].copy(), S=d.S, poles=d.poles, Q=Qa, R=base.R,
                     K_i=d.K[:, 0].copy(), integral_weight=q_i)


def augment_integral(A: ArrayLike, B: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
    """The model with the integrator ξ̇ = x in front: (A_a (n+1, n+1), B_a (n+1, m)).

    State [ξ, x, θ, ψ, ẋ, θ̇, ψ̇], ξ = ∫(x − x_ref) dt [m s]; the reference's part of ξ̇
    is an input the regulator does not see, as x_ref is in `LqrController`."""
    A = np.atleast_2d(np.asarray(A, dtype=float))
    B = np.asarray(B, dtype=float).reshape(A.shape[0], -1)
    n, m = B.shape
    Aa = np.zeros((n + 1, n + 1))
    Aa[0, 1] = 1.0  # ξ̇ = x
    Aa[1:, 1:] = A
    return Aa, np.vstack([np.zeros((1, m)), B])


@dataclass(frozen=True)
class LqrParams(Section):
    """The `lqr` section of the parameter file."""

    SECTION: ClassVar[str] = "lqr"
    ERROR: ClassVar[type[ParameterError]] = LqrParamsError

    q: tuple[float, ...] = param(
        tuple(float(v) for v in np.diag(DEFAULT_Q)), "",
        "diagonal of the LQR state weight Q for [x, theta, psi, x_dot, theta_dot, psi_dot] "
        "(>= 0)", 0.0, 1e9, length=6)
    r: tuple[float, ...] = param((1.0, 1.0), "1/A^2",
                                 "diagonal of the LQR input weight R for [i_L, i_R] (> 0)",
                                 1e-12, 1e9, length=2)
    current_limit: float = param(DEFAULT_CURRENT_LIMIT, "A", "current setpoint clip per motor",
                                 1e-3, 100.0)
    integral_weight: float = param(
        DEFAULT_INTEGRAL_WEIGHT, "1/(m^2 s^2)", "weight q_xi on the integrated position error "
        "xi = int(x - x_ref) dt of the augmented LQR (0 = no integral action, the paper's "
        "LQR; docs/robustness.md)", 0.0, 1e6)
    integral_limit: float = param(
        DEFAULT_INTEGRAL_LIMIT, "A", "anti-windup: the integral term k_xi*xi is clamped to "
        "+-this per motor (the integrator also stops while a setpoint is clipped)",
        0.0, 100.0)

    def design(self, A: ArrayLike, B: ArrayLike) -> LqrDesign:
        """`design_lqr_integral(A, B, diag(q), diag(r), integral_weight)` (q_ξ = 0: the
        plain `design_lqr`)."""
        return design_lqr_integral(A, B, np.diag(self.q), np.diag(self.r),
                                   self.integral_weight)


def load_lqr_params(mapping: Mapping[str, Any] | None) -> LqrParams:
    """Validate the `lqr` section (`q`: 6 floats, `r`: 2 floats, `current_limit` [A]).

    Missing keys take the defaults (DEFAULT_Q, R = I, 1.5 A). Raises `LqrParamsError`.
    """
    return LqrParams.from_mapping(mapping)


class LqrController:
    """`i = u_ff − K (q − q_ref) − k_ξ ξ`, clipped to ±current_limit per motor (plain floats).

    Runs every 2.5 ms in the LQR node and the ROS-free runner: twipr_control.kernel's
    `lqr_step`, compiled by numba (`compiled=False`: as written, the same floats). The yaw
    error is wrapped to (−π, π] so a goal yaw of +179° seen from −179° turns 2°, not 358°.

    Integral action (`K_i` ≠ 0, `design_lqr_integral`): after each step ξ += dt·(x − x_ref)
    unless a setpoint was clipped (conditional integration), then |k_ξ ξ| is clamped to
    `integral_limit` [A] per motor (anti-windup). `reset()` empties the integrator.
    """

    __slots__ = ("_g", "_k", "_ki", "_step", "_xi_max", "compiled", "current_limit", "dt",
                 "integral_limit", "saturated", "xi")

    def __init__(self, K: ArrayLike, current_limit: float = DEFAULT_CURRENT_LIMIT,
                 K_i: ArrayLike | None = None, dt: float = 0.0,
                 integral_limit: float = DEFAULT_INTEGRAL_LIMIT, *,
                 compiled: bool = True) -> None:
        if K_i is None:
            K_i = getattr(K, "K_i", None)
        K = np.asarray(getattr(K, "K", K), dtype=float)
        if K.shape != (2, 6) or not np.all(np.isfinite(K)):
            raise LqrDesignError(f"K must be a finite 2x6 gain, got shape {K.shape}")
        current_limit = float(current_limit)
        if not (math.isfinite(current_limit) and current_limit > 0.0):
            raise LqrDesignError(f"current_limit must be > 0 [A], got {current_limit}")
        ki = np.zeros(2) if K_i is None else np.asarray(K_i, dtype=float).reshape(-1)
        if ki.shape != (2,) or not np.all(np.isfinite(ki)):
            raise LqrDesignError(f"K_i must be 2 finite gains [A/(m s)], got {K_i!r}")
        dt, integral_limit = float(dt), float(integral_limit)
        if np.any(ki != 0.0) and not (math.isfinite(dt) and dt > 0.0):
            raise LqrDesignError(f"integral action needs the LQR period dt > 0 [s], got {dt}")
        if not (math.isfinite(integral_limit) and integral_limit >= 0.0):
            raise LqrDesignError(f"integral_limit must be >= 0 [A], got {integral_limit}")
        self._k = tuple(tuple(float(v) for v in row) for row in K)
        self._ki = (float(ki[0]), float(ki[1]))
        kmax = float(np.abs(ki).max())
        self._xi_max = integral_limit / kmax if kmax > 0.0 else 0.0  # [m s]
        self.current_limit = current_limit  # [A]
        self.integral_limit = integral_limit  # [A]
        self.dt = dt  # LQR period [s]
        self.xi = 0.0  # ξ = ∫(x − x_ref) dt  # [m s]
        self.saturated = False  # last step clipped at least one setpoint
        # the law: twipr_control.kernel's lqr_step, compiled by numba or as written (gains
        # vector: a float64 array, or a tuple of floats for CPython)
        g = [v for row in self._k for v in row] + [*self._ki, self._xi_max, current_limit, dt]
        assert len(g) == kernel.GAINS_SIZE
        self.compiled = bool(compiled)
        self._g: Any = np.array(g, dtype=float) if self.compiled else tuple(g)
        self._step = kernel.KERNEL.functions(self.compiled).lqr_step
        if self.compiled and not self._step.signatures:  # load it now, not at the first step
            self._step(self._g, 0.0, *(0.0,) * 14)

    @property
    def K(self) -> np.ndarray:
        """The gain (2, 6) as a fresh array."""
        return np.array(self._k)

    @property
    def K_i(self) -> np.ndarray:
        """The integral gain (2,) [A/(m s)] as a fresh array (zeros: no integral action)."""
        return np.array(self._ki)

    def reset(self, xi: float = 0.0) -> None:
        """Set the integrator ξ [m s] (0: empty, e.g. after the robot was stood up)."""
        self.xi = float(xi)
        self.saturated = False

    def step(
        self, q: Sequence[float], q_ref: Sequence[float], u_ff: Sequence[float] = (0.0, 0.0)
    ) -> tuple[float, float]:
        """Current setpoints (i_L_ref, i_R_ref) [A] for estimate q and reference q_ref (6,)
        (twipr_control.kernel.lqr_step)."""
        i_l, i_r, self.saturated, self.xi = self._step(
            self._g, self.xi, q[0], q[1], q[2], q[3], q[4], q[5], q_ref[0], q_ref[1],
            q_ref[2], q_ref[3], q_ref[4], q_ref[5], u_ff[0], u_ff[1])
        return float(i_l), float(i_r)


@dataclass(frozen=True)
class OuterLoop:
    """The designed outer loop: linear model, LQR design and the two sections it came from.

    A (6, 6), B (6, 2): `twipr_sim.plant.linearize` of the controller's model; design:
    `lqr.design(A, B)`.
    `controller()` and `generator()` build fresh run-time objects (the generator holds
    the plan, so each run / provisional plan gets its own).
    """

    A: np.ndarray
    B: np.ndarray
    design: LqrDesign
    lqr: LqrParams
    reference: ReferenceParams
    motor: MotorEnvelope | None = None

    def controller(self, dt: float = LQR_PERIOD, *, compiled: bool = True) -> LqrController:
        """`LqrController` of the design (K, K_i) with lqr.current_limit and
        lqr.integral_limit; dt: the LQR period [s] the integrator steps with; compiled:
        its law compiled by numba (False: as written)."""
        return LqrController(self.design.K, self.lqr.current_limit, self.design.K_i, dt,
                             self.lqr.integral_limit, compiled=compiled)

    @cached_property
    def _generator(self) -> ReferenceGenerator:
        return ReferenceGenerator(self.A, self.B, params=self.reference, motor=self.motor)

    def generator(self) -> ReferenceGenerator:
        """`ReferenceGenerator(A, B, params=reference, motor=motor)`, holding the origin:
        a `fresh` copy of one built once (its constants are not computed again)."""
        return self._generator.fresh()


def make_outer_loop(model: ModelParams | RobotParams,
                    lqr: LqrParams | Mapping[str, Any] | None = None,
                    reference: ReferenceParams | Mapping[str, Any] | None = None) -> OuterLoop:
    """The outer loop as the LQR node and the ROS-free runner build it.

    model: the controller's model (`twipr_sim.model.ModelParams`, the `model`
    section; a RobotParams is taken as the model too); lqr / reference: the `lqr` and
    `reference` sections (params objects or their nested mappings, None = defaults).
    A, B are `twipr_sim.plant.linearize` of the model on a flat floor.
    """
    from twipr_sim.model import ModelParams
    from twipr_sim.plant import linearize  # the model's physics are the simulator's

    lqr_p = lqr if isinstance(lqr, LqrParams) else load_lqr_params(lqr)
    ref_p = (reference if isinstance(reference, ReferenceParams)
             else load_reference_params(reference))
    robot = model.as_robot() if isinstance(model, ModelParams) else model
    A, B = linearize(robot)
    motor = MotorEnvelope.from_model(robot)
    motor.check(ref_p)
    return OuterLoop(A, B, lqr_p.design(A, B), lqr_p, ref_p, motor)
