"""The runner's compiled tick loop (twipr_bringup.offline.fused) against the per-step
Python loop of the cores: the same RunLog bit for bit, also where the loop hands ticks
back to CPython (balance first stopping and resuming the plan, a fall, goals and velocity
commands mid-run), and the cache guard of a kernel that calls other files."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from twipr_bringup.graph import DEFAULT_PARAMS_FILE
from twipr_bringup.offline.runner import ClosedLoop
from twipr_msgs_py.jit import Kernel, _flush_if_stale
from twipr_msgs_py.params.file import read_params_file

FIELDS = ("t", "state", "estimate", "reference", "feedforward", "setpoints", "current_meas",
          "current_true", "current_ref", "voltage")


def _same(a, b):
    for name in FIELDS:
        x, y = getattr(a, name), getattr(b, name)
        assert x.shape == y.shape and np.array_equal(x, y, equal_nan=True), name
    assert a.info == b.info


def _config(**sections):
    cfg = read_params_file(DEFAULT_PARAMS_FILE)
    for name, values in sections.items():
        cfg[name] = {**cfg.get(name, {}), **values}
    return cfg


def _both(cfg, **kw):
    fast = ClosedLoop(config=cfg)
    a = fast.run(**kw)
    b = ClosedLoop(config=cfg, compiled=False).run(**kw)
    _same(a, b)
    return fast, a


def test_a_plain_move_runs_every_tick_but_the_goals_in_the_compiled_loop():
    fast, log = _both(None, goals=[(0.0, (0.6, 0.2, 0.4)), (0.8, (0.3, 0.0, 0.0))],
                      duration=1.2)
    assert fast.compiled_ticks == log.t.size - 2  # the two goal ticks ran in CPython


def test_a_goal_due_after_the_last_tick_ends_the_compiled_ticks_at_the_run_end():
    """1.234 s is in the run, but its LQR tick (1.235 s) is not: the loop stops at the
    run's last step, not at the goal's tick."""
    fast, log = _both(None, goals=[(0.0, (0.3, 0.0, 0.0)), (1.234, (0.5, 0.0, 0.0))],
                      duration=1.23456)
    assert fast.compiled_ticks == log.t.size - 1


def test_balance_first_stopping_and_resuming_hands_ticks_back():
    """A tight pitch bound stops the plan (balance first), the robot settles and the
    goal is planned anew: those ticks run in CPython, the rest compiled."""
    cfg = _config(balance={"pitch_error": 1e-3, "settle_time": 0.05})
    fast, log = _both(cfg, goal=(0.5, 0.0, 0.0), duration=1.5)
    kinds = {e[1].split()[0] for e in fast.events}
    assert {"resumed"} <= kinds and 0 < fast.compiled_ticks < log.t.size - 1


def test_a_fall_disarms_in_cpython_as_in_the_per_step_loop():
    """Started leaning, with a crash angle just beyond: the robot falls late in the move,
    the outer loop disarms in CPython and stays there (NaN setpoints)."""
    cfg = _config(safety={"crash_angle": 0.05}, sim={"initial_pitch": 0.03})
    fast, log = _both(cfg, goal=(1.0, 0.0, 0.0), duration=1.2)
    assert any(e[1] == "fallen" for e in fast.events)
    assert np.isnan(log.setpoints[-1]).all() and 0 < fast.compiled_ticks


def test_velocity_commands_run_in_cpython_and_the_plan_after_them_compiled():
    fast, log = _both(None, goal=None, duration=1.0, velocity=[(0.1, 0.2, 0.0),
                                                                (0.3, 0.0, 0.0)])
    assert 0 < fast.compiled_ticks < log.t.size


class _FakeCache:
    def __init__(self, path):
        self._cache_path = str(path)
        self.flushes = 0

    def flush(self):
        self.flushes += 1


def test_the_cache_of_a_kernel_calling_other_files_is_flushed_when_they_change(tmp_path):
    disp = type("D", (), {})()
    disp._cache = _FakeCache(tmp_path)
    disp.py_func = test_the_cache_of_a_kernel_calling_other_files_is_flushed_when_they_change
    _flush_if_stale(disp, "entry", "a")  # no stamp yet: flushed, stamped
    _flush_if_stale(disp, "entry", "a")  # unchanged sources: kept
    assert disp._cache.flushes == 1
    _flush_if_stale(disp, "entry", "b")  # another file changed: flushed again
    assert disp._cache.flushes == 2
    k = Kernel(foreign=(dataclasses.replace,))
    k.entry(_FakeCache.flush)
    before = k._fingerprint()
    assert before == k._fingerprint() and len(before) == 64


@pytest.mark.parametrize("delay", [1.9e-3])
def test_an_imu_filter_delay_takes_the_per_tick_path(delay):
    cfg = _config(sensors={"gyro_filter_delay": delay})
    fast, _ = _both(cfg, goal=(0.3, 0.0, 0.0), duration=0.3)
    assert fast.compiled_ticks == 0
