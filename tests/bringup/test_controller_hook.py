"""The per-tick controller contract without ROS: ClosedLoop(controller=...) and loading."""

from __future__ import annotations

import math

import pytest

from examples.pole_placement import PolePlacement
from twipr_bringup.controller.contract import (
    ControllerError,
    Estimate,
    OuterLoopController,
    load_controller,
)
from twipr_bringup.offline.runner import ESTIMATE_NAMES, ClosedLoop, RunnerError


def test_estimate_is_what_odom_carries_in_the_runners_order():
    assert Estimate._fields == ESTIMATE_NAMES


class Recorder:
    """Holds still and records every call: the runner keeps the contract's order."""

    def __init__(self, model, dt):
        self.dt, self.calls = dt, []

    def reset(self, t, pose):
        self.calls.append(("reset", t, pose))

    def goal(self, t, pose, goal):
        self.calls.append(("goal", t, goal))
        return [pose, goal]

    def step(self, t, est):
        assert isinstance(est, Estimate)
        self.calls.append(("step", t))
        return 0.0, 0.0


def test_runner_calls_reset_goal_step_per_tick():
    made = []

    def factory(model, dt):
        made.append(Recorder(model, dt))
        return made[-1]

    ClosedLoop(controller=factory).run(goal=(0.5, 0.0, 0.0), duration=0.05, t_goal=0.02)
    (c,) = made
    assert c.dt == pytest.approx(2.5e-3) and isinstance(c, OuterLoopController)
    assert c.calls[0] == ("reset", 0.0, pytest.approx((0.0, 0.0, 0.0), abs=1e-3))
    steps = [t for kind, t, *_ in c.calls if kind == "step"]
    assert len(steps) == 20 and steps[1] == pytest.approx(2.5e-3)
    goals = [(t, g) for kind, t, *g in c.calls if kind == "goal"]
    assert goals == [(pytest.approx(0.02), [(0.5, 0.0, 0.0)])]


def test_example_pole_placement_reaches_1m_in_the_runner():
    m = ClosedLoop(controller=PolePlacement).run(goal=(1.0, 0.0, 0.0), duration=6.0).metrics()
    assert m["reach_time_s"] is not None and not m["fallen"]
    assert m["final_position_error_m"] <= 0.02
    # a controller of its own: not the LQR's trajectory
    lqr = ClosedLoop().run(goal=(1.0, 0.0, 0.0), duration=6.0).metrics()
    assert abs(m["reach_time_s"] - lqr["reach_time_s"]) > 0.1


def test_non_finite_setpoints_stop_the_run():
    class Broken(Recorder):
        def step(self, t, est):
            return math.nan, 0.0

    with pytest.raises(RunnerError, match="finite"):
        ClosedLoop(controller=Broken).run(duration=0.01)


@pytest.mark.parametrize("target, word", [
    ("nocolon", "MODULE:CLASS"),
    ("examples.nothing_here:X", "cannot import"),
    ("examples.pole_placement:Missing", "has no"),
    ("examples.pole_placement:POLES_NONE", "has no"),
    ("twipr_sim.model:ModelParams", "lacks reset, goal, step"),
])
def test_bad_targets_are_one_line(target, word):
    with pytest.raises(ControllerError, match=word) as err:
        load_controller(target)
    assert "\n" not in str(err.value)
    assert load_controller("examples.pole_placement:PolePlacement") is PolePlacement


def test_bringup_replace_puts_the_host_in_the_lqrs_place():
    from twipr_bringup.launch.bringup import BringupConfig, BringupError, build_process_specs

    target = "examples.pole_placement:PolePlacement"
    cfg = BringupConfig(replace=(("twipr_lqr", target),))
    (lqr,) = [s for s in build_process_specs(cfg) if s.name == "twipr_lqr"]
    assert "twipr_bringup.controller.host_node" in lqr.argv
    assert f"controller:='{target}'" in lqr.argv  # a -p override (quoted for rcl's YAML)
    composed = build_process_specs(BringupConfig(composed=True, replace=cfg.replace))
    assert target in composed[-1].argv[-1]  # the composed child's payload names it
    with pytest.raises(BringupError, match="only twipr_lqr"):
        BringupConfig(replace=(("twipr_plant", target),))
