"""The 1 m move's floors: linear programs on the model, with the motors' voltage."""

from __future__ import annotations

import pytest

from twipr_control.floors import move_feasible
from twipr_control.lqr import make_outer_loop
from twipr_control.reference import FLOOR_1M_BAND_S, FLOOR_1M_REST_S
from twipr_sim.model import ModelParams


@pytest.fixture(scope="module")
def outer():
    return make_outer_loop(ModelParams())


@pytest.mark.parametrize("kind, floor", [("rest", FLOOR_1M_REST_S), ("band", FLOOR_1M_BAND_S)])
def test_the_floors_bracket_the_lp_with_the_voltage_limit(outer, kind, floor):
    kw = {"kind": kind, "motor": outer.motor}
    assert not move_feasible(outer.A, outer.B, floor - 0.03, **kw)
    assert move_feasible(outer.A, outer.B, floor + 0.01, **kw)


def test_the_plans_margin_costs_time_and_long_moves_meet_the_voltage(outer):
    """With the plan's share of the supply the 1 m floor moves later; at 5 m the supply,
    not the pitch, sets the floor (without the voltage bound 5 m would be quicker)."""
    m = outer.reference.voltage_margin
    A, B, env = outer.A, outer.B, outer.motor
    assert not move_feasible(A, B, FLOOR_1M_REST_S + 0.05, motor=env, margin=m)
    assert move_feasible(A, B, 7.8, distance=5.0)  # pitch and current only: 7.69 s
    assert not move_feasible(A, B, 8.9, distance=5.0, motor=env)  # the supply: 9.00 s
    assert move_feasible(A, B, 9.2, distance=5.0, motor=env)
