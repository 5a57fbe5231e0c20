"""`twipr-reset`: stand the robot up at rest where it lies and re-arm the controllers.

Calls the plant's std_srvs/Trigger service /twipr/reset (`twipr_msgs_py.topics.
RESET_SERVICE`). At the next step boundary the plant stands the robot up, publishes
/twipr/reset_event and waits for every node's acknowledgement on /twipr/reset_ack before
it steps on (docs/safety.md); the estimator, the LQR and the current loops re-arm at that
same step. The tool waits for the service (bounded by `--timeout`), prints the plant's
answer and exits 0 on success, 1 if the plant refused, 3 if there is no plant on this
ROS_DOMAIN_ID (no service within the timeout) or no answer came.
"""

from __future__ import annotations

import sys
import time
from collections.abc import Sequence

import rclpy
from rclpy.executors import ExternalShutdownException
from rclpy.utilities import remove_ros_args

from twipr_msgs_py.cli import OneLineParser, quiet_cli, say_waiting
from twipr_msgs_py.topics import RESET_SERVICE

__all__ = ["main", "reset"]


def reset(node: object, timeout: float, executor: object = None) -> tuple[int, str]:
    """Call /twipr/reset from `node` (an rclpy Node) within `timeout` [s] of wall time,
    spinning `executor` (None: rclpy's global one, on the default Context).

    Returns
    -------
    (exit code, message) : 0 and the plant's message on success, 1 and its message if it
        refused, 3 and the reason if no service or no answer came in time.
    """
    from std_srvs.srv import Trigger

    client = node.create_client(Trigger, RESET_SERVICE)  # type: ignore[attr-defined]
    deadline = time.monotonic() + timeout
    if not client.wait_for_service(timeout_sec=max(0.0, deadline - time.monotonic())):
        return 3, (f"no {RESET_SERVICE} service within {timeout:g} s (is twipr-bringup "
                   "running on this ROS_DOMAIN_ID?)")
    future = client.call_async(Trigger.Request())
    rclpy.spin_until_future_complete(node, future, executor=executor, timeout_sec=max(
        0.0, deadline - time.monotonic()))
    if not future.done() or future.result() is None:
        return 3, f"no answer from {RESET_SERVICE} within {timeout:g} s"
    answer = future.result()
    return (0 if answer.success else 1), answer.message


def _parser() -> OneLineParser:
    p = OneLineParser(
        prog="twipr-reset",
        description="Stand the robot up at rest where it lies and re-arm the controllers "
                    f"(std_srvs/Trigger {RESET_SERVICE}).")
    p.add_argument("--timeout", type=float, default=10.0, metavar="S",
                   help="wait at most S wall-clock seconds for the service and its "
                        "answer (default 10)")
    return p


@quiet_cli
def main(argv: Sequence[str] | None = None) -> int:
    """Console entry point of `twipr-reset`."""
    ros_argv = list(sys.argv if argv is None else ["twipr-reset", *argv])
    args = _parser().parse_args(remove_ros_args(ros_argv)[1:])
    rclpy.init(args=ros_argv)
    node = None
    try:
        node = rclpy.create_node("twipr_reset", start_parameter_services=False)
        say_waiting("twipr-reset", f"the plant's {RESET_SERVICE} service and its answer",
                    args.timeout)
        code, message = reset(node, args.timeout)
    except (KeyboardInterrupt, ExternalShutdownException):
        return 130
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    if code == 0:
        print(f"twipr-reset: {message or 'reset done'}")
        print("twipr-reset: note: the estimate (/odom) is not re-anchored: it keeps the pose "
              "it had tracked through the fall, which can be centimetres and degrees off the "
              "true pose; twipr-goal --wait warns when it is", file=sys.stderr)
    else:
        print(f"twipr-reset: {'refused: ' if code == 1 else ''}{message}", file=sys.stderr)
    return code


if __name__ == "__main__":
    raise SystemExit(main())
