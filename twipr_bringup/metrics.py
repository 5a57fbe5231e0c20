"""Run metrics of a TWIPR move, from plain arrays (ROS-free, pure numpy).

`run_metrics` is what `twipr-simulate --json` prints and what `twipr-review` computes
from a bag's ground-truth topic, so both judge a run the same way. Angles go in as
radians and come out in degrees (the keys say so); positions in metres.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from twipr_msgs_py.errors import TwiprError
from twipr_msgs_py.geometry import wrap_angles
from twipr_sim.safety import SafetyParams

__all__ = [
    "FALL_PITCH_DEG",
    "LEAN_NAME",
    "METRIC_KEYS",
    "PAPER_BAR",
    "PLAN_KEYS",
    "POSITION_TOL_M",
    "WILSON_Z",
    "YAW_TOL_DEG",
    "MetricsError",
    "PaperBar",
    "check_bar",
    "lean_abs_max_deg",
    "lean_range_deg",
    "run_metrics",
    "saturation_fraction",
    "tracking_rms",
    "wilson",
]

POSITION_TOL_M = 0.02  # "reached": within 2 cm of the goal position [m] ...
YAW_TOL_DEG = 2.0  # ... and within 2° of the goal yaw [deg]
# |pitch from gravity| beyond this counts as fallen [deg]: the crash angle at which the
# controllers disarm (twipr_sim.safety, the one owner)
FALL_PITCH_DEG = math.degrees(SafetyParams().crash_angle)

METRIC_KEYS = (
    "reach_time_s",
    "final_position_error_m",
    "final_yaw_error_deg",
    "pitch_min_deg",
    "pitch_max_deg",
    "yaw_min_deg",
    "yaw_max_deg",
    "fallen",
    # --- pitch from gravity (docs/robustness.md) -----------------------------------------
    "pitch_gravity_min_deg",
    "pitch_gravity_max_deg",
)

PLAN_KEYS = ("rest_time_s",)
"""Keys a run with its plan adds (`RunLog.metrics`, twipr-simulate): rest_time_s = when the
planned reference comes to rest at the goal, from the goal [s] (compare it with
twipr_control.reference.FLOOR_1M_REST_S, and reach_time_s with FLOOR_1M_BAND_S)."""


class MetricsError(TwiprError, ValueError):
    """Arrays of a run that cannot be evaluated (empty, ragged, bad goal)."""


@dataclass(frozen=True)
class PaperBar:
    """The paper's Sec. 5 result as a pass/fail bar (the demo, the review and the tests
    all judge a 1 m move by it)."""

    reach_time_s: float = 3.6  # reached (within 2 cm) by [s]; paper: ~3.5 s
    position_tol_m: float = POSITION_TOL_M  # [m]
    pitch_abs_deg: float = 3.0  # |pitch| ≤ [deg]
    yaw_abs_deg: float = 0.3  # |yaw| ≤ [deg]



PAPER_BAR = PaperBar()

LEAN_NAME = "pitch from gravity"
"""What "pitch" means wherever a run is judged or summarised (the bar, scenarios, sweeps):
the body's lean from upright, θ − atan(tan α cos ψ) on a floor sloping by α
(`pitch_gravity_*` keys); the same as the plant's θ (from the floor normal) on a flat
floor. Every line that prints a judged pitch names it so."""


def lean_range_deg(m: Mapping[str, Any]) -> tuple[float, float]:
    """(min, max) of the pitch from gravity of a run [deg] (`LEAN_NAME`), else from the
    floor where the metrics lack it (the same on a flat floor)."""
    return (m.get("pitch_gravity_min_deg", m["pitch_min_deg"]),
            m.get("pitch_gravity_max_deg", m["pitch_max_deg"]))


def lean_abs_max_deg(m: Mapping[str, Any]) -> float:
    """Largest |pitch| of a run [deg], measured from gravity where the metrics know it
    (`pitch_gravity_*`), else from the floor (the same on a flat floor)."""
    return max(abs(v) for v in lean_range_deg(m))


def check_bar(m: Mapping[str, Any], bar: PaperBar = PAPER_BAR) -> list[str]:
    """Reasons why the `run_metrics` result `m` misses the bar (empty list = met)."""
    fails = []
    if m["fallen"]:
        fails.append("the robot fell")
    reach = m["reach_time_s"]
    if reach is None or not reach <= bar.reach_time_s:
        fails.append(f"reach time {reach} s > {bar.reach_time_s} s")
    if not m["final_position_error_m"] <= bar.position_tol_m:
        fails.append(f"final error {100 * m['final_position_error_m']:.2f} cm "
                     f"> {100 * bar.position_tol_m:.1f} cm")
    pitch = lean_abs_max_deg(m)
    if not pitch <= bar.pitch_abs_deg:
        fails.append(f"|{LEAN_NAME}| reached {pitch:.2f} deg > {bar.pitch_abs_deg} deg")
    yaw = max(abs(m["yaw_min_deg"]), abs(m["yaw_max_deg"]))
    if not yaw <= bar.yaw_abs_deg:
        fails.append(f"|yaw| reached {yaw:.3f} deg > {bar.yaw_abs_deg} deg")
    return fails


def run_metrics(
    t: ArrayLike,
    X: ArrayLike,
    Y: ArrayLike,
    yaw: ArrayLike,
    pitch: ArrayLike,
    goal: Sequence[float],
    t_goal: float = 0.0,
    *,
    position_tol: float = POSITION_TOL_M,
    yaw_tol_deg: float = YAW_TOL_DEG,
    fall_deg: float = FALL_PITCH_DEG,
    floor_slope: float = 0.0,
) -> dict[str, Any]:
    """Metrics of one run; keys `METRIC_KEYS`, values float / None / bool (JSON-ready).

    t [s], X, Y [m], yaw, pitch [rad]: samples of the (true) trajectory, pitch measured
    from the floor normal as the plant's θ (ground truth); goal = (X [m], Y [m], yaw
    [rad]) given at t_goal [s]; floor_slope [rad]: the floor's angle rising along odom +X
    (`robot.floor_slope`; 0 = flat, where the floor normal is gravity's up).

    - reach_time_s: time from t_goal to the first sample after which the robot stays
      within `position_tol` (2 cm) and `yaw_tol_deg` (2°) of the goal up to the end of
      the run; None if the last sample is outside (or the robot fell).
    - final_position_error_m: distance [m] of the last sample from the goal.
    - final_yaw_error_deg: |yaw − goal yaw| of the last sample, wrapped [deg].
    - pitch_min/max_deg, yaw_min/max_deg: extremes over all samples [deg]; yaw is
      unwrapped (a 360° turn reads 360).
    - fallen: |pitch from gravity| > `fall_deg` (the crash angle, 30° by default) at any
      sample, or a non-finite pitch; pitch from gravity is θ − atan(tan α cos ψ)
      (`twipr_sim.safety.pitch_from_gravity`, α = floor_slope). pitch_min/max_deg stay
      the plant's θ (from the floor normal).

    Pitch from the floor or from gravity: `pitch` is the plant's θ, measured from the
    floor normal (what /ground_truth/odom carries), and pitch_min/max_deg report it;
    pitch_gravity_min/max_deg are the lean from upright, θ − atan(tan α cos ψ)
    (`twipr_sim.safety.pitch_from_gravity`, `floor_slope` α [rad]), the same on a flat
    floor.
    """
    arrays = [np.asarray(a, dtype=float).ravel() for a in (t, X, Y, yaw, pitch)]
    n = arrays[0].size
    if n == 0:
        raise MetricsError("run_metrics needs at least one sample")
    if any(a.size != n for a in arrays):
        raise MetricsError(f"t, X, Y, yaw, pitch must have equal lengths, got "
                           f"{[a.size for a in arrays]}")
    tt, XX, YY, yy, pp = arrays
    try:
        gx, gy, gyaw = (float(v) for v in goal)
    except (TypeError, ValueError) as exc:
        raise MetricsError(f"goal must be (X, Y, yaw), got {goal!r}") from exc
    if not all(math.isfinite(v) for v in (gx, gy, gyaw, float(t_goal))):
        raise MetricsError(f"goal and t_goal must be finite, got {goal!r}, {t_goal!r}")

    lean = pp - np.arctan(math.tan(float(floor_slope)) * np.cos(yy))  # pitch_from_gravity
    with np.errstate(invalid="ignore"):
        fallen = bool(np.any(~np.isfinite(lean))
                      or np.any(np.abs(lean) > math.radians(fall_deg)))
    pos_err = np.hypot(XX - gx, YY - gy)  # [m]
    yaw_err = np.abs(wrap_angles(yy - gyaw))  # [rad]
    inside = (pos_err <= position_tol) & (yaw_err <= math.radians(yaw_tol_deg))
    inside &= tt >= t_goal
    reach: float | None = None
    if not fallen and inside[-1]:
        outside = np.flatnonzero(~inside)
        first = 0 if outside.size == 0 else int(outside[-1]) + 1
        reach = max(0.0, float(tt[first] - t_goal))

    yaw_unwrapped = np.unwrap(yy) if np.all(np.isfinite(yy)) else yy
    finite = bool(np.any(np.isfinite(lean)))
    with np.errstate(invalid="ignore"):
        return {
            "reach_time_s": reach,
            "final_position_error_m": float(pos_err[-1]),
            "final_yaw_error_deg": float(np.degrees(yaw_err[-1])),
            "pitch_min_deg": float(np.degrees(np.nanmin(pp))) if np.any(np.isfinite(pp))
            else math.nan,
            "pitch_max_deg": float(np.degrees(np.nanmax(pp))) if np.any(np.isfinite(pp))
            else math.nan,
            "yaw_min_deg": float(np.degrees(np.nanmin(yaw_unwrapped))),
            "yaw_max_deg": float(np.degrees(np.nanmax(yaw_unwrapped))),
            "fallen": fallen,
            "pitch_gravity_min_deg": float(np.degrees(np.nanmin(lean))) if finite
            else math.nan,
            "pitch_gravity_max_deg": float(np.degrees(np.nanmax(lean))) if finite
            else math.nan,
        }


def tracking_rms(reference: ArrayLike, measured: ArrayLike) -> float:
    """RMS of reference − measured (e.g. current setpoint vs. current [A])."""
    r = np.asarray(reference, dtype=float)
    m = np.asarray(measured, dtype=float)
    if r.shape != m.shape or r.size == 0:
        raise MetricsError(f"need two equal, non-empty arrays, got {r.shape} and {m.shape}")
    return float(np.sqrt(np.mean((r - m) ** 2)))


def saturation_fraction(voltage: ArrayLike, limit: float, rel_tol: float = 1e-9) -> float:
    """Fraction of samples with |voltage| at the supply limit [V] (0 … 1)."""
    v = np.asarray(voltage, dtype=float)
    if v.size == 0:
        raise MetricsError("saturation_fraction needs at least one sample")
    if not (math.isfinite(limit) and limit > 0.0):
        raise MetricsError(f"limit must be finite and positive, got {limit!r}")
    return float(np.mean(np.abs(v) >= limit * (1.0 - rel_tol)))


WILSON_Z = 1.959963984540054  # two-sided 95 % normal quantile


def wilson(successes: int, n: int, z: float = WILSON_Z) -> tuple[float, float]:
    """Wilson score interval (low, high) of a success rate k/n (95 % by default)."""
    if n <= 0:
        return (0.0, 1.0)
    p = successes / n
    denom = 1.0 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    return (max(0.0, centre - half), min(1.0, centre + half))
