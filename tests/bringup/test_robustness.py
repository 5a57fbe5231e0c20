"""Slopes, an unknown payload, motor errors and a push: the 1 m move still ends within 2 cm.

The controllers are built from the `model` section (the paper's robot); each case changes
only `robot`, the simulated truth, so the LQR, the reference, the PIs and the estimator
do not know it. Integral action (`lqr.integral_weight`, docs/robustness.md) is what
removes the steady position error a slope leaves.

Also the measurement behind docs/robustness.md's table (before = lqr.integral_weight 0):

    ./run python tests/bringup/test_robustness.py
"""

from __future__ import annotations

import math
import re
from typing import Any

import pytest

from twipr_bringup.graph import DEFAULT_PARAMS_FILE
from twipr_bringup.metrics import PAPER_BAR
from twipr_bringup.offline.runner import ClosedLoop
from twipr_msgs_py.params.file import read_params_file

GOAL = (1.0, 0.0, 0.0)  # the paper's 1 m move [m, m, rad]
DURATION = 8.0  # [s]: the move (rest at 3.96 s) and a hold of 4 s
PUSH = (5.0, 2.0, 0.1)  # (t [s], force [N], duration [s]): 0.2 N s at rest on the goal
PUSH_DURATION = 12.0  # [s]: 7 s after the push

CASES: dict[str, dict[str, Any]] = {
    "nominal": {},
    "slope +3°": {"floor_slope": math.radians(3.0)},
    "slope −3°": {"floor_slope": math.radians(-3.0)},
    "payload 0.25 kg at 12 cm": {"payload_mass": 0.25, "payload_height": 0.12},
    "motors weak (R +15 %, K_m −15 %)": {
        "left_motor_resistance_scale": 1.15, "right_motor_resistance_scale": 1.15,
        "left_torque_constant_scale": 0.85, "right_torque_constant_scale": 0.85},
    "motors unequal (L: R +15 %, K_m −12 %; R: R −10 %, K_m +12 %)": {
        "left_motor_resistance_scale": 1.15, "right_motor_resistance_scale": 0.90,
        "left_torque_constant_scale": 0.88, "right_torque_constant_scale": 1.12},
    "push 2 N for 0.1 s at 5 s": {"push": PUSH},
}
"""Case -> `robot` overrides (the truth only); "push" is ClosedLoop.run's push instead."""


def run_case(name: str, integral_weight: float | None = None) -> dict[str, Any]:
    """Metrics of case `name` with the default params file (lqr.integral_weight as given,
    None = the file's)."""
    cfg = dict(read_params_file(DEFAULT_PARAMS_FILE))
    robot = dict(CASES[name])
    push = robot.pop("push", None)
    cfg["robot"] = {**cfg["robot"], **robot}
    if integral_weight is not None:
        cfg["lqr"] = {**cfg["lqr"], "integral_weight": integral_weight}
    loop = ClosedLoop(config=cfg)
    assert "model" not in cfg and loop.model.payload_mass == 0.0  # the truth is unknown
    if push is None:
        return loop.run(goal=GOAL, duration=DURATION).metrics()
    return loop.run(goal=GOAL, duration=PUSH_DURATION, pushes=(push,)).metrics()


def _slug(name: str) -> str:
    """An ASCII test id for a case name ("slope −3°" -> "slope-minus-3deg")."""
    for a, b in (("−", "minus-"), ("+", "plus-"), ("°", "deg"), ("%", "pct")):
        name = name.replace(a, b)
    return re.sub(r"[^a-z0-9]+", "-", name.lower()).strip("-")


@pytest.mark.parametrize("name", list(CASES), ids=_slug)
def test_ends_within_2_cm_of_the_goal(name: str) -> None:
    m = run_case(name)
    print(f"\n{name}: reach {m['reach_time_s']} s, final error "
          f"{100 * m['final_position_error_m']:.2f} cm, pitch from gravity "
          f"{m['pitch_gravity_min_deg']:.2f}…{m['pitch_gravity_max_deg']:.2f}°")
    assert not m["fallen"]
    assert m["reach_time_s"] is not None  # entered the 2 cm band and stayed
    assert m["final_position_error_m"] <= PAPER_BAR.position_tol_m


def test_without_integral_action_a_slope_leaves_the_robot_short() -> None:
    """The same slope with the paper's LQR (no integral): > 2 cm short, never reached."""
    m = run_case("slope +3°", integral_weight=0.0)
    assert not m["fallen"] and m["reach_time_s"] is None
    assert m["final_position_error_m"] > 2.0 * PAPER_BAR.position_tol_m


def _table() -> str:
    """docs/robustness.md's table: each case before (integral_weight 0) and after."""
    def cell(m: dict[str, Any]) -> str:
        reach = m["reach_time_s"]
        return (f"{'—' if reach is None else f'{reach:.3f} s'} / "
                f"{100 * m['final_position_error_m']:.2f} cm / "
                f"{max(-m['pitch_gravity_min_deg'], m['pitch_gravity_max_deg']):.2f}°")

    rows = ["| case (truth in `robot` only) | paper's LQR (`integral_weight: 0`): "
            "reach / final error / max \\|pitch from gravity\\| | with integral action "
            "(default) |", "|---|---|---|"]
    for name in CASES:
        rows.append(f"| {name} | {cell(run_case(name, 0.0))} | {cell(run_case(name))} |")
    return "\n".join(rows)


if __name__ == "__main__":
    print(_table())
