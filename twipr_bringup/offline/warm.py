"""Compile the numba kernels once, into their disk caches (`./run` does it before tests
and the demo; a no-op of about a second when the caches are current): the plant's and the
sensors' (twipr_sim.kernel), the estimator's (twipr_estimation.kernel), the LQR's
(twipr_control.kernel) and the runner's tick loop (twipr_bringup.offline.fused), so
neither a test nor a node pays for compiling them.

``python -m twipr_bringup.offline.warm``
"""

from __future__ import annotations

import dataclasses
import time

from twipr_bringup.offline.runner import ClosedLoop
from twipr_sim.params import TwiprParams
from twipr_sim.plant import TwiprPlant


def warm() -> float:
    """Run every compiled entry point once (plant steps with and without a split step,
    the runner's fused current loop and tick loop, the IMU sample, the estimator update,
    the LQR step:
    the runner calls them with the argument types the nodes pass); returns the wall time
    it took [s]."""
    t0 = time.monotonic()
    base = TwiprParams()
    for delay in (0.0, 0.5):
        robot = dataclasses.replace(base.robot, current_loop_delay_samples=delay)
        TwiprPlant(dataclasses.replace(base, robot=robot)).step(1.0, -1.0)
    ClosedLoop().run(duration=0.01)
    return time.monotonic() - t0


def main() -> int:
    """Console entry: warm the kernel, one line on how long it took."""
    print(f"[run] numba kernels ready ({warm():.1f} s)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
