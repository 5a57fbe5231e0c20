"""One commander per topic, on real nodes (private rclpy Context).

Nodes of a run take /twipr/reset_event only when it carries their run id, and the
current PI its setpoints only from its run's LQR: an event or setpoints of another run
(another graph's, a replayed bag's) are ignored, counted and named at ERROR on
/diagnostics (`<node>: commanders`); the run's own still act. /twipr/ready and
/twipr/reset_ack carry "<node> <run id>". (The plant's voltages, and the whole graph
under a foreign commander, are tests/e2e/test_integrity.py's.)
"""

from __future__ import annotations

import json
from typing import Any

import pytest
from harness import FILE_ARGS, Harness
from rclpy.context import Context

from twipr_msgs_py import convert
from twipr_msgs_py.node import PERIOD_NS
from twipr_msgs_py.topics import (
    CURRENT_SETPOINTS,
    DIAGNOSTICS,
    MOTOR_CURRENTS,
    MOTOR_VOLTAGES,
    READY,
    RESET_ACK,
    RESET_EVENT,
    RUN_CONFIG,
    split_run,
)

pytestmark = pytest.mark.ros

RUN = "0123456789ab"
OTHER = "ba9876543210"


CONFIG = {"clock_mode": "lockstep", "design": "robust", "seed": 0, "run_id": RUN,
          "started_ns": 1}


def _args() -> list[str]:
    return [*FILE_ARGS, "-p", f"run_config:='{json.dumps(CONFIG)}'"]


def _event(stamp_ns: int, frame: str) -> Any:
    msg = RESET_EVENT.msg_class()
    msg.stamp.sec, msg.stamp.nanosec = divmod(stamp_ns, 1_000_000_000)
    msg.frame_id = frame
    return msg


def _commanders(diags: list[Any], node: str) -> Any:
    for arr in reversed(diags):
        for st in arr.status:
            if st.name == f"{node}: commanders":
                return st
    return None


def test_a_reset_event_of_another_run_is_ignored_and_its_sender_named(ctx: Context):
    from twipr_control.lqr_node import LqrNode

    lqr = LqrNode(context=ctx, cli_args=_args())
    h = Harness(ctx, [lqr])
    event, acks, diags = h.pub(RESET_EVENT), h.listen(RESET_ACK), h.listen(DIAGNOSTICS)
    assert h.spin_until(lambda: event.get_subscription_count() > 0)
    event.publish(_event(0, OTHER))  # another graph's plant (or a tool) resets nothing
    gate = lqr.commands.gates[RESET_EVENT.name]
    assert h.spin_until(lambda: gate.ignored == 1)
    assert lqr.reset_hook.last_ns == -1 and acks == []
    st = h.spin_until(lambda: _commanders(diags, "twipr_lqr") is not None
                      and _commanders(diags, "twipr_lqr").level == b"\x02")
    assert st, [s.name for a in diags for s in a.status]
    assert "twipr_test" in _commanders(diags, "twipr_lqr").message  # named: our node
    event.publish(_event(0, RUN))  # the run's own plant: acknowledged, tagged
    assert h.spin_until(lambda: acks != []), gate.ignored
    assert split_run(acks[0].data) == ("twipr_lqr", RUN) and lqr.reset_hook.last_ns == 0
    lqr.destroy_node()


def test_the_current_pi_takes_setpoints_of_its_run_only(ctx: Context):
    from twipr_control.current_pi_node import CurrentPiNode

    pi = CurrentPiNode(context=ctx, cli_args=_args())
    h = Harness(ctx, [pi])
    cur, sp = h.pub(MOTOR_CURRENTS), h.pub(CURRENT_SETPOINTS)
    volts, ready = h.listen(MOTOR_VOLTAGES), h.listen(READY)
    h.pub(RUN_CONFIG).publish(RUN_CONFIG.msg_class(data=json.dumps(CONFIG)))  # "the plant"
    assert h.spin_until(lambda: cur.get_subscription_count() > 0
                        and sp.get_subscription_count() > 0)
    foreign = convert.joint_state(0, convert.WHEEL_JOINTS, effort=[1.5, 1.5])
    foreign.header.frame_id = OTHER
    sp.publish(foreign)
    cur.publish(convert.joint_state(0, convert.WHEEL_JOINTS, effort=[0.0, 0.0]))
    gate = pi.commands.gates[CURRENT_SETPOINTS.name]
    assert h.spin_until(lambda: gate.ignored == 1 and len(volts) == 1)
    # step 1 uses the setpoint of t_0: the foreign one was never taken, 0 A in force
    own = convert.joint_state(0, convert.WHEEL_JOINTS, effort=[0.5, -0.5])
    own.header.frame_id = RUN
    sp.publish(own)
    cur.publish(convert.joint_state(PERIOD_NS, convert.WHEEL_JOINTS, effort=[0.0, 0.0]))
    assert h.spin_until(lambda: len(volts) == 2)
    assert volts[0].effort.tolist() == [0.0, 0.0] and volts[0].header.frame_id == RUN
    left, right = volts[1].effort
    assert left > 0 > right  # the run's own setpoint acts
    assert gate.ignored == 1 and pi._sp_reader.obj.slow_reads == 0  # its fast path
    assert h.spin_until(lambda: ready != [])  # tagged with its run
    assert split_run(ready[-1].data) == ("twipr_current_pi", RUN)
    pi.destroy_node()


def test_the_plant_counts_reset_acks_of_another_run_and_takes_its_own(ctx: Context):
    from twipr_sim.plant_node import PlantNode

    plant = PlantNode(context=ctx, cli_args=_args())
    h = Harness(ctx, [plant])
    ack = h.pub(RESET_ACK)
    assert h.spin_until(lambda: ack.get_subscription_count() > 0)
    plant._reset_hold, plant._reset_waiting = True, {"twipr_lqr"}  # waiting after a reset
    ack.publish(RESET_ACK.msg_class(data=f"twipr_lqr {OTHER}"))  # another graph's LQR
    gate = plant.commands.gates[RESET_ACK.name]
    assert h.spin_until(lambda: gate.ignored == 1)
    assert plant._reset_waiting == {"twipr_lqr"}  # still waited for
    ack.publish(RESET_ACK.msg_class(data=f"twipr_lqr {RUN}"))
    assert h.spin_until(lambda: not plant._reset_hold)
    plant.destroy_node()
