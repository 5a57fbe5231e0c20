"""Run-time current loops of the two DC motors (paper Sec. 3): the discrete PI and its watchdog.

``DiscretePI`` runs the gains `twipr_control.pi_design.discretize` produced, once per
``Ts = 0.25 ms``, with the voltage limit and anti-windup; ``InputWatchdog`` decides what a
loop outputs on stale or disarmed inputs; ``CurrentPiConfig`` is the ``current_pi`` section
of the params file, and ``make_current_pi``, ``current_pi_for_robot`` and
``current_pi_for_model`` build the PI that runs from a design name and a plant. The
designs are `twipr_control.pi_design`, the step analysis `twipr_control.pi_analysis`.
docs/current_loop.md.

No rclpy here: plain floats on the 4 kHz hot path.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, ClassVar

from twipr_control.pi_design import (
    DEFAULT_TS,
    DESIGN_NAMES,
    ROBUST_METHODS,
    DesignError,
    DiscretePiGains,
    _delay,
    _positive,
    design_by_name,
    discretize,
)
from twipr_msgs_py.errors import ParameterError
from twipr_msgs_py.params.schema import Section, param
from twipr_sim.kernel import _pi as _pi_step

if TYPE_CHECKING:
    from twipr_sim.model import ModelParams
    from twipr_sim.params import RobotParams

__all__ = [
    "DEFAULT_V_MAX",
    "CurrentPiConfig",
    "CurrentPiParamsError",
    "DiscretePI",
    "InputWatchdog",
    "current_pi_for_model",
    "current_pi_for_robot",
    "make_current_pi",
]

DEFAULT_V_MAX = 11.1  # [V] three 3.7 V cells


class DiscretePI:
    """Run-time current PI: ``.step(i_ref, i_meas) -> voltage`` once per ``Ts`` (4 kHz).

    ``u_k = kp·e_k + I_k`` with ``I_k = I_{k−1} + ki·Ts·e_k``, output limited to
    ``[u_min, u_max]  # [V]``. Anti-windup by back-calculation to the limit (tracking with
    infinite gain): when the output saturates, the integral is set to ``u_sat − kp·e_k``,
    i.e. to the value a linear PI would hold had it produced the voltage actually applied,
    so there is nothing wound up to unwind when the error changes sign. The integral
    itself is also kept inside ``[u_min, u_max]``. Plain floats, no allocation per step.
    The arithmetic is twipr_sim.kernel's `_pi`, the text the compiled current loop runs.
    """

    __slots__ = ("_integ", "_kits", "_kp", "gains", "u_max", "u_min")

    def __init__(self, gains: DiscretePiGains, u_min: float = -DEFAULT_V_MAX,
                 u_max: float = DEFAULT_V_MAX) -> None:
        u_min, u_max = float(u_min), float(u_max)
        if not u_min < u_max:
            raise DesignError(f"u_min must be < u_max, got {u_min}, {u_max}")
        self.gains = gains
        self.u_min = u_min  # [V]
        self.u_max = u_max  # [V]
        self._kp = float(gains.kp)  # [V/A]
        self._kits = float(gains.ki) * float(gains.ts)  # [V/A]
        self._integ = 0.0  # [V]

    @property
    def integral(self) -> float:
        """Integral state ``I_k``  # [V]."""
        return self._integ

    def reset(self, integral: float = 0.0) -> None:
        """Clear (or preset) the integral state  # [V]."""
        self._integ = float(integral)

    def kernel_gains(self) -> tuple[float, float, float, float]:
        """(kp [V/A], ki·Ts [V/A], u_min [V], u_max [V]): the floats `step` computes with.

        For the compiled `step` (twipr_sim.kernel.current_loop, the ROS-free runner's
        fused 4 kHz loop), which must use exactly these values.
        """
        return self._kp, self._kits, self.u_min, self.u_max

    def step(self, i_ref: float, i_meas: float) -> float:
        """Voltage ``# [V]`` computed from setpoint and sample ``# [A]`` of ``t_k`` (it acts
        from ``t_k + delay``, see `DelayedZoh`)."""
        u, self._integ = _pi_step(self._kp, self._kits, self.u_min, self.u_max, self._integ,
                                  i_ref, i_meas)
        return u


def make_current_pi(
    design_name: str,
    k: float,
    T: float,
    Ts: float = DEFAULT_TS,
    v_max: float = DEFAULT_V_MAX,
    *,
    settling_time: float = 1e-3,
    band: float = 0.02,
    delay: float = 0.0,
    robust_method: str = "delay",
) -> DiscretePI:
    """Run-time PI for 'robust' | 'mo' | 'ga' with limits ``±v_max  # [V]`` (runner, node).

    delay  # [samples] the loop's sensing + computation delay, which the robust PI is
    designed for (``robust_method`` 'delay', the default; 'cancel' ignores the delay,
    'backward_euler' runs the paper's continuous gains). MO and GA run their published
    gains whatever the delay.
    """
    design = design_by_name(design_name, k, T, settling_time, band)
    v_max = _positive("v_max", v_max)
    if robust_method not in ROBUST_METHODS:
        raise DesignError(f"robust_method must be one of {ROBUST_METHODS}, got {robust_method!r}")
    method = None
    if design_name == "robust":
        method = "cancel" if robust_method == "delay" and _delay(delay) == 0.0 else robust_method
    return DiscretePI(discretize(design, k, T, Ts, method, delay), -v_max, v_max)


class CurrentPiParamsError(DesignError, ParameterError):
    """The `current_pi` section of the params file is invalid."""


@dataclass(frozen=True)
class CurrentPiConfig(Section):
    """The ``current_pi`` section of the params file."""

    SECTION: ClassVar[str] = "current_pi"
    ERROR: ClassVar[type[ParameterError]] = CurrentPiParamsError

    design: str = param("robust", "", "current PI design of both loops", choices=DESIGN_NAMES)
    settling_time: float = param(1e-3, "s", "robust PI target 2 % settling time", 1e-5, 1.0)
    band: float = param(0.02, "", "settling band of the robust PI (0.02 = 2 %)", 1e-4, 0.5)
    robust_method: str = param(
        "delay", "", "how the robust PI is discretised: delay (designed for the driver's "
        "delay of each wheel, robot.current_loop_delay_samples or derived), cancel "
        "(zero-delay pole cancellation), "
        "backward_euler (the paper's continuous gains)", choices=ROBUST_METHODS)


def current_pi_for_robot(robot: RobotParams, config: CurrentPiConfig | Mapping[str, Any] | None,
                         Ts: float = DEFAULT_TS, design: str | None = None) -> DiscretePI:
    """One motor's run-time PI designed from a RobotParams-like `robot` and its own delay.

    The node and the runner use `current_pi_for_model` (the design from the `model`
    section); this one designs for a given robot, e.g. in studies and tests.
    robot: the `robot` section (k [A/V], T [s], supply_voltage [V] = the voltage limit,
    current_loop_delay_samples = the delay the robust PI is designed for);
    config: the `current_pi` section (CurrentPiConfig or its nested mapping, None =
    defaults); design: 'robust' | 'mo' | 'ga' (None = config.design).
    """
    if not isinstance(config, CurrentPiConfig):
        config = CurrentPiConfig.from_mapping(config)
    return make_current_pi(config.design if design is None else design, robot.k, robot.T, Ts,
                           robot.supply_voltage, settling_time=config.settling_time,
                           band=config.band, delay=robot.current_loop_delay_samples,
                           robust_method=config.robust_method)


def current_pi_for_model(model: ModelParams, config: CurrentPiConfig | Mapping[str, Any] | None,
                         Ts: float = DEFAULT_TS, design: str | None = None, *,
                         driver_delay: float = 0.0) -> DiscretePI:
    """One motor's run-time PI designed from the controller's model (the `model` section).

    Parameters
    ----------
    model : twipr_sim.model.ModelParams
        What the design assumes: k = 1/R [A/V], T = L/R [s], supply_voltage [V] (the
        voltage limit), current_loop_delay_samples (−1 = the driver's delay).
    config : the `current_pi` section (CurrentPiConfig or its mapping, None = defaults).
    Ts : float
        Current-loop period [s].
    design : 'robust' | 'mo' | 'ga' (None = config.design).
    driver_delay : float
        The motor driver's configured sensing + computation delay of this wheel
        [samples] (`twipr_sim.params.DriverDelay.delays`: robot.current_loop_delay_samples,
        or derived from the driver's timing), used when the model's delay is −1.

    Returns
    -------
    DiscretePI
        What the current PI node and the ROS-free runner run, one per wheel.
    """
    if not isinstance(config, CurrentPiConfig):
        config = CurrentPiConfig.from_mapping(config)
    return make_current_pi(config.design if design is None else design, model.k, model.T, Ts,
                           model.supply_voltage, settling_time=config.settling_time,
                           band=config.band, delay=model.design_delay(driver_delay),
                           robust_method=config.robust_method)


# --- stale inputs and disarm (docs/safety.md) -------------------------------------------


class InputWatchdog:
    """What a current loop outputs when its inputs are stale or the LQR disarmed.

    Per step k (stamp t_k of the current sample) the node decides:

    - disarmed (the setpoint in force is NaN, the ros2_control "no command"): 0 V, and
      the PI's integral is cleared;
    - stale (the setpoint in force is older than `timeout` [s] at t_k): the last output
      ramped towards 0 V by `rate`·Ts per step (`rate` [V/s], `ramp`), the integral
      cleared;
    - otherwise: the PI's own voltage.

    Fresh input re-arms at once (the PI starts from a cleared integral). Pure floats on
    the 4 kHz path; no clock but the stamps, so lockstep stays deterministic.

    Parameters
    ----------
    timeout : setpoint age [s] (sim time) beyond which it is stale (> 0).
    rate : ramp rate of the voltage to 0 [V/s] (> 0).
    ts : current-loop period Ts [s].
    """

    __slots__ = ("_step", "state", "timeout_ns")

    ARMED, STALE, DISARMED = "armed", "stale", "disarmed"

    def __init__(self, timeout: float, rate: float, ts: float) -> None:
        for name, v in (("timeout", timeout), ("rate", rate), ("ts", ts)):
            if not (math.isfinite(float(v)) and float(v) > 0.0):
                raise DesignError(f"watchdog {name} must be finite and positive, got {v!r}")
        self.timeout_ns = round(float(timeout) * 1e9)  # [ns]
        self._step = float(rate) * float(ts)  # [V per step]
        self.state = self.ARMED  # of the last step: ARMED, STALE or DISARMED

    def stale(self, stamp_ns: int, setpoint_ns: int) -> bool:
        """The setpoint stamped `setpoint_ns` is too old for the sample of `stamp_ns`
        (a setpoint stamp < 0, none yet, counts from t = 0) [ns]."""
        return stamp_ns - max(setpoint_ns, 0) > self.timeout_ns

    def ramp(self, v: float) -> float:
        """`v` [V] moved one step (rate·Ts) towards 0 V, never past it [V]."""
        step = self._step
        return v - step if v > step else v + step if v < -step else 0.0
