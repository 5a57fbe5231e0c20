"""Speed of the LQR outer loop: design, planning on goal arrival, and the 2.5 ms calls.

    ./run python bench/bench_lqr.py

Prints figures only (no assertions): planning must stay well under 50 ms (it runs
inside the LQR node when a goal arrives); sample + lqr_state + step well under 2.5 ms.
"""

from __future__ import annotations

import math
import time

from twipr_control.lqr import LqrController, design_lqr
from twipr_control.reference import ReferenceGenerator, lqr_state
from twipr_sim.params import RobotParams
from twipr_sim.plant import linearize


def _best(fn, n: int, reps: int = 5) -> float:
    """Best-of-reps mean time per call [s]."""
    best = math.inf
    for _ in range(reps):
        t0 = time.perf_counter()
        for _ in range(n):
            fn()
        best = min(best, (time.perf_counter() - t0) / n)
    return best


def main() -> None:
    A, B = linearize(RobotParams())
    print(f"design_lqr               {_best(lambda: design_lqr(A, B), 50) * 1e3:8.3f} ms")
    gen = ReferenceGenerator(A, B)
    goals = {"1 m straight": (1.0, 0.0, 0.0), "(0.5, 0.5, 90°)": (0.5, 0.5, math.pi / 2)}
    for name, goal in goals.items():
        def plan(goal=goal):
            gen.reset(0.0, (0.0, 0.0, 0.0))
            gen.plan(0.0, None, goal)
        print(f"plan {name:18s}  {_best(plan, 20) * 1e3:8.3f} ms  "
              f"(arrival {gen.arrival_time:.3f} s)")
    gen.reset(0.0, (0.0, 0.0, 0.0))
    gen.plan(0.0, None, (1.0, 0.0, 0.0))

    def replan():
        gen.reset(0.0, (0.0, 0.0, 0.0))
        gen.plan(0.0, None, (1.0, 0.0, 0.0))
        gen.plan(1.2, None, (0.3, 0.6, 0.0))
    print(f"plan + replan mid-motion {_best(replan, 20) * 1e3:8.3f} ms")
    gen.reset(0.0, (0.0, 0.0, 0.0))
    gen.plan(0.0, None, (1.0, 0.0, 0.0))
    lqr = LqrController(design_lqr(A, B).K, 1.5)
    ts = [k * 2.5e-3 for k in range(1600)]
    it = iter(ts * 1000)
    print(f"sample(t)                {_best(lambda: gen.sample(next(it)), 1600) * 1e6:8.2f} µs")
    smp = gen.sample(1.0)
    t_state = _best(lambda: lqr_state(0.1, 0.0, 0.0, 0.2, 0.01, 0.0, 0.0, smp), 20000)
    print(f"lqr_state                {t_state * 1e6:8.2f} µs")
    q = (0.1, 0.01, 0.0, 0.2, 0.0, 0.0)
    print(f"LqrController.step       "
          f"{_best(lambda: lqr.step(q, smp.q_ref, smp.u_ff), 20000) * 1e6:8.2f} µs")


if __name__ == "__main__":
    main()
