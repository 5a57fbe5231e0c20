"""The start gate: a child of twipr-bringup joins the ROS domain only on bringup's word
(no rclpy here).

Bringup starts its children while it still looks whether another graph runs on the
domain. Each child imports what it needs meanwhile and blocks before `rclpy.init`, so
the look and the imports overlap, and a refused start never touches the domain.
"""

from __future__ import annotations

import os
import sys

START_GATE = "TWIPR_START_GATE"  # environment: "stdin" = wait for GO on standard input
GO = b"go\n"  # the one line that lets the child go on


def wait_for_start() -> None:
    """Block until twipr-bringup lets this process join the domain (`START_GATE` set:
    one line GO on stdin). Any other line or end of file (bringup refused to start the
    graph, or died) ends the process quietly with exit code 0. A process started any
    other way does not wait."""
    if os.environ.pop(START_GATE, "") != "stdin":
        return
    if sys.stdin is None or sys.stdin.buffer.readline() != GO:
        raise SystemExit(0)
