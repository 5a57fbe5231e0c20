"""The motors' voltage envelope of the plans, reversing, and the infeasible envelope."""

from __future__ import annotations

import math

import numpy as np
import pytest

from twipr_bringup.graph import DEFAULT_PARAMS_FILE
from twipr_bringup.params_check import ParamsCheckError, check_params_file
from twipr_control.lqr import make_outer_loop
from twipr_control.reference import MotorEnvelope, ReferenceParams, ReferenceParamsError
from twipr_msgs_py.errors import ParameterError
from twipr_sim.model import ModelParams

MODEL = ModelParams()


def _wheel_voltages(plan, env: MotorEnvelope, dt: float = 1e-3) -> np.ndarray:
    """|V| of both wheels along a plan, sampled from its reference and feedforward
    (finite-difference di/dt), independent of the generator's own polynomial check."""
    ts = np.arange(plan.t0, plan.arrival_time, dt)
    out = []
    prev = None
    for t in ts:
        s = plan.sample(t)
        _, _, _, xd, thd, psid = s.q_ref
        i_l, i_r = s.u_ff
        di = (0.0, 0.0) if prev is None else ((i_l - prev[0]) / dt, (i_r - prev[1]) / dt)
        prev = (i_l, i_r)
        half = 0.5 * env.track_width
        w_l = (xd - psid * half) / env.wheel_radius - thd
        w_r = (xd + psid * half) / env.wheel_radius - thd
        out.append((env.wheel_voltage(i_l, di[0], w_l), env.wheel_voltage(i_r, di[1], w_r)))
    return np.abs(np.array(out))


@pytest.mark.parametrize("goal", [(2.0, 0.0, 0.0), (3.0, 0.0, 0.0), (5.0, 0.0, 0.0),
                                  (1.414, 1.414, math.pi / 4), (-3.0, 0.0, 0.0),
                                  (0.0, 0.0, math.pi)])
def test_every_plan_stays_inside_the_envelope(goal):
    outer = make_outer_loop(MODEL)
    env = outer.motor
    plan = outer.generator().plan(0.0, (0.0, 0.0, 0.0), goal)
    lim = env.limit(outer.reference.voltage_margin)
    v = _wheel_voltages(plan, env)
    assert v.max() <= lim * 1.01, (v.max(), lim)
    # the fixed 1 m/s cap alone would need more than the whole supply at cruise
    assert env.cruise_voltage(1.0) > env.supply_voltage


def test_without_the_envelope_a_long_plan_asks_for_more_than_the_supply():
    outer = make_outer_loop(MODEL)
    from twipr_control.reference import ReferenceGenerator

    free = ReferenceGenerator(outer.A, outer.B, outer.reference)  # no motor: pitch/current only
    v = _wheel_voltages(free.plan(0.0, (0.0, 0.0, 0.0), (3.0, 0.0, 0.0)), outer.motor)
    assert v.max() > outer.motor.supply_voltage


def test_the_margin_lowers_the_cruise_speed():
    peak = []
    for margin in (0.0, 0.38, 0.6):
        outer = make_outer_loop(MODEL, reference={"voltage_margin": margin})
        plan = outer.generator().plan(0.0, (0.0, 0.0, 0.0), (5.0, 0.0, 0.0))
        peak.append(max(plan.sample(t).q_ref[3] for t in np.arange(0.0, plan.arrival_time,
                                                                  0.01)))
    assert peak[0] > peak[1] > peak[2] > 0.05


def test_a_goal_behind_is_reached_by_rolling_back():
    outer = make_outer_loop(MODEL)
    back = outer.generator().plan(0.0, (0.0, 0.0, 0.0), (-0.3, 0.0, 0.0))
    ahead = outer.generator().plan(0.0, (0.0, 0.0, 0.0), (0.3, 0.0, 0.0))
    assert [ph.kind for ph in back.phases] == ["drive", "hold"]
    assert not back.phases[0].forward and ahead.phases[0].forward
    assert back.arrival_time == pytest.approx(ahead.arrival_time, abs=1e-9)
    # the heading never changes on the way
    assert all(abs(back.sample(t).q_ref[2]) < 1e-12 for t in np.arange(0.0, 3.0, 0.01))
    # far behind with a goal heading that faces it: turning is quicker than reversing
    turn = outer.generator().plan(0.0, (0.0, 0.0, 0.0), (-3.0, 0.0, math.pi))
    assert turn.phases[0].kind == "turn" and turn.phases[1].forward


def test_an_envelope_with_no_feasible_motion_is_refused():
    env = MotorEnvelope.from_model(ModelParams(supply_voltage=0.5))
    with pytest.raises(ReferenceParamsError, match=r"model\.supply_voltage"):
        env.check(ReferenceParams())
    with pytest.raises(ParameterError, match=r"reference\.voltage_margin"):
        ReferenceParams.from_mapping({"voltage_margin": 1.0})
    MotorEnvelope.from_model(MODEL).check(ReferenceParams())  # the default is feasible


@pytest.mark.parametrize("sets, names", [
    (["reference.voltage_margin=1.0"], "reference.voltage_margin"),
    (["model.supply_voltage=0.5"], "model.supply_voltage"),
    (["reference.min_speed=0.9"], "reference.min_speed"),
])
def test_the_params_check_before_start_names_the_parameters(sets, names):
    with pytest.raises((ParamsCheckError, ParameterError)) as exc:
        check_params_file(DEFAULT_PARAMS_FILE, sets)
    text = str(exc.value)
    assert names in text and "\n" not in text
