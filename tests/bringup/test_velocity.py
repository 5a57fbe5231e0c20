"""Velocity commands through the ROS-free runner (the LQR node's own core)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from twipr_bringup.offline.runner import ClosedLoop, RunnerError
from twipr_control.velocity import CmdVelParams

TIMEOUT = CmdVelParams().timeout  # [s]


@pytest.fixture(scope="module")
def loop():
    return ClosedLoop()


def _every(t0: float, t1: float, v: float, w: float, rate: float = 10.0):
    """Commands (t, v, w) every 1/rate s from t0 up to t1 [s], as a teleop sends them."""
    n = round((t1 - t0) * rate)
    return [(t0 + i / rate, v, w) for i in range(n + 1)]


def test_a_speed_then_silence_travels_stops_and_holds(loop):
    cmds = _every(0.5, 2.5, 0.3, 0.0)  # 0.3 m/s for 2 s, then nothing
    log = loop.run(None, 8.0, velocity=cmds)
    t, s = log.t, log.state
    x_end = s[-1, 8]
    assert 0.6 < x_end < 0.9, x_end  # 0.6 m plus its ramps and stopping distance
    kinds = [what for _, what in loop.events]
    assert kinds[0] == "mode velocity" and "cmd_vel timeout: stopping" in kinds
    t_stop = next(tk for tk, what in loop.events if what == "mode goal")  # at rest: holds
    assert t_stop <= cmds[-1][0] + TIMEOUT + 2.0
    after = t > t_stop
    assert np.abs(s[after, 8] - x_end).max() < 0.01  # holds where it stopped
    assert np.degrees(np.abs(s[:, 1])).max() <= 3.0
    assert log.metrics()["fallen"] is False


def test_too_fast_is_clipped_to_the_envelope_and_reported(loop):
    log = loop.run(None, 5.0, velocity=_every(0.5, 4.0, 1.0, 0.0))
    clipped = [what for _, what in loop.events if what.startswith("cmd_vel clipped")]
    assert clipped and "-> +0.4" in clipped[0]
    v_env = float(clipped[0].split("-> +")[1].split(" ")[0])
    assert log.state[:, 3].max() < v_env * 1.15  # the reference's speed, plus tracking
    assert log.metrics()["fallen"] is False
    assert np.degrees(np.abs(log.state[:, 1])).max() <= 3.0


def test_a_rotation_follows_the_heading_in_place(loop):
    log = loop.run(None, 5.0, velocity=_every(0.5, 3.5, 0.0, 1.0))
    yaw = np.unwrap(log.state[:, 2])
    i = np.searchsorted(log.t, 3.0)
    rate = (yaw[i] - yaw[i - 100]) / (log.t[i] - log.t[i - 100])
    assert rate == pytest.approx(1.0, abs=0.02)
    assert np.hypot(log.state[:, 8], log.state[:, 9]).max() < 0.02


def test_goals_and_velocity_commands_take_over_from_each_other(loop):
    # a command mid-goal cancels the goal; a goal after the commands is reached
    log = loop.run(goals=[(0.0, (1.0, 0.0, 0.0)), (6.0, (0.0, 0.0, 0.0))], duration=11.0,
                   velocity=_every(1.0, 2.0, 0.0, 0.5))
    kinds = [what for _, what in loop.events]
    assert kinds[:2] == ["mode velocity", "cmd_vel timeout: stopping"], kinds
    m = log.metrics()
    assert m["fallen"] is False and m["final_position_error_m"] <= 0.02
    i = np.searchsorted(log.t, 3.5)
    assert 0.05 < log.state[i, 8] < 0.9  # the 1 m goal was cancelled on the way


@pytest.mark.parametrize("bad", [math.nan, math.inf, 1e9])
def test_garbage_commands_are_refused_at_the_door(loop, bad):
    with pytest.raises(RunnerError, match="velocity command"):
        loop.run(None, 1.0, velocity=[(0.1, bad, 0.0)])
    with pytest.raises(RunnerError, match="velocity command"):
        loop.run(None, 1.0, velocity=[(0.1, 0.0, bad)])


def test_the_same_commands_give_the_same_run(loop):
    cmds = _every(0.2, 1.0, 0.2, 0.3)
    a = loop.run(None, 2.0, velocity=cmds)
    b = loop.run(None, 2.0, velocity=list(reversed(cmds)))  # sorted by time at the door
    assert np.array_equal(a.state, b.state) and np.array_equal(a.setpoints, b.setpoints)
