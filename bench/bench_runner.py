"""Real-time factors of the ROS-free closed loop (`twipr_bringup.offline.runner.ClosedLoop`).

    ./run python bench/bench_runner.py [--duration S] [--pi robust|mo|ga] [--repeat N]
                                       [--batch N] [--baseline S] [--processes P]

Prints, for the paper's 1 m move: wall time per run, µs per 0.25 ms step and the
real-time factor (simulated seconds per wall second) of the fused compiled runner and of
the plain per-step Python loop (`compiled=False`, the bit-identical reference); the
aggregate real-time factor of a Monte Carlo batch (`run_batch`, one worker per core);
and the issue's baseline, the same loop with the plant integrated by scipy's solve_ivp
over each zero-order-hold step. Figures, not assertions: the tests never time anything.
"""

from __future__ import annotations

import argparse
import os
import time

from twipr_bringup.offline.batch import available_cores
from twipr_bringup.offline.runner import ClosedLoop
from twipr_bringup.offline.speed import batch_rtf, solve_ivp_baseline_rtf


def _best(loop: ClosedLoop, duration: float, repeat: int, label: str) -> float:
    best = float("inf")
    steps = round(duration / loop.ts)
    for i in range(repeat):
        t0 = time.perf_counter()
        loop.run(goal=(1.0, 0.0, 0.0), duration=duration)
        wall = time.perf_counter() - t0
        best = min(best, wall)
        print(f"  {label} run {i}: {wall:.3f} s wall for {duration:g} s simulated "
              f"({steps} steps, {wall / steps * 1e6:.2f} us/step, "
              f"real-time factor {duration / wall:.1f})")
    print(f"  {label} best: real-time factor {duration / best:.1f} "
          f"({best / steps * 1e6:.2f} us per 0.25 ms step)")
    return duration / best


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=5.0, help="simulated time [s]")
    ap.add_argument("--pi", default="robust", choices=("robust", "mo", "ga"))
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--batch", type=int, default=200, help="runs in the batch (0 = skip)")
    ap.add_argument("--processes", type=int, default=None, help="batch workers (None = cores)")
    ap.add_argument("--baseline", type=float, default=0.5,
                    help="simulated seconds of the solve_ivp baseline (0 = skip)")
    args = ap.parse_args()

    fused = ClosedLoop(pi=args.pi, seed=0)
    fused.run(duration=0.01)  # warm-up: the compiled kernel is loaded (or compiled) here
    print("single run, fused compiled loop (default):")
    rtf = _best(fused, args.duration, args.repeat, "fused")
    print("single run, per-step Python loop (compiled=False, the reference):")
    ref_rtf = _best(ClosedLoop(pi=args.pi, seed=0, compiled=False), args.duration,
                    max(1, args.repeat - 1), "python")
    print(f"  fused / python: {rtf / ref_rtf:.1f}x")
    if args.batch > 0:
        cores = available_cores() if args.processes is None else args.processes
        t0 = time.perf_counter()
        b = batch_rtf(args.batch, args.duration, processes=args.processes)
        wall = time.perf_counter() - t0
        print(f"batch of {args.batch} seeds x {args.duration:g} s on {cores} worker(s): "
              f"aggregate real-time factor {b:.1f} ({wall:.2f} s wall incl. warm-up; "
              f"{b / rtf:.2f}x the single run)")
    if args.baseline > 0:
        base = solve_ivp_baseline_rtf(args.baseline)
        print(f"solve_ivp baseline (RK45, scipy's default tolerances, per 0.25 ms step), "
              f"{args.baseline:g} s: real-time factor {base:.2f}; "
              f"fused runner = {rtf / base:.0f}x the baseline")
    print("load average (1, 5, 15 min) at the end: "
          + ", ".join(f"{v:.2f}" for v in os.getloadavg()) + f" on {os.cpu_count()} cores")


if __name__ == "__main__":
    main()
