"""`twipr-push FORCE_N [DURATION_S]`: push the running robot's body for a while.

WrenchStamped has no duration, so a push travels as two /disturbance messages
(geometry_msgs/WrenchStamped, frame base_link): force.x = FORCE_N stamped t0, then a
zero wrench stamped t0 + DURATION_S (sim time; default 0.1 s). The plant holds each from
its stamp until the next one (docs/plant.md, docs/safety.md).

1. Wait (event driven, at most --timeout wall seconds) until the plant's /disturbance
   subscription has matched; exit 3 with one line if there is no plant.
2. Read sim time: the newest /clock, or (while sim time stands still, e.g. before the
   first goal) the plant's own `sim time [s]` on /diagnostics.
3. t0 = that time + one LQR period (2.5 ms), on the 0.25 ms step grid, so the push is not
   in the past when it arrives; if the graph ran further meanwhile, the plant applies it
   from its next step (and still ends it at t0 + DURATION_S).
4. Send both messages and wait until the plant has acknowledged each of them on
   /diagnostics (`twipr_plant: disturbance`, which echoes the stamp and force); re-send
   what is not acknowledged after a few seconds. Exit 0, or 2 with the plant's reason if
   it rejected a message (e.g. more than max_disturbance_force), 3 on a timeout.

Works in every clock mode: nothing here assumes a rate. DDS stays on the loopback unless
ROS_AUTOMATIC_DISCOVERY_RANGE is set.
"""

from __future__ import annotations

import os
import sys
import time
from collections.abc import Sequence
from typing import Any

import rclpy
from rclpy.context import Context
from rclpy.executors import ExternalShutdownException
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rclpy.utilities import remove_ros_args

from twipr_msgs_py.cli import OneLineParser, finite, positive, quiet_cli, say_waiting
from twipr_msgs_py.convert import ns_to_stamp, stamp_to_ns
from twipr_msgs_py.errors import TwiprError
from twipr_msgs_py.health import OK, WARN
from twipr_msgs_py.node import LQR_PERIOD_NS, PERIOD_NS, make_executor
from twipr_msgs_py.topics import CLOCK, DIAGNOSTICS, DISTURBANCE, PLANT
from twipr_sim.plant_node import disturbance_values

__all__ = ["PushClient", "PushError", "PushRejectedError", "main"]

EXIT_REJECTED = 2
EXIT_NO_PLANT = 3
DISTURBANCE_STATUS = f"{PLANT}: disturbance"
INPUTS_STATUS = f"{PLANT}: inputs"
UNKNOWN_NODE = "_NODE_NAME_UNKNOWN_"  # rmw's name for an endpoint of an unknown node


class PushError(TwiprError, RuntimeError):
    """No plant, no sim time, or no acknowledgement in time."""


class PushRejectedError(TwiprError, ValueError):
    """The plant rejected a /disturbance message at its door (its reason)."""


class PushClient:
    """A small rclpy node that sends pushes to the plant and waits for its verdicts.

    Pass a Context to run it next to other rclpy code (the tests do); without one it uses
    rclpy's default context, which the caller must have initialised.
    """

    def __init__(self, context: Context | None = None, name: str = "twipr_push") -> None:
        self.node = rclpy.create_node(name, context=context, start_parameter_services=False)
        self.executor = make_executor("events", context=context)
        self.executor.add_node(self.node)
        self.pub = self.node.create_publisher(DISTURBANCE.msg_class, DISTURBANCE.name,
                                              DISTURBANCE.qos())
        self.clock_ns = -1  # newest /clock [ns]
        self.plant_sim_ns = -1  # the plant's sim time on /diagnostics [ns]
        self.verdicts: list[tuple[int, str, dict[str, str]]] = []
        # /clock: only the newest matters; best effort, depth 1 (never slows the plant)
        clock_qos = QoSProfile(depth=1, reliability=ReliabilityPolicy.BEST_EFFORT)
        self.node.create_subscription(CLOCK.msg_class, CLOCK.name, self._on_clock, clock_qos)
        self.node.create_subscription(DIAGNOSTICS.msg_class, DIAGNOSTICS.name,
                                      self._on_diagnostics, DIAGNOSTICS.qos())

    def _on_clock(self, msg: Any) -> None:
        self.clock_ns = max(self.clock_ns, stamp_to_ns(msg.clock))

    def _on_diagnostics(self, msg: Any) -> None:
        for st in msg.status:
            level = st.level[0] if isinstance(st.level, bytes) else int(st.level)
            values = {kv.key: kv.value for kv in st.values}
            if st.name == DISTURBANCE_STATUS:
                self.verdicts.append((level, st.message, values))
            elif st.name == INPUTS_STATUS and "sim time [s]" in values:
                try:
                    t = round(float(values["sim time [s]"]) * 1e9)
                except ValueError:
                    continue
                self.plant_sim_ns = max(self.plant_sim_ns, t)

    def _spin_until(self, cond: Any, deadline: float) -> bool:
        while not cond():
            left = deadline - time.monotonic()
            if left <= 0.0:
                return bool(cond())
            self.executor.spin_once(timeout_sec=min(left, 0.05))
        return True

    def plant_matched(self) -> bool:
        """A /disturbance subscription, the plant's or one whose node is not known yet
        (rmw may report endpoints before the node names), is matched with this
        publisher. The plant's verdict on /diagnostics is the real proof of delivery."""
        if self.pub.get_subscription_count() < 1:
            return False
        names = {i.node_name for i in self.node.get_subscriptions_info_by_topic(
            DISTURBANCE.name)}
        return PLANT in names or UNKNOWN_NODE in names

    def wait_for_plant(self, deadline: float) -> None:
        """Block until the plant subscribes /disturbance (PushError at the monotonic
        `deadline` [s])."""
        if not self._spin_until(self.plant_matched, deadline):
            raise PushError(f"no plant subscribed {DISTURBANCE.name} in time (is "
                            "twipr-bringup running on this ROS_DOMAIN_ID?)")

    def sim_time_ns(self, deadline: float) -> int:
        """The newest sim time seen [ns]: /clock, or the plant's /diagnostics."""
        if not self._spin_until(lambda: max(self.clock_ns, self.plant_sim_ns) >= 0, deadline):
            raise PushError("no sim time from the plant (/clock or /diagnostics) in time")
        return max(self.clock_ns, self.plant_sim_ns)

    def _verdict(self, stamp_ns: int, force: float) -> tuple[int, str] | None:
        mine = disturbance_values(stamp_ns, force)
        for level, message, values in self.verdicts:
            if all(values.get(k) == v for k, v in mine.items()):
                return level, message
        return None

    def _message(self, stamp_ns: int, force: float) -> Any:
        msg = DISTURBANCE.msg_class()
        msg.header.stamp = ns_to_stamp(stamp_ns)
        msg.header.frame_id = "base_link"
        msg.wrench.force.x = float(force)
        return msg

    def push(self, force: float, duration: float, timeout: float = 10.0,
             resend_after: float = 2.0) -> tuple[int, int, list[str]]:
        """Push the body with `force` [N] for `duration` [s] of sim time from now.

        Returns (t0 [ns], t0 + duration [ns], the plant's verdict messages). Raises
        PushError (no plant, no sim time, no acknowledgement within `timeout` wall
        seconds) or PushRejectedError (the plant's reason).
        """
        deadline = time.monotonic() + timeout
        self.wait_for_plant(deadline)
        now = self.sim_time_ns(deadline)
        t0 = -(-(now + LQR_PERIOD_NS) // PERIOD_NS) * PERIOD_NS  # on the step grid
        t1 = t0 + round(duration * 1e9)
        pending = [(t0, float(force)), (t1, 0.0)]
        acked: dict[int, str] = {}
        while time.monotonic() < deadline:
            for stamp, f in pending:
                if stamp not in acked:
                    self.pub.publish(self._message(stamp, f))
            resend_at = min(deadline, time.monotonic() + resend_after)
            while time.monotonic() < resend_at:
                self.executor.spin_once(timeout_sec=0.05)
                for stamp, f in pending:
                    v = self._verdict(stamp, f)
                    if v is not None and v[0] >= WARN:
                        raise PushRejectedError(v[1])
                    if v is not None and v[0] == OK:
                        acked[stamp] = v[1]
                if len(acked) == len(pending):
                    return t0, t1, [acked[t0], acked[t1]]
        raise PushError(f"the plant did not acknowledge the push within {timeout:g} s")

    def destroy(self) -> None:
        self.executor.shutdown()
        self.node.destroy_node()


def _parser() -> OneLineParser:
    p = OneLineParser(prog="twipr-push", description=(
        "Push the robot's body along its heading (at its centre of mass) for a while of "
        "sim time, through /disturbance."))
    p.add_argument("force", type=finite, metavar="FORCE_N",
                   help="force [N], positive = forward")
    p.add_argument("duration", type=positive, nargs="?", default=0.1, metavar="DURATION_S",
                   help="how long [s of sim time] (default 0.1)")
    p.add_argument("--timeout", type=positive, default=10.0, metavar="S",
                   help="give up after S wall-clock seconds (default 10)")
    return p


@quiet_cli
def main(argv: Sequence[str] | None = None) -> int:
    """Console entry point of `twipr-push` (Jazzy main() pattern)."""
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    ros_argv = list(sys.argv if argv is None else ["twipr-push", *argv])
    args = _parser().parse_args(remove_ros_args(ros_argv)[1:])
    ctx = Context()
    rclpy.init(args=ros_argv, context=ctx)
    client: PushClient | None = None
    try:
        client = PushClient(ctx)
        say_waiting("twipr-push", f"{PLANT} to acknowledge the push on {DISTURBANCE.name}",
                    args.timeout)
        t0, t1, verdicts = client.push(args.force, args.duration, timeout=args.timeout)
    except PushRejectedError as exc:
        print(f"twipr-push: rejected by the plant: {exc}", file=sys.stderr)
        return EXIT_REJECTED
    except PushError as exc:
        print(f"twipr-push: {exc}", file=sys.stderr)
        return EXIT_NO_PLANT
    except (KeyboardInterrupt, ExternalShutdownException):
        return 130
    finally:
        if client is not None:
            client.destroy()
        ctx.try_shutdown()
    print(f"twipr-push: {args.force:g} N from t = {t0 * 1e-9:.4f} s to {t1 * 1e-9:.4f} s "
          f"sim time, acknowledged by {PLANT} ({verdicts[0]})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
