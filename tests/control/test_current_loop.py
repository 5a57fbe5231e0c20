"""`CurrentLoopCore`, both current loops per sample (the current-PI node's and the
runner's core): the setpoint the latency model names, disarm, the watchdog, the reset."""

from __future__ import annotations

import math

from twipr_control.current_loop import CurrentLoopCore, CurrentPiNodeParams, ScheduledResets
from twipr_control.current_pi import current_pi_for_model
from twipr_msgs_py.topics import LQR_PERIOD_NS, PERIOD_NS, PI_PERIOD
from twipr_sim.model import ModelParams


def _core(lockstep: bool = True, **wd: float) -> tuple[CurrentLoopCore, ScheduledResets]:
    model = ModelParams()
    pis = (current_pi_for_model(model, None, PI_PERIOD, "robust", driver_delay=0.5),
           current_pi_for_model(model, None, PI_PERIOD, "robust", driver_delay=0.5))
    resets = ScheduledResets()
    watchdog = CurrentPiNodeParams(**wd).watchdog()
    return CurrentLoopCore(pis, watchdog, lockstep, resets), resets


def test_lockstep_waits_for_the_setpoint_of_the_tick_the_model_names():
    core, _ = _core()
    core.offer_setpoint(0, (0.1, 0.1))
    for k in range(11):
        assert core.offer_sample(k * PERIOD_NS, (0.0, 0.0))
        out = core.compute()
        assert out is not None and out[0] == k * PERIOD_NS
        assert core.sp == ((0.0, 0.0) if k == 0 else (0.1, 0.1))  # acts from step 1
    assert core.offer_sample(11 * PERIOD_NS, (0.0, 0.0))
    assert core.compute() is None  # sample 11 needs the setpoint of tick 10
    assert not core.offer_setpoint(0, (0.5, 0.5))  # a re-sent one
    core.offer_setpoint(LQR_PERIOD_NS, (0.2, 0.2))
    assert core.compute() is not None and core.sp == (0.2, 0.2)
    assert not core.offer_sample(11 * PERIOD_NS, (0.0, 0.0))  # answered already


def test_freerun_takes_the_newest_and_counts_the_sample_late():
    core, _ = _core(lockstep=False)
    core.offer_setpoint(0, (0.1, 0.1))
    for k in range(12):
        core.offer_sample(k * PERIOD_NS, (0.0, 0.0))
        assert core.compute() is not None
    assert core.late.count == 1 and core.late.total == 12


def test_nan_disarms_to_zero_volts_and_a_stale_setpoint_ramps_down():
    core, _ = _core(lockstep=False, stale_timeout=1e-3, stale_ramp_rate=1000.0)
    core.offer_setpoint(0, (0.5, 0.5))
    v = []
    for k in range(12):
        core.offer_sample(k * PERIOD_NS, (0.0, 0.0))
        v.append(core.compute()[1])
    assert v[1] > 0.0 and core.stale_steps > 0  # no setpoint after t = 0: stale at 1 ms
    assert v[-1] == max(v[-2] - 0.25, 0.0)  # 1000 V/s · Ts per sample, towards 0
    core.offer_setpoint(12 * PERIOD_NS, (math.nan, math.nan))
    core.offer_sample(13 * PERIOD_NS, (0.0, 0.0))
    assert core.compute()[1:] == (0.0, 0.0) and core.disarmed_steps == 1
    assert core.pis[0].integral == 0.0


def test_a_reset_clears_the_integrals_and_voids_older_setpoints():
    core, resets = _core()
    core.offer_setpoint(0, (0.3, 0.3))
    for k in range(5):
        core.offer_sample(k * PERIOD_NS, (0.0, 0.0))
        core.compute()
    assert core.pis[0].integral != 0.0
    resets.announce(5 * PERIOD_NS)
    core.offer_sample(5 * PERIOD_NS, (0.0, 0.0))
    out = core.compute()
    assert resets.applied == 1 and core.sp == (0.0, 0.0) and out[1:] == (0.0, 0.0)
