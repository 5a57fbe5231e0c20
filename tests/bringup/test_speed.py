"""Batch runs and the speed helpers: correctness only (no wall-clock figure is asserted)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from twipr_bringup.offline.batch import RunSpec, run_batch, specs_for_seeds
from twipr_bringup.offline.runner import ClosedLoop, RunnerError
from twipr_bringup.offline.speed import SolveIvpPlant, solve_ivp_baseline_rtf, solve_ivp_loop
from twipr_sim.params import TwiprParams
from twipr_sim.plant import TwiprPlant

LOG_ARRAYS = ("t", "state", "estimate", "reference", "feedforward", "setpoints", "t_fast",
              "current_meas", "current_true", "current_ref", "voltage")


def _same(a, b) -> None:
    for name in LOG_ARRAYS:
        assert np.array_equal(getattr(a, name), getattr(b, name)), name
    assert a.goal == b.goal and a.t_goal == b.t_goal and a.info == b.info


@pytest.mark.parametrize("processes", [1, 2])
def test_batch_equals_single_runs(processes):
    specs = [RunSpec(seed=3, duration=0.3),
             {"seed": 4, "pi": "mo", "goal": (0.2, 0.1, 0.3), "duration": 0.35, "t_goal": 0.05},
             RunSpec(seed=3, pi="ga", duration=0.2)]
    logs = run_batch(specs, processes=processes)
    singles = [ClosedLoop(pi=None, seed=3).run(duration=0.3),
               ClosedLoop(pi="mo", seed=4).run(goal=(0.2, 0.1, 0.3), duration=0.35,
                                               t_goal=0.05),
               ClosedLoop(pi="ga", seed=3).run(duration=0.2)]
    assert len(logs) == 3
    for a, b in zip(logs, singles, strict=True):
        _same(a, b)
    rows = run_batch(specs, processes=processes, metrics_only=True)
    assert rows == [log.metrics() for log in singles]


def test_batch_specs_and_errors():
    assert [s.seed for s in specs_for_seeds(range(3), duration=1.0)] == [0, 1, 2]
    assert run_batch([]) == []
    with pytest.raises(RunnerError, match="unknown run spec"):
        run_batch([{"sed": 1}])
    with pytest.raises(RunnerError, match="duration"):
        run_batch([RunSpec(duration=-1.0)])
    with pytest.raises(RunnerError, match="processes"):
        run_batch([RunSpec(duration=0.01)], processes=0)


def test_reseeded_loop_equals_a_fresh_one():
    base = ClosedLoop(seed=1)
    _same(base.reseeded(6).run(duration=0.2), ClosedLoop(seed=6).run(duration=0.2))
    # the PIs designed once per loop start every run afresh (integral 0)
    _same(base.run(duration=0.2), base.run(duration=0.2))
    _same(base.reseeded(6).run(duration=0.2), ClosedLoop(seed=6).run(duration=0.2))
    mo = base.reseeded(6)
    mo.pi = "mo"  # another design: designed again, not the cached pair
    _same(mo.run(duration=0.2), ClosedLoop(pi="mo", seed=6).run(duration=0.2))
    assert base.seed == 1
    with pytest.raises(RunnerError):
        base.reseeded(-1)


def test_solve_ivp_plant_follows_the_kernel_plant_closely():
    p = TwiprParams()
    s0 = [0.0, 0.05, 0.0, 0.2, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0]
    ivp = SolveIvpPlant(p, method="DOP853", rtol=1e-10, atol=1e-12)
    ivp.reset(s0)
    ref = TwiprPlant(p, state0=s0)
    for k in range(40):
        v = (3.0 * math.sin(k), -2.0 + 0.1 * k)
        ivp.step(*v)
        ref.step(*v)
    assert ivp.steps == 40 and ivp.t == ref.t
    assert np.abs(ivp.state - ref.state).max() < 5e-5  # the Lawson RK4 error (README: 25 µA)


def test_solve_ivp_baseline_runs_the_same_loop():
    """The baseline cascade balances like the runner (not bit-identical: another
    integrator), and its RTF helper finishes and returns a positive figure."""
    log = solve_ivp_loop(seed=0).run(duration=0.1)
    ref = ClosedLoop(seed=0).run(duration=0.1)
    assert log.state.shape == ref.state.shape
    assert np.abs(log.state[:, 1] - ref.state[:, 1]).max() < 2e-3  # pitch [rad]
    assert solve_ivp_baseline_rtf(duration=0.02) > 0.0


def test_a_batch_forks_beside_blas_pools_only():
    """A command-line process (numpy's and scipy's BLAS pools, nothing else) forks its
    workers, and its batch gives exactly the single runs' metrics; another Python thread
    or rclpy rules the fork out."""
    import json
    import subprocess
    import sys
    import threading

    from twipr_bringup.offline import batch

    code = (
        "import json\n"
        "from twipr_bringup.offline import batch\n"
        "assert batch._single_threaded(), 'a fresh process must fork'\n"
        "specs = batch.specs_for_seeds(range(5), goal=(0.3, 0.1, 0.2), duration=0.1)\n"
        "print(json.dumps(batch.run_batch(specs, processes=2, metrics_only=True)))\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=120, check=True)
    rows = json.loads(out.stdout.strip().splitlines()[-1])
    loop = ClosedLoop(seed=0)
    want = [loop.reseeded(s).run(goal=(0.3, 0.1, 0.2), duration=0.1).metrics()
            for s in range(5)]
    assert rows == json.loads(json.dumps(want))
    stop = threading.Event()
    other = threading.Thread(target=stop.wait)
    other.start()
    try:
        assert not batch._single_threaded()
    finally:
        stop.set()
        other.join()
    assert batch._blas_pool_threads() >= 0


def test_the_bench_measures_the_batch_in_a_fresh_process():
    from twipr_bringup.bench.runner_bench import batch_rtf_fresh

    assert batch_rtf_fresh(2, 0.02) > 0.0
    with pytest.raises(RuntimeError, match="duration must be positive"):
        batch_rtf_fresh(1, -1.0)  # the child's error, named
