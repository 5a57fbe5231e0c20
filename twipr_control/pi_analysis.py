"""Step analysis of the current loops: continuous and sampled unit steps, Table 2 metrics.

The continuous loop by python-control (``continuous_step_response``, ``continuous_metrics``,
Table 2 "Simulation"); the sampled loop by running a run-time `DiscretePI` on the exact ZOH
plant, with or without the sensing + computation delay (``discrete_step_response``,
``discrete_metrics``, ``gains_metrics``). The metrics themselves are
`twipr_control.pi_design.step_metrics`. docs/current_loop.md.

No rclpy here: numpy and python-control (imported lazily) only.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from twipr_control.current_pi import DEFAULT_V_MAX, DiscretePI
from twipr_control.pi_design import (
    DEFAULT_TS,
    DelayedZoh,
    PiDesign,
    StepMetrics,
    _check_design,
    _delay,
    _positive,
    discretize,
    step_metrics,
)

__all__ = [
    "DiscreteStepResponse",
    "continuous_metrics",
    "continuous_step_response",
    "discrete_metrics",
    "discrete_step_response",
    "gains_metrics",
]


def continuous_step_response(
    design: PiDesign, k: float, T: float, horizon: float = 10e-3, n: int = 20001
) -> tuple[np.ndarray, np.ndarray]:
    """Unit-step response ``(t  # [s], i  # [A])`` of the continuous loop, by python-control."""
    import control as ct  # imported lazily: ~0.5 s, and the run-time PI never needs it

    kp, ki = _check_design(design)
    k, T = _positive("k", k), _positive("T", T)
    horizon = _positive("horizon", horizon)
    plant = ct.tf([k], [T, 1.0])
    ctrl = ct.tf([kp, ki], [1.0, 0.0])
    loop = ct.feedback(ctrl * plant, 1)
    t = np.linspace(0.0, horizon, int(n))
    resp = ct.step_response(loop, t)
    return np.asarray(resp.time), np.asarray(resp.outputs).reshape(-1)


def continuous_metrics(
    design: PiDesign, k: float, T: float, band: float = 0.02, horizon: float = 10e-3
) -> StepMetrics:
    """Table 2 "Simulation": step metrics of the continuous loop (final value 1 A)."""
    t, y = continuous_step_response(design, k, T, horizon)
    return step_metrics(t, y, final=1.0, band=band)



# --------------------------------------------------------------------------- discrete sims


@dataclass(frozen=True)
class DiscreteStepResponse:
    """Step of the sampled loop: samples at ``t_k`` and the true current between them.

    t, i  # [s], [A] at the samples; u  # [V] held over each interval;
    t_fine, i_fine  # [s], [A] the continuous current on ``substeps`` points per interval.
    """

    t: np.ndarray
    i: np.ndarray
    u: np.ndarray
    t_fine: np.ndarray
    i_fine: np.ndarray


def discrete_step_response(
    controller: DiscretePI,
    k: float,
    T: float,
    duration: float = 10e-3,
    amplitude: float = 1.0,
    substeps: int = 50,
    delay: float = 0.0,
) -> DiscreteStepResponse:
    """Run ``controller`` on the exact ZOH plant ``k/(Ts+1)`` for a current step ``# [A]``.

    Between switches the voltage is constant, so ``i(t + τ) = k u + (i(t) − k u)e^(−τ/T)``.
    ``delay  # [samples]``: the voltage computed from the sample of ``t_j`` takes over at
    ``t_j + delay·Ts`` (`DelayedZoh`); 0 = at ``t_j``. ``u`` holds the computed voltages.
    The back-EMF is left out (shaft held, as in the paper's Table 2 test).
    """
    k, T = _positive("k", k), _positive("T", T)
    delay = _delay(delay)
    Ts = controller.gains.ts
    n = round(duration / Ts)
    p = math.exp(-Ts / T)
    tau = np.linspace(0.0, Ts, substeps, endpoint=False)
    i_s = np.zeros(n + 1)
    u_s = np.zeros(n)
    i = 0.0
    if delay == 0.0:
        for j in range(n):
            u = controller.step(amplitude, i)
            u_s[j] = u
            i = k * u + (i - k * u) * p
            i_s[j + 1] = i
        decay = np.exp(-tau / T)
        ku = (k * u_s)[:, None]
        i_fine = (ku + (i_s[:-1, None] - ku) * decay[None, :]).reshape(-1)
    else:
        plant = DelayedZoh(k, T, Ts, delay)
        nd, f = plant.n, plant.f
        e_a = math.exp(-f * Ts / T)
        e_b = math.exp(-(1.0 - f) * Ts / T)
        u_new = np.zeros(n)  # voltage in force after the switch of each interval
        u_old = np.zeros(n)  # ... before it
        i_sw = np.zeros(n)  # current at the switch
        for j in range(n):
            u_s[j] = controller.step(amplitude, i)
            un = u_s[j - nd] if j >= nd else 0.0
            uo = u_s[j - nd - 1] if j >= nd + 1 else 0.0
            u_new[j], u_old[j] = un, uo
            if f > 0.0:
                i = k * uo + (i - k * uo) * e_a
            i_sw[j] = i
            i = k * un + (i - k * un) * e_b
            i_s[j + 1] = i
        before = tau[None, :] < f * Ts
        kuo, kun = (k * u_old)[:, None], (k * u_new)[:, None]
        i_a = kuo + (i_s[:-1, None] - kuo) * np.exp(-tau / T)[None, :]
        i_b = kun + (i_sw[:, None] - kun) * np.exp(-(tau - f * Ts) / T)[None, :]
        i_fine = np.where(before, i_a, i_b).reshape(-1)
    t_fine = (np.arange(n)[:, None] * Ts + tau[None, :]).reshape(-1)
    return DiscreteStepResponse(np.arange(n + 1) * Ts, i_s, u_s,
                                np.append(t_fine, n * Ts), np.append(i_fine, i_s[-1]))


def discrete_metrics(
    design: PiDesign,
    k: float,
    T: float,
    Ts: float = DEFAULT_TS,
    v_max: float = DEFAULT_V_MAX,
    method: str | None = None,
    band: float = 0.02,
    delay: float = 0.0,
    design_delay: float | None = None,
) -> dict[str, StepMetrics]:
    """{'sampled': metrics at the samples, 'continuous': of the true current}, 1 A step.

    delay  # [samples] of the loop the step runs on; design_delay: the delay the
    'delay' method designs for (None = ``delay``).
    """
    dd = delay if design_delay is None else design_delay
    ctrl = DiscretePI(discretize(design, k, T, Ts, method, dd), -v_max, v_max)
    return gains_metrics(ctrl, k, T, band=band, delay=delay)


def gains_metrics(controller: DiscretePI, k: float, T: float, band: float = 0.02,
                  delay: float = 0.0, duration: float = 30e-3) -> dict[str, StepMetrics]:
    """{'sampled', 'continuous'} step metrics of `controller` (reset first) on the loop
    with ``delay  # [samples]``; ``duration  # [s]`` long enough to settle."""
    controller.reset()
    r = discrete_step_response(controller, k, T, duration=duration if delay else 10e-3,
                               delay=delay)
    controller.reset()
    return {
        "sampled": step_metrics(r.t, r.i, final=1.0, band=band),
        "continuous": step_metrics(r.t_fine, r.i_fine, final=1.0, band=band),
    }
