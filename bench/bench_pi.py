"""Speed of the current loop's hot path and of the design-time search (prints figures).

    ./run python bench/bench_pi.py

The PI runs twice per 0.25 ms step (two motors), so its cost must stay far below 125 µs.
"""

from __future__ import annotations

import time

from twipr_control.current_pi import make_current_pi
from twipr_control.pi_analysis import discrete_metrics
from twipr_control.pi_design import design_ga, design_robust_pi

K, T, TS = 0.13919, 1.23e-4, 0.25e-3  # [A/V], [s], [s]


def bench_step(n: int = 400_000) -> float:
    """Mean seconds per DiscretePI.step, including a saturating phase."""
    pi = make_current_pi("robust", K, T, TS, 11.1)
    step = pi.step
    i = 0.0
    t0 = time.perf_counter()
    for j in range(n):
        u = step(2.0 if j & 1024 else 0.5, i)
        i = 0.8 * i + 0.028 * u
    return (time.perf_counter() - t0) / n


def main() -> None:
    per = bench_step()
    print(f"DiscretePI.step: {per * 1e9:.0f} ns per call "
          f"({2 * per / TS * 100:.3f} % of a 0.25 ms step for two motors)")
    t0 = time.perf_counter()
    r = design_ga(K, T, seed=0)
    dt = time.perf_counter() - t0
    print(f"design_ga (default bounds): {dt:.2f} s, {r.nfev} evaluations, "
          f"{dt / r.nfev * 1e6:.0f} µs per ITAE evaluation")
    t0 = time.perf_counter()
    discrete_metrics(design_robust_pi(K, T), K, T, TS)
    print(f"discrete_metrics (10 ms step, 50 substeps): {(time.perf_counter() - t0) * 1e3:.1f} ms")


if __name__ == "__main__":
    main()
