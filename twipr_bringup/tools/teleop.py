"""`twipr-teleop`: drive the robot from the keyboard in the terminal.

Keys (the arrow keys, or teleop_twist_keyboard's i j k l , layout):

    up / i      faster forward (+STEP m/s)      down / ,    faster backward
    left / j    turn left (+TURN rad/s)         right / l   turn right
    space / k   stop (0, 0)                     q / Ctrl-C  quit (the robot stops)

It publishes geometry_msgs/Twist on /cmd_vel at 10 Hz (`DriveClient`), so the LQR's
command timeout stops the robot when teleop quits or hangs. The screen shows the
command, the LQR's mode (with any clipping to the motors' envelope) and its balance and
fall status from /diagnostics.
"""

from __future__ import annotations

import curses
import sys
import time
from collections.abc import Sequence
from typing import Any

import rclpy
from rclpy.utilities import remove_ros_args

from twipr_bringup.tools.drive import EXIT_NO_LQR, DriveClient, DriveError
from twipr_msgs_py.cli import OneLineParser, positive, quiet_cli

__all__ = ["KEYS", "apply_key", "main"]

KEYS: dict[Any, tuple[float, float] | None] = {
    curses.KEY_UP: (1.0, 0.0), ord("i"): (1.0, 0.0),
    curses.KEY_DOWN: (-1.0, 0.0), ord(","): (-1.0, 0.0),
    curses.KEY_LEFT: (0.0, 1.0), ord("j"): (0.0, 1.0),
    curses.KEY_RIGHT: (0.0, -1.0), ord("l"): (0.0, -1.0),
    ord(" "): None, ord("k"): None,
}
"""Key -> (steps of speed, steps of yaw rate) to add; None: stop."""


def apply_key(key: int, v: float, w: float, step: float, turn: float
              ) -> tuple[float, float]:
    """The command (v [m/s], ω [rad/s]) after `key` (unknown keys change nothing)."""
    if key not in KEYS:
        return v, w
    delta = KEYS[key]
    if delta is None:
        return 0.0, 0.0
    return round(v + delta[0] * step, 6), round(w + delta[1] * turn, 6)


def _screen(win: Any, client: DriveClient, step: float, turn: float) -> None:
    curses.curs_set(0)
    win.nodelay(True)
    v = w = 0.0
    period = 0.1
    next_send = 0.0
    while True:
        key = win.getch()
        if key in (ord("q"), 27):
            break
        if key != -1:
            v, w = apply_key(key, v, w, step, turn)
        now = time.monotonic()
        if now >= next_send:
            client.send(v, w)
            next_send = now + period
        client.spin_for(0.02)
        win.erase()
        win.addstr(0, 0, "twipr-teleop: arrows or i j k l , to drive, space/k stop, q quit")
        win.addstr(2, 0, f"command:  v = {v:+.2f} m/s   w = {w:+.2f} rad/s")
        win.addstr(3, 0, f"LQR mode: {client.mode or '(waiting for /diagnostics)'}"[:200])
        win.addstr(4, 0, f"balance:  {client.fall or '-'}"[:200])
        if client.rejected:
            win.addstr(5, 0, f"rejected: {client.reason}"[:200])
        win.refresh()
    client.send(0.0, 0.0)


@quiet_cli
def main(argv: Sequence[str] | None = None) -> int:
    """Console script twipr-teleop."""
    p = OneLineParser(prog="twipr-teleop", description="Drive the robot from the keyboard "
                      "(velocity commands on /cmd_vel).")
    p.add_argument("--step", type=positive, default=0.05, help="speed step [m/s] (0.05)")
    p.add_argument("--turn", type=positive, default=0.2, help="yaw-rate step [rad/s] (0.2)")
    p.add_argument("--timeout", type=positive, default=10.0,
                   help="wait at most this long for the LQR [s] (default 10)")
    args = p.parse_args(remove_ros_args(list(sys.argv[1:] if argv is None else argv)))
    if not sys.stdin.isatty():
        print("twipr-teleop: error: needs a terminal (use twipr-drive in scripts)",
              file=sys.stderr)
        return 2
    rclpy.init()
    client = DriveClient(name="twipr_teleop")
    try:
        print("twipr-teleop: waiting for the LQR ...", flush=True)
        client.wait_for_lqr(args.timeout)
        curses.wrapper(_screen, client, args.step, args.turn)
        return 0
    except DriveError as exc:
        print(f"twipr-teleop: error: {exc}", file=sys.stderr)
        return EXIT_NO_LQR
    except KeyboardInterrupt:
        client.send(0.0, 0.0)
        return 0
    finally:
        client.close()
        rclpy.try_shutdown()


if __name__ == "__main__":
    raise SystemExit(main())
