"""Ordinary goals and pushes mid-move, ROS-free: reached without a fall (runner)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from twipr_bringup.metrics import PAPER_BAR, check_bar
from twipr_bringup.offline.runner import ClosedLoop


@pytest.fixture(scope="module")
def loop():
    return ClosedLoop()


def _pitch_max_deg(m) -> float:
    return max(-m["pitch_gravity_min_deg"], m["pitch_gravity_max_deg"])


@pytest.mark.parametrize("goal, duration", [
    ((2.0, 0.0, 0.0), 8.0), ((3.0, 0.0, 0.0), 11.0), ((5.0, 0.0, 0.0), 16.0),
    ((1.414, 1.414, math.pi / 4), 9.0), ((-3.0, 0.0, 0.0), 11.0)])
def test_long_goals_are_reached_within_the_pitch_bar(loop, goal, duration):
    m = loop.run(goal, duration).metrics()
    assert m["fallen"] is False
    assert m["reach_time_s"] is not None and m["final_position_error_m"] <= 0.02
    assert _pitch_max_deg(m) <= 3.0
    # not absurd: 0.4 m/s on average once moving, plus 3 s (turns, start and stop)
    assert m["reach_time_s"] <= 3.0 + 2.5 * math.hypot(goal[0], goal[1])
    assert loop.events == []  # balance first never needed on an undisturbed move


def test_the_1m_move_meets_the_paper_bar_on_seeds_0_to_9(loop):
    for seed in range(10):
        run = loop.reseeded(seed)
        m = run.run((1.0, 0.0, 0.0), 5.0).metrics()
        assert check_bar(m) == [], (seed, check_bar(m))
        assert m["reach_time_s"] <= PAPER_BAR.reach_time_s


@pytest.mark.parametrize("t_push", [1.0, 1.5, 2.0, 2.5])
@pytest.mark.parametrize("force", [2.0, -2.0])
def test_a_2N_push_mid_move_is_survived_and_the_move_ends_at_the_goal(loop, t_push, force):
    log = loop.run((1.0, 0.0, 0.0), 9.0, pushes=[(t_push, force, 0.1)])
    m = log.metrics()
    assert m["fallen"] is False
    assert m["final_position_error_m"] <= 0.02
    kinds = [what for _, what in loop.events]
    assert kinds and kinds[-1] == "resumed"  # stopped, balanced, planned anew


def test_pushes_tolerated_at_rest_stay_tolerated(loop):
    for force in (4.0, -4.0):
        m = loop.run((0.0, 0.0, 0.0), 5.0, pushes=[(1.0, force, 0.1)]).metrics()
        assert m["fallen"] is False


def test_a_goal_behind_is_reached_rolling_back_with_the_heading_held(loop):
    log = loop.run((-0.3, 0.0, 0.0), 4.0)
    m = log.metrics()
    ahead = loop.run((0.3, 0.0, 0.0), 4.0).metrics()
    assert m["fallen"] is False and m["final_position_error_m"] <= 0.02
    assert m["reach_time_s"] <= ahead["reach_time_s"] + 0.1
    yaw = np.degrees(np.abs(log.state[:, 2]))
    assert yaw.max() < 2.0


@pytest.mark.parametrize("trial", [4, 6, 8, 13, 30, 33, 39])
def test_goals_changed_again_and_again_mid_move_never_topple_it(loop, trial):
    """Goals that alternate every few milliseconds to seconds (as 20 goals sent from four
    senders at once arrive): each brakes from the reference state. Before the brake tried
    quicker ramps too, these schedules grew the reference to 20° of pitch and it fell."""
    import random

    rng = random.Random(trial)
    t = 0.3 + rng.uniform(0.0, 1.5)
    goals = [(0.0, (0.3, 0.0, math.radians(1.0)))]
    for i in range(2, 21):
        t += rng.choice([0.0025, 0.005, 0.01, 0.05, 0.1, 0.3, 0.6, 1.0, 2.0])
        goals.append((t, (0.3 if i % 2 else 0.0, 0.0, math.radians(i))))
    log = loop.run(goals=goals, duration=t + 5.0)
    m = log.metrics()
    assert m["fallen"] is False and m["final_position_error_m"] <= 0.02
    assert np.degrees(np.abs(log.reference[:, 1])).max() <= 3.0
