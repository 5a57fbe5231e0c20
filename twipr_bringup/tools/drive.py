"""`twipr-drive VX WZ [DURATION_S]`: drive the robot by velocity for a while (for scripts).

Publishes geometry_msgs/Twist on /cmd_vel (linear.x = VX [m/s], angular.z = WZ [rad/s])
at `--rate` Hz of wall time for DURATION_S wall seconds (default 1 s), then stops
publishing: the LQR brings the robot to a balanced stop `cmd_vel.timeout` after the last
command, as diff_drive_controller does. It waits (at most --timeout) for the LQR's
/cmd_vel subscription first, and prints the LQR's `mode` status as it changes (clipping
to the motors' envelope, the timeout). Exit 0; 2 on bad input or if the LQR rejected
the command (out of range, fallen); 3 if no LQR subscribes.

`DriveClient` is the shared piece: `twipr-teleop` drives through it too.
"""

from __future__ import annotations

import math
import sys
import time
from collections.abc import Sequence
from typing import Any

import rclpy
from rclpy.context import Context
from rclpy.utilities import remove_ros_args

from twipr_msgs_py.cli import OneLineParser, finite, positive, quiet_cli
from twipr_msgs_py.errors import TwiprError
from twipr_msgs_py.node import make_executor
from twipr_msgs_py.topics import CMD_VEL, DIAGNOSTICS, LQR

__all__ = ["DriveClient", "DriveError", "main"]

EXIT_REJECTED = 2
EXIT_NO_LQR = 3
MODE_STATUS = f"{LQR}: mode"
FALL_STATUS = f"{LQR}: fall"
INPUTS_STATUS = f"{LQR}: inputs"


class DriveError(TwiprError, RuntimeError):
    """No LQR subscribes /cmd_vel in time."""


class DriveClient:
    """A small rclpy node that publishes /cmd_vel and follows the LQR's verdicts.

    mode, fall: the newest `twipr_lqr: mode` and `twipr_lqr: fall` messages; rejected:
    the LQR's count of rejected /cmd_vel messages (from its `inputs` status).
    """

    def __init__(self, context: Context | None = None, name: str = "twipr_drive") -> None:
        self.node = rclpy.create_node(name, context=context, start_parameter_services=False)
        self.executor = make_executor("events", context=context)
        self.executor.add_node(self.node)
        self.pub = self.node.create_publisher(CMD_VEL.msg_class, CMD_VEL.name, CMD_VEL.qos())
        self.mode = ""
        self.fall = ""
        self.rejected = 0
        self.reason = ""
        self.node.create_subscription(DIAGNOSTICS.msg_class, DIAGNOSTICS.name,
                                      self._on_diagnostics, DIAGNOSTICS.qos())

    def _on_diagnostics(self, msg: Any) -> None:
        for st in msg.status:
            if st.name == MODE_STATUS:
                self.mode = st.message
            elif st.name == FALL_STATUS:
                self.fall = st.message
            elif st.name == INPUTS_STATUS:
                values = {kv.key: kv.value for kv in st.values}
                try:
                    self.rejected = int(values.get(f"{CMD_VEL.name} rejected", 0))
                except ValueError:
                    continue
                if self.rejected:
                    self.reason = next((part for part in st.message.split("; ")
                                        if f"on {CMD_VEL.name}" in part), st.message)

    def spin_for(self, seconds: float) -> None:
        """Handle what arrives for `seconds` of wall time."""
        end = time.monotonic() + seconds
        while (left := end - time.monotonic()) > 0.0:
            self.executor.spin_once(timeout_sec=min(left, 0.02))

    def wait_for_lqr(self, timeout: float) -> None:
        """Block until the LQR subscribes /cmd_vel (DriveError after `timeout` [s])."""
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            names = {i.node_name for i in self.node.get_subscriptions_info_by_topic(
                CMD_VEL.name)}
            if LQR in names:
                return
            self.executor.spin_once(timeout_sec=0.05)
        raise DriveError(f"no {LQR} subscribed {CMD_VEL.name} within {timeout:g} s (is "
                         "twipr-bringup running on this ROS_DOMAIN_ID?)")

    def send(self, v: float, w: float) -> None:
        """Publish one command (v [m/s], ω [rad/s])."""
        msg = CMD_VEL.msg_class()
        msg.linear.x = float(v)
        msg.angular.z = float(w)
        self.pub.publish(msg)

    def close(self) -> None:
        self.executor.shutdown()
        self.node.destroy_node()


def build_parser() -> OneLineParser:
    p = OneLineParser(prog="twipr-drive", description=(
        "Drive the robot by velocity: /cmd_vel at --rate Hz for DURATION_S seconds, then "
        "silence (the robot stops after cmd_vel.timeout)."))
    p.add_argument("vx", type=finite, metavar="VX", help="forward speed [m/s]")
    p.add_argument("wz", type=finite, metavar="WZ", help="yaw rate [rad/s]")
    p.add_argument("duration", type=positive, nargs="?", default=1.0, metavar="DURATION_S",
                   help="how long to send [s] of wall time (default 1)")
    p.add_argument("--rate", type=positive, default=10.0, help="commands per second (10)")
    p.add_argument("--timeout", type=positive, default=10.0,
                   help="wait at most this long for the LQR [s] (default 10)")
    return p


@quiet_cli
def main(argv: Sequence[str] | None = None) -> int:
    """Console script twipr-drive."""
    args = build_parser().parse_args(remove_ros_args(list(sys.argv[1:] if argv is None
                                                         else argv)))
    rclpy.init()
    client = DriveClient()
    try:
        print(f"twipr-drive: waiting for {LQR} on {CMD_VEL.name} ...", flush=True)
        client.wait_for_lqr(args.timeout)
        period = 1.0 / args.rate
        n = max(1, math.ceil(args.duration * args.rate))
        said = ""
        for _ in range(n):
            client.send(args.vx, args.wz)
            client.spin_for(period)
            if client.mode and client.mode != said:
                said = client.mode
                print(f"twipr-drive: {LQR}: {said}", flush=True)
            if client.rejected:
                print(f"twipr-drive: command rejected by {LQR}: {client.reason or 'see its log'}",
                      flush=True)
                return EXIT_REJECTED
        print(f"twipr-drive: sent {n} commands; the robot stops after the LQR's timeout",
              flush=True)
        return 0
    except DriveError as exc:
        print(f"twipr-drive: error: {exc}", file=sys.stderr)
        return EXIT_NO_LQR
    finally:
        client.close()
        rclpy.try_shutdown()


if __name__ == "__main__":
    raise SystemExit(main())
