"""The current loop of a recorded run: setpoint steps, overshoot and T2%, saturation."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from twipr_bringup.review.data import WHEELS, RunData, Signal
from twipr_control.lqr import LqrParams
from twipr_control.pi_design import step_metrics
from twipr_sim.params import RobotParams

DEFAULT_SUPPLY_VOLTAGE = RobotParams().supply_voltage  # [V]


DEFAULT_CURRENT_LIMIT = LqrParams().current_limit  # [A]


DEFAULT_STEP_MIN = 0.05  # [A] smallest setpoint change analysed as a step


def effective_setpoint(meas: Signal, ref: Signal) -> tuple[np.ndarray, np.ndarray]:
    """Setpoint in force at each measured sample, and the mask of samples that have one.

    Latency model (docs/architecture.md): the PI at step k uses the newest setpoint stamped
    <= t_{k-1}, i.e. strictly before t_k.
    """
    idx = np.searchsorted(ref.t_ns, meas.t_ns, side="left") - 1
    valid = idx >= 0
    sp = np.where(valid, ref.y[np.clip(idx, 0, None)], np.nan)
    return sp, valid


@dataclass


class StepResponse:
    """Response of a current loop to one setpoint step (Table 2 style)."""

    wheel: str
    t_step_s: float  # first sample at which the PI used the new setpoint [s, run time]
    start_a: float  # measured current at that sample [A]
    target_a: float  # new setpoint [A]
    overshoot_pct: float  # [%] max excursion beyond the target, relative to the step
    settling_time_s: float | None  # T2% [s] (None: not inside the band before the next change)
    window_s: float  # [s] how long the setpoint stayed constant

    @property
    def size_a(self) -> float:
        return self.target_a - self.start_a


def step_response(t_s: np.ndarray, y: np.ndarray, target: float, band: float = 0.02
                  ) -> tuple[float, float | None]:
    """(overshoot [%], T_band [s]) of samples y(t_s) of a step response to `target`.

    t_s[0] is the step instant and y[0] the starting value. The response is normalised to
    a unit step and measured with `twipr_control.pi_design.step_metrics`, the definition
    Table 2 uses (band and overshoot relative to the step size); T_band is None if the
    last sample is still outside the band.
    """
    y0 = float(y[0])
    size = target - y0
    if size == 0.0:
        return 0.0, 0.0
    if len(y) < 2:
        return 0.0, None
    m = step_metrics(np.asarray(t_s, dtype=float), (np.asarray(y, dtype=float) - y0) / size,
                     final=1.0, band=band)
    return m.overshoot_pct, (None if math.isnan(m.t_settle) else m.t_settle)


def current_steps(meas: Signal, ref: Signal, step_min: float = DEFAULT_STEP_MIN,
                  band: float = 0.02, wheel: str = "", t0_ns: int = 0) -> list[StepResponse]:
    """Every setpoint change of at least `step_min` [A] and the measured response to it.

    The response window runs from the first current sample that uses the new setpoint to
    the next setpoint change (or the end of the data).
    """
    if len(ref) < 2 or len(meas) < 2:
        return []
    dy = np.diff(ref.y)
    changes = np.flatnonzero(np.abs(dy) > 1e-12) + 1  # ref indices where a new value starts
    out = []
    for n, j in enumerate(changes):
        if abs(dy[j - 1]) < step_min:
            continue
        start = int(np.searchsorted(meas.t_ns, ref.t_ns[j], side="right"))
        if n + 1 < len(changes):
            stop = int(np.searchsorted(meas.t_ns, ref.t_ns[changes[n + 1]], side="right"))
        else:
            stop = len(meas)
        if stop - start < 2:
            continue
        target = float(ref.y[j])
        seg_t = meas.t_ns[start:stop]
        seg_y = meas.y[start:stop]
        if abs(target - seg_y[0]) < 0.5 * step_min:
            continue
        ts = (seg_t - seg_t[0]) * 1e-9
        ov, settle = step_response(ts, seg_y, target, band)
        out.append(StepResponse(wheel, float((seg_t[0] - t0_ns) * 1e-9), float(seg_y[0]),
                                target, ov, settle, float(ts[-1])))
    return out


def step_saturated(volts: Signal | None, step: StepResponse, t0_ns: int,
                   supply_voltage: float) -> bool:
    """The PI's voltage reached ± the supply [V] during the step's response window: the
    loop was not linear then, and its overshoot is not the design's."""
    if volts is None or not len(volts):
        return False
    t = (volts.t_ns - t0_ns) * 1e-9
    sel = (t >= step.t_step_s - 1e-9) & (t <= step.t_step_s + step.window_s + 1e-9)
    return bool(np.any(np.abs(volts.y[sel]) >= supply_voltage * (1.0 - 1e-6)))


def current_loop_metrics(run: RunData, supply_voltage: float = DEFAULT_SUPPLY_VOLTAGE,
                         current_limit: float = DEFAULT_CURRENT_LIMIT,
                         step_min: float = DEFAULT_STEP_MIN, band: float = 0.02
                         ) -> dict[str, Any]:
    """Per wheel: tracking error (setpoint - measured), step responses, saturation.

    Keys per wheel: tracking_rms_a, tracking_max_a, steps (count >= step_min),
    largest_step (dict or None), max_overshoot_pct, median_t2_ms, voltage_saturation,
    setpoint_saturation (fractions of samples at ±supply / ±current limit).
    """
    from twipr_bringup.metrics import saturation_fraction, tracking_rms

    out: dict[str, Any] = {"supply_voltage_v": supply_voltage,
                           "current_limit_a": current_limit, "step_min_a": step_min,
                           "band": band}
    for side in WHEELS:
        w: dict[str, Any] = {}
        meas, ref = run.currents.get(side), run.setpoints.get(side)
        if meas is not None and ref is not None and len(meas) and len(ref):
            sp, valid = effective_setpoint(meas, ref)
            # a disarmed LQR sends NaN ("no command"): no setpoint to track then
            valid &= np.isfinite(sp) & np.isfinite(meas.y)
            err = sp[valid] - meas.y[valid]
            w["tracking_rms_a"] = tracking_rms(sp[valid], meas.y[valid]) if err.size else None
            w["tracking_max_a"] = float(np.max(np.abs(err))) if err.size else None
            steps = current_steps(meas, ref, step_min, band, side, run.t0_ns)
            w["steps"] = len(steps)
            if steps:
                big = max(steps, key=lambda s: abs(s.size_a))
                w["largest_step"] = {
                    "t_s": big.t_step_s, "from_a": big.start_a, "to_a": big.target_a,
                    "overshoot_pct": big.overshoot_pct,
                    "t2_ms": None if big.settling_time_s is None else big.settling_time_s * 1e3,
                    "saturated": step_saturated(run.voltages.get(side), big, run.t0_ns,
                                                supply_voltage),
                }
                w["max_overshoot_pct"] = max(s.overshoot_pct for s in steps)
                settled = [s.settling_time_s for s in steps if s.settling_time_s is not None]
                w["median_t2_ms"] = float(np.median(settled)) * 1e3 if settled else None
                w["unsettled_steps"] = len(steps) - len(settled)
            else:
                w["largest_step"] = None
        if ref is not None and len(ref):
            w["setpoint_saturation"] = saturation_fraction(ref.y, current_limit)
        if side in run.voltages and len(run.voltages[side]):
            w["voltage_saturation"] = saturation_fraction(run.voltages[side].y, supply_voltage)
        out[side] = w
    return out
