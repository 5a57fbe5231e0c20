"""Plant and sensor cost per call, and integrator error against a fine reference.

    ./run python bench/bench_plant.py [--steps N] [--horizon SECONDS]

Prints µs per 0.25 ms plant step for each integrator setting, pure Python
(`compiled=False`) against the numba kernel (the default, bit-identical), µs per sensor
call, the kernel's compile and cache-load times (fresh processes), and the worst error of
each setting over `horizon` seconds of open-loop motion under
voltages that jump every step (like a PI output), against scipy's DOP853 at
rtol 1e-10 integrated over each zero-order-hold interval. Figures only, no assertions.
"""

from __future__ import annotations

import argparse
import math
import os
import subprocess
import sys
import tempfile
import time

import numpy as np
from scipy.integrate import solve_ivp

from twipr_sim.params import SimParams, TwiprParams
from twipr_sim.plant import TwiprPlant
from twipr_sim.sensors import SensorSuite

SETTINGS = [("lawson_rk4", 1), ("lawson_rk4", 2), ("lawson_rk4", 4), ("rk4", 1), ("rk4", 2),
            ("rk4", 4)]
S0 = [0.0, 0.05, 0.0, 0.2, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0]


def _voltages(n: int) -> np.ndarray:
    rng = np.random.default_rng(1)
    t = np.arange(n) * 0.25e-3
    return np.stack([3 * np.sin(2 * np.pi * 50 * t) + rng.uniform(-2, 2, n),
                     2 * np.cos(2 * np.pi * 30 * t) + rng.uniform(-2, 2, n)], axis=1)


def _cost(fn, n: int, repeats: int = 5) -> float:
    """Best of `repeats` runs of n/repeats calls [µs per call] (robust to a busy machine)."""
    m = max(1, n // repeats)
    best = math.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        for _ in range(m):
            fn()
        best = min(best, (time.perf_counter() - t0) / m * 1e6)
    return best


_FIRST_PLANT = (
    "import time; t0 = time.perf_counter()\n"
    "from twipr_sim.params import TwiprParams\n"
    "from twipr_sim.plant import TwiprPlant\n"
    "t1 = time.perf_counter(); TwiprPlant(TwiprParams()); print(time.perf_counter() - t1)\n")


def compile_times() -> tuple[float, float]:
    """(cold, cached) seconds of the first compiled TwiprPlant in a fresh process: with an
    empty numba cache (NUMBA_CACHE_DIR of a new temp dir), then with that cache filled."""
    with tempfile.TemporaryDirectory() as cache:
        env = dict(os.environ, NUMBA_CACHE_DIR=cache)
        out = [float(subprocess.run([sys.executable, "-c", _FIRST_PLANT], env=env, check=True,
                                    capture_output=True, text=True).stdout)
               for _ in range(2)]
    return out[0], out[1]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=20000, help="steps per timing run")
    ap.add_argument("--horizon", type=float, default=0.2, help="accuracy horizon [s]")
    args = ap.parse_args()

    print("cost per call (best of 5):            python   kernel  speed-up")
    for integ, sub in SETTINGS:
        us = []
        for compiled in (False, True):
            plant = TwiprPlant(TwiprParams(sim=SimParams(integrator=integ, substeps=sub)),
                               state0=S0, compiled=compiled)
            us.append(_cost(lambda plant=plant: plant.step(1.0, 1.2), args.steps))
        print(f"  step {integ:10s} substeps={sub}:  {us[0]:6.2f} us {us[1]:6.2f} us"
              f"  {us[0] / us[1]:5.1f}x")
    p = TwiprParams()
    for compiled in (False, True):
        plant = TwiprPlant(p, state0=S0, compiled=compiled)
        print(f"  accel_body ({'kernel' if compiled else 'python'}): "
              f"{_cost(lambda plant=plant: plant.accel_body(0.05), args.steps):6.2f} us")
    suite = SensorSuite(p)
    print(f"  sensors.currents:  {_cost(lambda: suite.currents(plant), args.steps):6.2f} us")
    print(f"  sensors.encoders:  {_cost(lambda: suite.encoders(plant), args.steps):6.2f} us")
    print(f"  sensors.imu:       {_cost(lambda: suite.imu(plant), args.steps // 4):6.2f} us")
    cold, cached = compile_times()
    print(f"\nnumba kernel, first TwiprPlant in a fresh process: {cold:.2f} s with an empty "
          f"cache (compiles), {cached:.2f} s from the cache (numba import and start-up "
          f"included)")

    n = round(args.horizon / 0.25e-3)
    vs = _voltages(n)
    ref_plant = TwiprPlant(p)
    y = np.array(S0)
    ref = [y]
    t0 = time.perf_counter()
    for k in range(n):
        sol = solve_ivp(lambda _t, s, v=vs[k]: ref_plant.rhs(s, *v), (0.0, 0.25e-3), y,
                        method="DOP853", rtol=1e-10, atol=1e-12)
        y = sol.y[:, -1]
        ref.append(y)
    ref_arr = np.array(ref)
    print(f"\nworst error over {args.horizon:g} s ({n} steps; reference took"
          f" {time.perf_counter() - t0:.1f} s; peak |i| {np.abs(ref_arr[:, 6:8]).max():.2f} A):")
    print("  setting                 theta [rad]   x [m]      psi [rad]  current [A]")
    for integ, sub in SETTINGS:
        plant = TwiprPlant(TwiprParams(sim=SimParams(integrator=integ, substeps=sub)),
                           state0=S0)
        out = [plant.state]
        for k in range(n):
            plant.step(*vs[k])
            out.append(plant.state)
        err = np.abs(np.array(out) - ref_arr).max(axis=0)
        print(f"  {integ:10s} substeps={sub}  {err[1]:.2e}     {err[0]:.2e}   {err[2]:.2e}"
              f"   {err[6:8].max():.2e}")


if __name__ == "__main__":
    main()
