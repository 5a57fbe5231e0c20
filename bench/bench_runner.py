"""Real-time factor of the ROS-free closed loop (`twipr_bringup.runner.ClosedLoop`).

    ./run python bench/bench_runner.py [--duration S] [--pi robust|mo|ga] [--repeat N]

Prints wall time per run, µs per 0.25 ms step and the real-time factor (simulated
seconds per wall second). Figures, not assertions: the tests never time anything.
"""

from __future__ import annotations

import argparse
import time

from twipr_bringup.runner import ClosedLoop


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=5.0, help="simulated time [s]")
    ap.add_argument("--pi", default="robust", choices=("robust", "mo", "ga"))
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    loop = ClosedLoop(pi=args.pi, seed=0)
    best = float("inf")
    for i in range(args.repeat):
        t0 = time.perf_counter()
        log = loop.run(goal=(1.0, 0.0, 0.0), duration=args.duration)
        wall = time.perf_counter() - t0
        best = min(best, wall)
        steps = log.t_fast.size
        print(f"run {i}: {wall:.3f} s wall for {args.duration:g} s simulated "
              f"({steps} steps, {wall / steps * 1e6:.1f} us/step, "
              f"real-time factor {args.duration / wall:.2f})")
    print(f"best: real-time factor {args.duration / best:.2f} "
          f"({best / steps * 1e6:.1f} us per 0.25 ms step)")


if __name__ == "__main__":
    main()
