"""Pushes from the user's side: the ROS-free runner's `pushes`, `twipr-simulate --push /
--set`, and `twipr-push` against a real plant node."""

from __future__ import annotations

import subprocess
import sys
import time
from collections.abc import Iterator
from typing import Any

import numpy as np
import pytest
from cli import run_main

from twipr_bringup.offline.runner import ClosedLoop, RunnerError
from twipr_bringup.offline.simulate import main as simulate_main


@pytest.fixture(scope="module")
def loop() -> ClosedLoop:
    return ClosedLoop()


def test_a_push_changes_the_run_only_from_its_first_step(loop: ClosedLoop) -> None:
    push = (0.1025, 2.0, 0.05)  # starts at an LQR tick (t_k = 0.1025 s, k = 410)
    calm = loop.run((1.0, 0.0, 0.0), 0.25)
    pushed = loop.run((1.0, 0.0, 0.0), 0.25, pushes=[push])
    k = 41  # the LQR-rate row of t = 0.1025 s: sampled before the pushed step
    np.testing.assert_array_equal(pushed.state[: k + 1], calm.state[: k + 1])
    np.testing.assert_array_equal(pushed.current_true[:410], calm.current_true[:410])
    assert pushed.state[k + 1, 4] > calm.state[k + 1, 4]  # pitched forward by it
    # the IMU at t_k already feels it: the estimate differs from that row on
    assert not np.array_equal(pushed.estimate[k], calm.estimate[k])


def test_pushes_are_bit_identical_in_the_fused_and_the_per_step_loop() -> None:
    pushes = [(0.0203, -1.5, 0.0101), (0.05, 3.0, 0.002)]  # mid-tick starts and ends
    fused = ClosedLoop(compiled=True).run((0.3, 0.0, 0.0), 0.08, pushes=pushes)
    ref = ClosedLoop(compiled=False).run((0.3, 0.0, 0.0), 0.08, pushes=pushes)
    for name in ("state", "estimate", "setpoints", "current_meas", "current_true", "voltage"):
        np.testing.assert_array_equal(getattr(fused, name), getattr(ref, name), err_msg=name)


@pytest.mark.parametrize("pushes, needle", [
    ([(0.1, 1.0, 0.2), (0.2, 1.0, 0.1)], "overlap"),
    ([(0.1, float("nan"), 0.2)], "finite"),
    ([(0.1, 1.0)], "a push is"),
])
def test_bad_pushes_are_a_runner_error(loop: ClosedLoop, pushes: Any, needle: str) -> None:
    with pytest.raises(RunnerError, match=needle):
        loop.run((1.0, 0.0, 0.0), 0.1, pushes=pushes)


def test_simulate_push_and_set() -> None:
    out = run_main(simulate_main, "--duration", "0.3", "--goal", "0", "0", "0", "--json",
                   "--push", "0.05", "30", "0.2", "--set", "robot.body_contact_pitch=1.2")
    assert out.returncode == 4, out.stderr  # a fall is not a success
    assert '"fallen": true' in out.stdout  # 30 N for 0.2 s throws it onto the floor
    assert "the robot fell" in out.stderr
    for args, needle in ((["--push", "0.1", "1", "0"], "--push"),
                         (["--push", "0.1", "1", "0.2", "--push", "0.2", "1", "0.1"],
                          "overlap"),
                         (["--push", "x", "1", "0.1"], "not a number"),
                         (["--set", "robot.left_motor_resistance_scale=9"], "valid range"),
                         (["--set", "robot.no_such_key=1"], "no_such_key"),
                         (["--set", "robot"], "KEY=VALUE")):
        bad = run_main(simulate_main, "--duration", "0.1", *args)
        assert bad.returncode == 2, (args, bad.stderr)
        lines = bad.stderr.strip().splitlines()
        assert len(lines) == 1 and needle in lines[0], (args, bad.stderr)


@pytest.fixture
def plant(ctx: Any) -> Iterator[Any]:
    """A real plant node on a private context (spun by the test). No other node runs,
    so sim time stands still at 0 (its start waits for a current PI): the push is read
    and stamped from the plant's /diagnostics."""
    from twipr_bringup.graph import DEFAULT_PARAMS_FILE
    from twipr_sim.plant_node import PlantNode

    node = PlantNode(context=ctx, cli_args=["--ros-args", "--params-file",
                                            str(DEFAULT_PARAMS_FILE)])
    yield node
    node.destroy_node()


@pytest.mark.ros
def test_twipr_push_is_acknowledged_by_the_plant(plant: Any, ctx: Any) -> None:
    """As a user runs it (its own process), while sim time stands still; then the same
    client in this process gets the plant's reason for a force it rejects."""
    from twipr_bringup.tools.push import PushClient, PushRejectedError

    client = PushClient(ctx)
    client.executor.add_node(plant)  # one executor spins the plant and the client
    try:
        proc = subprocess.Popen([sys.executable, "-m", "twipr_bringup.tools.push", "2.5",
                                 "0.2", "--timeout", "30"], stdout=subprocess.PIPE,
                                stderr=subprocess.PIPE, text=True)
        end = time.monotonic() + 120.0
        while proc.poll() is None and time.monotonic() < end:
            client.executor.spin_once(timeout_sec=0.05)
        out, err = proc.communicate(timeout=10)
        assert proc.returncode == 0, err
        assert "2.5 N from t = 0.0025 s to 0.2025 s" in out and "accepted" in out
        assert plant.stepper.pushes == [(2_500_000, 2.5), (202_500_000, 0.0)]  # queued, stamped
        with pytest.raises(PushRejectedError, match="max_disturbance_force"):
            client.push(500.0, 0.1, timeout=30.0)
    finally:
        client.executor.remove_node(plant)
        client.destroy()


@pytest.mark.ros
def test_twipr_push_without_a_plant_exits_3() -> None:
    from twipr_bringup.tools.push import main

    out = subprocess.run([sys.executable, "-m", "twipr_bringup.tools.push", "1.0",
                          "--timeout", "0.5"], capture_output=True, text=True, timeout=120)
    assert out.returncode == 3 and "no plant" in out.stderr, out.stderr
    lines = out.stderr.strip().splitlines()  # what it waits for, at once; then why it gave up
    assert len(lines) == 2 and lines[0].startswith("twipr-push: waiting up to 0.5 s"), lines
    assert run_main(main, "1.0", "-0.1").returncode == 2  # argparse: not a duration
