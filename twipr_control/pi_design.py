"""Current-loop PI designs (paper Sec. 3): continuous designs, GA search, discretisation.

Plant (eq. 15-16): the armature current with the shaft held, ``G_i(s) = k/(T s + 1)`` with
``k = 1/R  # [A/V]`` and ``T = L/R  # [s]``. Every controller here is ``C(s) = kp + ki/s``
acting on the error ``e = i_ref − i  # [A]`` and producing the armature voltage ``# [V]``.

Three designs (Table 2):

- ``design_robust_pi``: the paper's robust PI, ``Ti = a·T`` and eq. (21) for ``kp``; with
  ``a = 1`` the PI zero cancels the plant pole and the closed loop is first order with the
  requested 2 % settling time and no overshoot.
- ``design_mo``: magnitude optimum, I only, ``Ti = 2kT`` (``kp = 0``).
- ``paper_ga``: the paper's genetic-algorithm result ``0.064 + 9936/s``; ``design_ga`` runs a
  real, seeded evolutionary search (differential evolution) on the ITAE criterion.

The loop runs at ``Ts = 0.25 ms``, about twice ``T``. ``discretize`` turns a design into
gains of one run-time structure (backward-Euler PI, `twipr_control.current_pi.DiscretePI`);
for the robust design it re-designs in discrete time: the PI zero cancels the ZOH plant pole
``p = exp(−Ts/T)`` and the remaining closed-loop pole is the continuous one mapped by
``z = exp(s·Ts)``, so the sampled step response equals the continuous design's at every
sample (``cancel``, the ideal loop). The hardware applies the voltage computed from the
sample at ``t_k`` only at ``t_k + D·Ts`` (sensing + computation,
robot.current_loop_delay_samples, default 0.5; `DelayedZoh`), and the robust PI that runs
is designed for that delayed loop (``delay``: same zero, the largest gain without
overshoot). The step metrics (``step_metrics``) live here too, since the GA search reports
them. docs/current_loop.md.

No rclpy here: numpy/scipy for design (the run-time PI is `twipr_control.current_pi`, the
step analysis `twipr_control.pi_analysis`).
"""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from twipr_msgs_py.errors import TwiprError
from twipr_msgs_py.topics import PI_PERIOD

__all__ = [
    "DEFAULT_TS",
    "DESIGN_NAMES",
    "DISCRETE_METHODS",
    "GA_BOUNDS",
    "MAX_DELAY_SAMPLES",
    "PAPER_GA_KI",
    "PAPER_GA_KP",
    "ROBUST_METHODS",
    "WIDE_GA_BOUNDS",
    "DelayedZoh",
    "DesignError",
    "DiscretePiGains",
    "GaSearchResult",
    "PiDesign",
    "StepMetrics",
    "closed_loop_poles",
    "design_by_name",
    "design_ga",
    "design_mo",
    "design_robust_pi",
    "discretize",
    "itae",
    "paper_ga",
    "step_metrics",
]

DESIGN_NAMES = ("robust", "mo", "ga")
PAPER_GA_KP = 0.064  # [V/A]      paper Sec. 3.2, R_ga(s) = 0.064 + 9936/s
PAPER_GA_KI = 9936.0  # [V/(A·s)]
DEFAULT_TS = PI_PERIOD  # [s] current-loop period Ts (owner: twipr_msgs_py.topics)
GA_BOUNDS = ((0.0, 10.0), (1.0, 1.0e4))  # (kp [V/A], ki [V/(A·s)]) default search box
WIDE_GA_BOUNDS = ((0.0, 100.0), (1.0, 1.0e6))  # a box wide enough to show the bound effect


class DesignError(TwiprError, ValueError):
    """Invalid design input (non-positive k, T, settling time, bad band, unknown design...)."""


def _positive(name: str, value: Any) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError) as exc:
        raise DesignError(f"{name} must be a number, got {value!r}") from exc
    if not math.isfinite(v) or v <= 0.0:
        raise DesignError(f"{name} must be a positive finite number, got {value!r}")
    return v


def _band(value: Any) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError) as exc:
        raise DesignError(f"band must be a number, got {value!r}") from exc
    if not 0.0 < v < 1.0:
        raise DesignError(f"band must lie in (0, 1) (0.02 is the 2 % band), got {value!r}")
    return v


# --------------------------------------------------------------------------- designs


@dataclass(frozen=True)
class PiDesign:
    """Continuous PI ``C(s) = kp + ki/s`` on the current error.

    kp  # [V/A], ki  # [V/(A·s)], ti = kp/ki  # [s] (paper's ``R(s) = kp(1 + 1/(s·Ti))``);
    ``ti`` is None when there is no proportional part (MO: ``R(s) = 1/(Ti·s)``, ki = 1/Ti).
    """

    name: str
    kp: float
    ki: float
    ti: float | None

    def to_dict(self) -> dict[str, Any]:
        return {"name": self.name, "kp": self.kp, "ki": self.ki, "ti": self.ti}


def design_robust_pi(
    k: float, T: float, settling_time: float = 1e-3, band: float = 0.02, a: float = 1.0
) -> PiDesign:
    """Robust PI of paper eq. (17)-(21): ``Ti = a·T``, ``kp = −Ti·ln(band)/(k·T_set)``.

    With ``a = 1`` (the paper's choice) the zero cancels the plant pole and the closed loop
    is ``1/(τ s + 1)`` with ``τ = T_set/ln(1/band)``: 0 % overshoot and exactly ``T_set`` to
    the band. ``a > 1`` keeps two real poles (no oscillation, eq. 19) but eq. (21) is then
    only the paper's approximation of the settling time. k  # [A/V], T, settling_time  # [s].
    """
    k = _positive("k", k)
    T = _positive("T", T)
    settling_time = _positive("settling_time", settling_time)
    band = _band(band)
    a = _positive("a", a)
    if a < 1.0:
        raise DesignError(f"a = Ti/T must be >= 1 for the robust (no-overshoot) PI, got {a!r}")
    ti = a * T  # [s]
    kp = -ti * math.log(band) / (k * settling_time)  # [V/A] eq. (21)
    return PiDesign("robust", kp, kp / ti, ti)


def design_mo(k: float, T: float) -> PiDesign:
    """Magnitude optimum for a first-order plant: I controller ``1/(Ti s)``, ``Ti = 2kT``.

    Closed loop ``1/(2T²s² + 2Ts + 1)`` (damping 1/√2, 4.3 % overshoot). kp = 0, ti None.
    """
    k = _positive("k", k)
    T = _positive("T", T)
    return PiDesign("mo", 0.0, 1.0 / (2.0 * k * T), None)


def paper_ga() -> PiDesign:
    """The paper's GA-tuned PI, ``R_ga(s) = 0.064 + 9936/s`` (used for 'ga' in the loop)."""
    return PiDesign("ga", PAPER_GA_KP, PAPER_GA_KI, PAPER_GA_KP / PAPER_GA_KI)


def design_by_name(
    name: str, k: float, T: float, settling_time: float = 1e-3, band: float = 0.02
) -> PiDesign:
    """'robust' | 'mo' | 'ga' (the paper's published GA gains) -> PiDesign."""
    if name == "robust":
        return design_robust_pi(k, T, settling_time, band)
    if name == "mo":
        return design_mo(k, T)
    if name == "ga":
        _positive("k", k)
        _positive("T", T)
        return paper_ga()
    raise DesignError(f"unknown current PI design {name!r}; expected one of {DESIGN_NAMES}")


# --------------------------------------------------------------------------- metrics


@dataclass(frozen=True)
class StepMetrics:
    """2 % settling time ``t_settle  # [s]`` (nan if never settled) and overshoot ``# [%]``."""

    t_settle: float
    overshoot_pct: float

    def to_dict(self) -> dict[str, float | None]:
        t2 = None if math.isnan(self.t_settle) else self.t_settle * 1e3
        return {"t2_ms": t2, "overshoot_pct": self.overshoot_pct}


def step_metrics(
    t: Sequence[float] | np.ndarray,
    y: Sequence[float] | np.ndarray,
    final: float | None = None,
    band: float = 0.02,
) -> StepMetrics:
    """Settling time and overshoot of a step response, as python-control ``step_info``.

    Settling time: the first sample after the last one with ``|y/final − 1| >= band``,
    measured from ``t[0]``; overshoot ``100·(max(y) − final)/final`` (>= 0). ``final``
    defaults to the last sample. The only difference from ``step_info``: a relative
    tolerance of 1e-9 on the band edge, so a response that lands on the edge at a sample
    (the discrete robust PI does so by construction) is settled there, not one sample later.
    """
    t = np.asarray(t, dtype=float)
    y = np.asarray(y, dtype=float)
    band = _band(band)
    if t.ndim != 1 or t.shape != y.shape or t.size < 2:
        raise ValueError("t and y must be 1-D arrays of the same length (>= 2)")
    yf = float(y[-1]) if final is None else float(final)
    if yf == 0.0 or not math.isfinite(yf):
        raise ValueError(f"final value must be finite and non-zero, got {yf}")
    sgn = math.copysign(1.0, yf)
    outside = np.nonzero(np.abs(y / yf - 1.0) >= band * (1.0 + 1e-9))[0]
    settled = 0 if outside.size == 0 else int(outside[-1]) + 1
    t_settle = float(t[settled] - t[0]) if settled < t.size else math.nan
    dy = float(np.max(sgn * y)) - abs(yf)
    overshoot = 100.0 * dy / abs(yf) if dy > 0.0 else 0.0
    return StepMetrics(t_settle, overshoot)


def _check_design(design: PiDesign) -> tuple[float, float]:
    kp, ki = float(design.kp), float(design.ki)
    if not (math.isfinite(kp) and math.isfinite(ki)) or kp < 0.0 or ki <= 0.0:
        raise DesignError(f"design {design.name!r} needs kp >= 0 and ki > 0, got {kp}, {ki}")
    return kp, ki


def closed_loop_poles(design: PiDesign, k: float, T: float) -> np.ndarray:
    """Poles ``# [1/s]`` of ``C G/(1 + C G)``: roots of ``T s² + (1 + k kp) s + k ki``."""
    kp, ki = _check_design(design)
    k, T = _positive("k", k), _positive("T", T)
    return np.roots([T, 1.0 + k * kp, k * ki])


def _step_analytic(kp: float, ki: float, k: float, T: float, t: np.ndarray) -> np.ndarray:
    """Unit-step current of the continuous PI loop by partial fractions (fast, for the search).

    ``Y(s) = k(kp s + ki) / (s (T s² + (1 + k kp) s + k ki))``; a double pole is split by a
    relative 1e-7 so the formula stays valid (error far below the grid resolution).
    """
    a2, a1, a0 = T, 1.0 + k * kp, k * ki
    b1, b0 = k * kp, k * ki
    disc = a1 * a1 - 4.0 * a2 * a0
    if abs(disc) < 1e-14 * a1 * a1:
        a1 *= 1.0 + 1e-7
        disc = a1 * a1 - 4.0 * a2 * a0
    sq = np.sqrt(complex(disc))
    p1, p2 = (-a1 + sq) / (2.0 * a2), (-a1 - sq) / (2.0 * a2)
    r1 = (b1 * p1 + b0) / (a2 * p1 * (p1 - p2))
    r2 = (b1 * p2 + b0) / (a2 * p2 * (p2 - p1))
    y = 1.0 + r1 * np.exp(p1 * t) + r2 * np.exp(p2 * t)
    return y.real


def itae(t: np.ndarray, y: np.ndarray, ref: float = 1.0) -> float:
    """ITAE criterion ``J = ∫ t·|ref − y(t)| dt``  # [A·s²] (trapezoidal rule)."""
    e = np.abs(ref - np.asarray(y, dtype=float)) * np.asarray(t, dtype=float)
    return float(np.trapezoid(e, t))


# --------------------------------------------------------------------------- GA search


@dataclass(frozen=True)
class GaSearchResult:
    """What the evolutionary ITAE search found, beside the paper's 0.064 + 9936/s.

    itae values  # [A·s²] over ``horizon  # [s]``; ``u_peak``  # [V] the largest voltage the
    continuous loop asks for on a 1 A step (the search sees no voltage limit);
    ``at_bound`` says which of (kp, ki) ended on an upper bound.
    """

    design: PiDesign
    itae: float
    paper_itae: float
    bounds: tuple[tuple[float, float], tuple[float, float]]
    horizon: float
    nfev: int
    seed: int
    at_bound: tuple[bool, bool]
    u_peak: float
    paper_u_peak: float
    metrics: StepMetrics
    paper_metrics: StepMetrics = field(default_factory=lambda: StepMetrics(math.nan, math.nan))

    def to_dict(self) -> dict[str, Any]:
        return {
            "method": "scipy.optimize.differential_evolution (seeded, bounded)",
            "objective": "ITAE J = integral_0^horizon t*|1 - i(t)| dt, unit step, continuous loop",
            "seed": self.seed,
            "horizon_ms": self.horizon * 1e3,
            "bounds": {"kp": list(self.bounds[0]), "ki": list(self.bounds[1])},
            "kp": self.design.kp,
            "ki": self.design.ki,
            "itae": self.itae,
            "t2_ms": self.metrics.to_dict()["t2_ms"],
            "overshoot_pct": self.metrics.overshoot_pct,
            "u_peak_v": self.u_peak,
            "at_upper_bound": {"kp": self.at_bound[0], "ki": self.at_bound[1]},
            "nfev": self.nfev,
            "paper": {
                "kp": PAPER_GA_KP,
                "ki": PAPER_GA_KI,
                "itae": self.paper_itae,
                "t2_ms": self.paper_metrics.to_dict()["t2_ms"],
                "overshoot_pct": self.paper_metrics.overshoot_pct,
                "u_peak_v": self.paper_u_peak,
            },
            "itae_ratio_found_over_paper": self.itae / self.paper_itae,
        }


def _u_peak(kp: float, ki: float, k: float, T: float, t: np.ndarray) -> float:
    y = _step_analytic(kp, ki, k, T, t)
    e = 1.0 - y
    integ = np.concatenate(([0.0], np.cumsum(0.5 * (e[1:] + e[:-1]) * np.diff(t))))
    return float(np.max(np.abs(kp * e + ki * integ)))


def design_ga(
    k: float,
    T: float,
    seed: int = 0,
    bounds: Sequence[Sequence[float]] = GA_BOUNDS,
    horizon: float = 10e-3,
    n_points: int = 2001,
    maxiter: int = 60,
    popsize: int = 15,
) -> GaSearchResult:
    """Evolutionary PI search minimising ITAE of the unit-step continuous loop.

    ``scipy.optimize.differential_evolution`` (seeded, deterministic) over ``bounds``
    ``((kp_min, kp_max) # [V/A], (ki_min, ki_max) # [V/(A·s)])`` with the ITAE
    ``∫_0^horizon t|e| dt`` on ``n_points`` samples of the analytic step response. The
    objective has no voltage limit, so a wider ``ki`` bound always buys a faster loop: the
    optimum sits on the upper ``ki`` bound. The default bound ki <= 1e4 is the one the
    paper's 9936 suggests; the search then finds kp ≈ 0 (ITAE is flat in kp there).
    """
    k, T = _positive("k", k), _positive("T", T)
    horizon = _positive("horizon", horizon)
    from scipy.optimize import differential_evolution

    b = tuple((float(lo), float(hi)) for lo, hi in bounds)
    if len(b) != 2 or any(not (0.0 <= lo < hi) for lo, hi in b) or b[1][0] <= 0.0:
        raise DesignError(f"bounds must be ((kp_lo, kp_hi), (ki_lo, ki_hi)), 0 <= lo < hi, "
                          f"ki_lo > 0; got {bounds!r}")
    t = np.linspace(0.0, horizon, int(n_points))

    def cost(x: np.ndarray) -> float:
        return itae(t, _step_analytic(float(x[0]), float(x[1]), k, T, t))

    res = differential_evolution(
        cost, b, seed=seed, maxiter=maxiter, popsize=popsize, tol=1e-10, polish=True
    )
    kp, ki = float(res.x[0]), float(res.x[1])
    found = PiDesign("ga_search", kp, ki, kp / ki if kp > 0.0 else None)
    at_bound = [abs(v - hi) <= 1e-6 * max(1.0, hi) for v, (_, hi) in zip(res.x, b, strict=True)]
    paper_cost = itae(t, _step_analytic(PAPER_GA_KP, PAPER_GA_KI, k, T, t))
    fine = np.linspace(0.0, horizon, 20001)

    def metrics(kp_: float, ki_: float) -> StepMetrics:
        return step_metrics(fine, _step_analytic(kp_, ki_, k, T, fine), final=1.0)

    return GaSearchResult(
        design=found,
        itae=float(res.fun),
        paper_itae=paper_cost,
        bounds=(b[0], b[1]),
        horizon=horizon,
        nfev=int(res.nfev),
        seed=int(seed),
        at_bound=(bool(at_bound[0]), bool(at_bound[1])),
        u_peak=_u_peak(kp, ki, k, T, fine),
        paper_u_peak=_u_peak(PAPER_GA_KP, PAPER_GA_KI, k, T, fine),
        metrics=metrics(kp, ki),
        paper_metrics=metrics(PAPER_GA_KP, PAPER_GA_KI),
    )


# --------------------------------------------------------------------------- discrete


@dataclass(frozen=True)
class DiscretePiGains:
    """Gains of the run-time PI ``u_k = kp·e_k + I_k``, ``I_k = I_{k−1} + ki·Ts·e_k``.

    (backward-Euler integral, ``C(z) = kp + ki·Ts·z/(z − 1)``). kp  # [V/A],
    ki  # [V/(A·s)], ts  # [s]; ``method`` says how they were obtained from ``name``'s design.
    """

    name: str
    kp: float
    ki: float
    ts: float
    method: str

    @property
    def zero(self) -> float:
        """PI zero in the z-plane, ``kp/(kp + ki·Ts)``."""
        return self.kp / (self.kp + self.ki * self.ts)

    def to_dict(self) -> dict[str, Any]:
        return {"name": self.name, "kp": self.kp, "ki": self.ki, "ts": self.ts,
                "method": self.method}


DISCRETE_METHODS = ("delay", "cancel", "backward_euler", "tustin", "forward_euler")
ROBUST_METHODS = ("delay", "cancel", "backward_euler")
"""What `current_pi.robust_method` may choose for the robust PI that runs (docs/current_loop.md)."""
MAX_DELAY_SAMPLES = 8.0  # [samples of Ts] largest modelled sensing + computation delay


def _delay(value: Any) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError) as exc:
        raise DesignError(f"delay must be a number of samples, got {value!r}") from exc
    if not (math.isfinite(v) and 0.0 <= v <= MAX_DELAY_SAMPLES):
        raise DesignError(f"delay must lie in [0, {MAX_DELAY_SAMPLES:g}] samples, got {value!r}")
    return v


@dataclass(frozen=True)
class DelayedZoh:
    """The current plant ``k/(Ts+1)`` sampled at ``ts`` with the voltage applied ``delay``
    samples after the sample it was computed from (sensing + computation).

    With ``delay = n + f`` (``n`` whole samples, ``0 <= f < 1``) the voltage in force over
    ``[t_j, t_j + f·ts)`` is ``u_{j−n−1}`` and over ``[t_j + f·ts, t_{j+1})`` it is
    ``u_{j−n}``, so ``i_{j+1} = p·i_j + k·(b0·u_{j−n} + b1·u_{j−n−1})`` with
    ``p = e^(−ts/T)``, ``b0 = 1 − p^(1−f)``, ``b1 = p^(1−f) − p``, i.e.
    ``G(z) = k (b0 z + b1) / (z^(n+1) (z − p))`` (the modified z-transform).
    """

    k: float
    T: float
    ts: float
    delay: float

    @property
    def n(self) -> int:
        """Whole samples of delay."""
        return math.floor(self.delay)

    @property
    def f(self) -> float:
        """Fraction of a sample after which the new voltage takes over."""
        return self.delay - self.n

    @property
    def p(self) -> float:
        return math.exp(-self.ts / self.T)

    @property
    def b(self) -> tuple[float, float]:
        """(b0, b1): the shares of the new and of the previous voltage in one interval."""
        q = math.exp(-(1.0 - self.f) * self.ts / self.T)  # p^(1−f)
        return 1.0 - q, q - self.p


def _peak(kp: float, kits: float, plant: DelayedZoh, n_samples: int) -> float:
    """Largest current [A] of the unsaturated loop's 1 A step on `plant` (exact: within
    each constant-voltage segment the current is monotonic, so the peak is at a segment
    end, a sample or a switching instant)."""
    k, n, f = plant.k, plant.n, plant.f
    e_a = math.exp(-f * plant.ts / plant.T)
    e_b = math.exp(-(1.0 - f) * plant.ts / plant.T)
    hist = [0.0] * (n + 2)  # u_{j}, u_{j−1}, …, u_{j−n−1}
    i = integ = peak = 0.0
    for _ in range(n_samples):
        e = 1.0 - i
        integ += kits * e
        hist = [kp * e + integ, *hist[:-1]]
        u_new, u_old = hist[n], hist[n + 1]
        if f > 0.0:
            i = k * u_old + (i - k * u_old) * e_a
            peak = max(peak, i)
        i = k * u_new + (i - k * u_new) * e_b
        peak = max(peak, i)
    return peak


@functools.lru_cache(maxsize=64)
def _delay_design(k: float, T: float, Ts: float, delay: float, s1: float
                  ) -> tuple[float, float, float]:
    """(kp, ki, Kc) of the delay-aware robust PI (see `discretize`, method 'delay')."""
    plant = DelayedZoh(k, T, Ts, delay)
    p = plant.p
    z1 = math.exp(s1 * Ts)
    kc = (1.0 - z1) / (k * (1.0 - p))  # [V/A] the zero-delay gain: closed-loop pole z1
    if delay > 0.0:
        horizon = 400 + 100 * plant.n  # samples: the slowest no-overshoot loop settles in ~40

        def overshoots(gain: float) -> bool:
            return _peak(gain * p, gain * (1.0 - p), plant, horizon) > 1.0 + 1e-9

        if overshoots(kc):  # lower the gain to the largest one without overshoot
            lo, hi = 0.0, kc
            for _ in range(60):
                mid = 0.5 * (lo + hi)
                lo, hi = (lo, mid) if overshoots(mid) else (mid, hi)
            kc = lo
    return kc * p, kc * (1.0 - p) / Ts, kc


def discretize(
    design: PiDesign, k: float, T: float, Ts: float = DEFAULT_TS, method: str | None = None,
    delay: float = 0.0,
) -> DiscretePiGains:
    """Discrete gains for period ``Ts  # [s]`` of the plant ``k/(Ts+1)`` under ZOH.

    Methods (all land in the one backward-Euler structure of ``DiscretePI``):

    - ``cancel`` (default for 'robust' at ``delay = 0``): ZOH plant ``k(1−p)/(z−p)``,
      ``p = exp(−Ts/T)``. ``C(z) = Kc (z − p)/(z − 1)`` cancels p; the closed loop is
      ``(1 − z1)/(z − z1)`` with ``z1 = exp(s1·Ts)``, s1 the slowest continuous
      closed-loop pole, i.e. for the robust design ``z1 = band^(Ts/T_set)``.
      ``Kc = (1 − z1)/(k(1 − p))``, ``kp = Kc·p``, ``ki·Ts = Kc(1 − p)``.
    - ``delay`` (default for 'robust' at ``delay > 0``): the paper's method on the
      sampled plant with ``delay`` samples of sensing + computation (`DelayedZoh`): the
      same zero cancels p, and the gain is the cancel design's ``Kc`` unless that
      overshoots on the delayed loop, in which case it is the largest ``Kc`` whose unit
      step does not overshoot (bisection; exact between samples). At ``delay = 0`` it
      is ``cancel``, to the bit.
    - ``backward_euler`` (default for 'mo', 'ga'): the continuous kp, ki as a microcontroller
      runs them (integral += ki·Ts·e, then u = kp·e + integral).
    - ``tustin``: ``kp − ki·Ts/2``; ``forward_euler``: ``kp − ki·Ts`` (integral after use).

    delay  # [samples of Ts] only the ``delay`` method uses it.
    """
    kp, ki = _check_design(design)
    k, T, Ts = _positive("k", k), _positive("T", T), _positive("Ts", Ts)
    delay = _delay(delay)
    if method is None:
        if design.name != "robust":
            method = "backward_euler"
        else:
            method = "delay" if delay > 0.0 else "cancel"
    if method in ("cancel", "delay"):
        poles = closed_loop_poles(design, k, T)
        s1 = float(np.max(poles.real))
        if np.any(np.abs(poles.imag) > 1e-9 * np.abs(poles.real)) or s1 >= 0.0:
            raise DesignError(f"{method!r} needs a design with real stable poles, got {poles}")
        if method == "delay":
            dkp, dki, _ = _delay_design(k, T, Ts, delay, s1)
            return DiscretePiGains(design.name, dkp, dki, Ts, method)
        p = math.exp(-Ts / T)
        z1 = math.exp(s1 * Ts)
        kc = (1.0 - z1) / (k * (1.0 - p))  # [V/A]
        return DiscretePiGains(design.name, kc * p, kc * (1.0 - p) / Ts, Ts, method)
    if method == "backward_euler":
        return DiscretePiGains(design.name, kp, ki, Ts, method)
    if method == "tustin":
        return DiscretePiGains(design.name, kp - 0.5 * ki * Ts, ki, Ts, method)
    if method == "forward_euler":
        return DiscretePiGains(design.name, kp - ki * Ts, ki, Ts, method)
    raise DesignError(f"unknown discretisation method {method!r}; expected {DISCRETE_METHODS}")
