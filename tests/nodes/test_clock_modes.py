"""The plant's clock modes on a private rclpy Context: paced realtime and freerun.

The contracts are about events and bounds, never about the host's speed:

- realtime (paced lockstep): every step still waits for both voltages the latency model
  names (those of its own stamp, or with a current-loop delay of n >= 1 samples those of
  n steps back: pipelined), and sim time is never ahead of the wall clock ×
  real_time_factor since sim time started;
- freerun: steps follow the wall-clock schedule without their voltages, a late voltage
  is held, one older than voltage_timeout counts as 0 V, and the misses are counted.
"""

from __future__ import annotations

import math
import time

import pytest
from harness import FILE_ARGS, Harness
from rclpy.context import Context
from std_msgs.msg import String

from twipr_msgs_py import convert
from twipr_msgs_py.node import PERIOD_NS
from twipr_msgs_py.topics import (
    IMU_RAW,
    JOINT_STATES,
    MOTOR_CURRENTS,
    MOTOR_VOLTAGES,
    PI_PERIOD,
    READY,
)
from twipr_sim.plant import TwiprPlant
from twipr_sim.plant_node import PlantNode

pytestmark = pytest.mark.ros


def start_plant(ctx: Context, *params: str, voltages: tuple[float, float] | None = None
                ) -> tuple[PlantNode, Harness, list, float]:
    """A plant waiting for `twipr_test`, the harness standing in for its consumers.

    Returns the node, the harness, the list the harness fills with (wall [s], stamp [ns])
    of every /motors/currents sample, and the wall time [s] just before sim time was
    allowed to start (a lower bound of the plant's own start). `voltages` are sent for
    step 0 before sim time starts (and have arrived when this returns).
    """
    node = PlantNode(context=ctx, cli_args=[*FILE_ARGS, "-p", "expected_nodes:=[twipr_test]",
                                            *(a for p in params for a in ("-p", p))])
    h = Harness(ctx, [node])
    h.volts = h.pub(MOTOR_VOLTAGES)
    ready = h.pub(READY)
    samples: list[tuple[float, int]] = []

    def on_current(msg) -> None:
        samples.append((time.monotonic(), convert.stamp_to_ns(msg.header.stamp)))
    h.node.create_subscription(MOTOR_CURRENTS.msg_class, MOTOR_CURRENTS.name, on_current,
                               MOTOR_CURRENTS.qos())
    h.also_subscribe(IMU_RAW)
    h.also_subscribe(JOINT_STATES)
    assert h.spin_until(lambda: node.ready_gate.ready)
    if voltages is not None:
        answer(h, 0, *voltages)
        assert h.spin_until(lambda: node.stepper.voltage_stamp == 0)
    t_start = time.monotonic()
    ready.publish(String(data="twipr_test"))
    return node, h, samples, t_start


def answer(h: Harness, stamp_ns: int, v_left: float, v_right: float) -> None:
    h.volts.publish(convert.joint_state(stamp_ns, convert.WHEEL_JOINTS,
                                        effort=[v_left, v_right]))


def _volts(stamp_ns: int) -> tuple[float, float]:
    """The voltages the test's stand-in PI answers the sample of `stamp_ns` with [V]."""
    j = stamp_ns // PERIOD_NS
    return 0.4 * math.sin(0.1 * j), -0.3 * math.cos(0.07 * j)


@pytest.mark.parametrize("delay", [0.5, 1.0, 1.5])
def test_realtime_waits_for_every_step_and_is_never_ahead_of_the_wall(
        ctx: Context, delay: float) -> None:
    """Paced lockstep with the default delay (0.5: each step waits for the answer to its
    own sample) and pipelined (>= 1: for the answer to the sample n steps back)."""
    rtf = 0.5
    node, h, samples, t_start = start_plant(ctx, "clock_mode:=realtime",
                                            f"real_time_factor:={rtf}",
                                            f"robot.current_loop_delay_samples:={delay}")
    answered = 0
    steps = 200  # 50 ms of sim time

    def answer_new() -> bool:
        nonlocal answered
        while answered < len(samples):
            answer(h, samples[answered][1], *_volts(samples[answered][1]))
            answered += 1
        return len(samples) > steps
    assert h.spin_until(answer_new, timeout=60.0)
    node.destroy_node()
    stamps = [s for _w, s in samples]
    # every step waited for its inputs: one sample per step, none skipped or repeated
    assert stamps[: steps + 1] == [k * PERIOD_NS for k in range(steps + 1)]
    # never ahead of the wall: the sample of t_k exists only after the wall time t_k / rtf
    ahead = [(w - t_start, s * 1e-9) for w, s in samples if s * 1e-9 > (w - t_start) * rtf]
    assert not ahead, f"{len(ahead)} samples ahead of the wall, first {ahead[:3]}"
    assert node.plant.steps == node.k and node.misses.count == 0
    # and it stepped on exactly the voltages the delay names (the core run by hand)
    n = int(delay)
    plant = TwiprPlant(node.params)
    for k in range(node.k):
        plant.step(*(_volts((k - n) * PERIOD_NS) if k >= n else (0.0, 0.0)))
    assert tuple(plant.state) == tuple(node.plant.state)


@pytest.mark.parametrize("delay", [0.5, 1.0])
def test_freerun_keeps_the_schedule_holds_late_voltages_then_frees_the_motor(
        ctx: Context, delay: float) -> None:
    """With the delay n + f the voltages of t_0 take over in step n (steps before that
    run on 0 V, not late), are held while younger than the timeout against t_{k−n},
    then the motor is free."""
    rtf = 0.5
    timeout = 0.005  # [s] of sim time a held voltage stays in force
    node, h, samples, t_start = start_plant(ctx, "clock_mode:=freerun",
                                            f"real_time_factor:={rtf}",
                                            f"voltage_timeout:={timeout}",
                                            f"robot.current_loop_delay_samples:={delay}",
                                            voltages=(2.0, -2.0))  # the only ones ever sent
    n = int(delay)
    applied: list[tuple[int, tuple[float, float]]] = []

    def watch() -> bool:
        applied.append((node.plant.steps, node.plant.v_applied))
        return node.k >= 80  # 20 ms of sim time, 4x the timeout
    assert h.spin_until(watch, timeout=60.0)
    node.destroy_node()
    # the plant kept going without inputs, each late step counted
    assert node.misses.count >= node.k - 1 - n and node.misses.total >= node.k
    # held (2 V, -2 V) while younger than the timeout, then a free motor (0 V)
    timeout_steps = round(timeout / PI_PERIOD)
    before = {v for k, v in applied if 1 <= k <= n}
    held = {v for k, v in applied if n + 1 <= k <= timeout_steps + 1 + n}
    freed = {v for k, v in applied if k > timeout_steps + 1 + n}
    assert before <= {(0.0, 0.0)}
    assert held == {(2.0, -2.0)} and freed == {(0.0, 0.0)}, (held, freed)
    ahead = [s for w, s in samples if s * 1e-9 > (w - t_start) * rtf]
    assert not ahead
