"""Speed figures of the ROS-free simulation, as real-time factors (no rclpy).

Design notes: docs/internals.md (twipr_bringup.offline.speed).
"""

from __future__ import annotations

import itertools
import time
from typing import Any

import numpy as np

from twipr_bringup.offline.batch import run_batch, specs_for_seeds
from twipr_bringup.offline.runner import ClosedLoop
from twipr_sim.params import TwiprParams
from twipr_sim.plant import TwiprPlant
from twipr_sim.sensors import SensorSuite

__all__ = [
    "SolveIvpPlant",
    "batch_rtf",
    "runner_rtf",
    "solve_ivp_baseline_rtf",
    "solve_ivp_loop",
]

GOAL = (1.0, 0.0, 0.0)  # the paper's Sec. 5 move


def runner_rtf(duration: float = 5.0, seed: int = 0, *, pi: str = "robust",
               repeat: int = 3) -> float:
    """RTF of one ROS-free run (`ClosedLoop.run`, fused compiled loop), best of `repeat`."""
    loop = ClosedLoop(pi=pi, seed=seed)
    loop.run(goal=GOAL, duration=0.01)  # warm-up: compiled kernel loaded
    best = float("inf")
    for _ in range(max(1, int(repeat))):
        t0 = time.perf_counter()
        loop.run(goal=GOAL, duration=duration)
        best = min(best, time.perf_counter() - t0)
    return duration / best


def batch_rtf(n_runs: int = 200, duration: float = 5.0, *, processes: int | None = None
              ) -> float:
    """Aggregate RTF of `run_batch` over seeds 0 … n_runs−1 (metrics only sent back).

    processes None = one worker per available core (`available_cores()`).
    """
    specs = specs_for_seeds(range(n_runs), goal=GOAL, duration=duration)
    ClosedLoop(seed=0).run(goal=GOAL, duration=0.01)  # warm-up, as for runner_rtf
    t0 = time.perf_counter()
    run_batch(specs, processes=processes, metrics_only=True)
    wall = time.perf_counter() - t0
    return n_runs * duration / wall


class SolveIvpPlant(TwiprPlant):
    """A TwiprPlant whose `step` integrates the ODE with scipy's solve_ivp over each ZOH
    segment (the baseline; rtol/atol/method as given, scipy's defaults otherwise): the
    previous voltages until the current loop's delay fraction f·dt, then the new ones
    (each wheel at its own fraction when the delay is derived per wheel), as
    `TwiprPlant.step` does. Not with the gear's backlash or the wheels' slip (their
    contact and sticking events are the kernel's, per substep): refused."""

    def __init__(self, params: TwiprParams, *, method: str = "RK45", rtol: float = 1e-3,
                 atol: float = 1e-6) -> None:
        if params.robot.gear_backlash > 0.0:
            raise ValueError("the solve_ivp baseline has no gear backlash: set "
                             "robot.gear_backlash=0")
        if params.robot.floor_friction > 0.0:
            raise ValueError("the solve_ivp baseline has no wheel slip: set "
                             "robot.floor_friction=0")
        super().__init__(params, compiled=False)
        self._ivp = {"method": method, "rtol": rtol, "atol": atol}

    def step(self, v_L: float, v_R: float) -> tuple[float, ...]:
        from scipy.integrate import solve_ivp

        vmax = self._vmax
        vL = min(max(float(v_L), -vmax), vmax)
        vR = min(max(float(v_R), -vmax), vmax)
        t_l, t_r = (f * self.dt for f in self.switch_fractions)  # each wheel's switch [s]
        (v0L, v0R), y = self.v_applied, self.state
        cuts = sorted({0.0, t_l, t_r, self.dt})
        for t0, t1 in itertools.pairwise(cuts):
            a = v0L if t0 < t_l else vL
            b = v0R if t0 < t_r else vR
            if t1 > t0:
                y = solve_ivp(lambda _t, s, a=a, b=b: self.rhs(s, a, b), (t0, t1), y,
                              **self._ivp).y[:, -1]
        self.advance(y, 1, (vL, vR))
        return self._s


class _SolveIvpLoop(ClosedLoop):
    """ClosedLoop's per-step loop (compiled=False) around a SolveIvpPlant."""

    def __init__(self, ivp: dict[str, Any], **kw: Any) -> None:
        super().__init__(compiled=False, **kw)
        self._ivp_opts = ivp

    def _make_sim(self) -> tuple[TwiprPlant, SensorSuite]:
        p = self.params
        return SolveIvpPlant(p, **self._ivp_opts), SensorSuite(p.sensors, self.seed)


def solve_ivp_loop(seed: int = 0, pi: str = "robust", **ivp: Any) -> ClosedLoop:
    """The baseline loop: `.run(goal, duration)` gives a RunLog like ClosedLoop's."""
    return _SolveIvpLoop(ivp, pi=pi, seed=seed)


def solve_ivp_baseline_rtf(duration: float = 0.5, seed: int = 0, **ivp: Any) -> float:
    """RTF of the solve_ivp cascade on the paper's move (first `duration` s of it).

    ivp: method / rtol / atol for solve_ivp (default RK45, rtol 1e-3, atol 1e-6, scipy's
    defaults). The per-step cost does not depend on the duration, so 0.5 s is enough.
    """
    loop = solve_ivp_loop(seed=seed, **ivp)
    loop.run(goal=GOAL, duration=0.01)  # warm-up (imports)
    t0 = time.perf_counter()
    log = loop.run(goal=GOAL, duration=duration)
    wall = time.perf_counter() - t0
    if not np.all(np.isfinite(log.state)):
        raise RuntimeError("the solve_ivp baseline diverged")
    return duration / wall
