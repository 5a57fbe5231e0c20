"""`./run demo`: the paper's 1 m move through the full ROS 2 node graph, end to end.

1. `twipr-bringup --clock lockstep --wait-for-goal [--record runs/demo-<time>]`: every
   node in its own process, simulated time held at 0 until the goal arrives;
2. the 1 m goal straight ahead on /goal_pose (delivery acknowledged by /plan);
3. wait for arrival (2 cm, 2°) plus `--settle` seconds of simulated time;
4. print the Sec. 5 figures from /ground_truth/odom (`metrics.run_metrics`) and from
   /odom (the robot's own estimate);
5. stop the graph with SIGINT (clean shutdown), then run `twipr-review` on the bag.

With `--foxglove` the graph also serves the live view (twipr_bringup.viz): the demo says
how to connect and, on a terminal, waits for Enter before it sends the goal (sim time
stands still until then); without a terminal it goes on at once.

Exit 0 only if the paper's bar (`twipr_bringup.metrics.PAPER_BAR`) is met on the ground
truth and the graph shut down cleanly.
"""

from __future__ import annotations

import math
import os
import subprocess
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from twipr_bringup.graph import configuration_name
from twipr_bringup.metrics import PAPER_BAR, check_bar
from twipr_bringup.session.graph_session import GraphSession
from twipr_bringup.tools.goal import GoalDeliveryError, format_figures
from twipr_bringup.viz.bridge import DEFAULT_HOST, DEFAULT_PORT, LAYOUT_FILE, port_free
from twipr_control.pi_design import DESIGN_NAMES
from twipr_msgs_py.cli import OneLineParser, integer_in, quiet_cli

__all__ = ["main"]




def _say(text: str) -> None:
    print(f"[demo] {text}", flush=True)


def _wait_for_viewer(port: int) -> None:
    """Say how to open the live view; on a terminal, wait for Enter."""
    from importlib.resources import files

    layout = files("twipr_bringup.viz").joinpath(LAYOUT_FILE)
    _say(f"live view: in the Foxglove app, Open connection -> Foxglove WebSocket -> "
         f"ws://localhost:{port}; import the layout {layout}")
    if sys.stdin.isatty():
        _say("press Enter to send the goal (sim time waits for it)")
        sys.stdin.readline()


def _parser() -> OneLineParser:
    p = OneLineParser(prog="twipr-demo", description=__doc__.split("\n")[0])
    p.add_argument("--distance", type=float, default=1.0, help="goal distance ahead [m]")
    p.add_argument("--composed", action="store_true", help="all nodes in one process")
    p.add_argument("--pi", choices=DESIGN_NAMES, default=None,
                   help="current-loop design (default: the params file's)")
    p.add_argument("--seed", type=int, default=None, help="noise seed")
    p.add_argument("--params", type=Path, default=None, help="ROS params file")
    p.add_argument("--runs", type=Path, default=Path("runs"),
                   help="parent folder of the recorded bag (default ./runs)")
    p.add_argument("--no-record", action="store_true", help="do not record a bag")
    p.add_argument("--settle", type=float, default=1.0,
                   help="sim-time seconds to keep running after arrival (default 1)")
    p.add_argument("--foxglove", action="store_true",
                   help="serve the live view to the Foxglove app (twipr-bringup --foxglove)")
    p.add_argument("--foxglove-port", type=integer_in(1, 65535), default=DEFAULT_PORT,
                   metavar="P",
                   help="with --foxglove: TCP port on 127.0.0.1 (default %(default)s)")
    p.add_argument("--timeout", type=float, default=300.0,
                   help="wall-clock seconds to wait for arrival (default 300)")
    return p


@quiet_cli
def main(argv: Sequence[str] | None = None) -> int:
    """Run the demo; exit code 0 only if the paper's bar is met."""
    args = _parser().parse_args(argv)
    from twipr_msgs_py.dds import domain_id_error

    bad_domain = domain_id_error(os.environ)
    if bad_domain:  # before any folder or process
        print(f"twipr-demo: error: {bad_domain}", file=sys.stderr)
        return 2
    if args.foxglove and (busy := port_free(DEFAULT_HOST, args.foxglove_port)):
        print(f"twipr-demo: error: --foxglove: {busy}", file=sys.stderr)
        return 2
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")

    record: Path | None = None
    if not args.no_record:
        record = args.runs / f"demo-{time.strftime('%Y%m%d-%H%M%S')}"
    cmd = ["--clock", "lockstep", "--wait-for-goal"]
    if args.composed:
        cmd.append("--composed")
    if args.pi:
        cmd += ["--pi", args.pi]
    if args.seed is not None:
        cmd += ["--seed", str(args.seed)]
    if args.params is not None:
        cmd += ["--params", str(args.params)]
    if record is not None:
        cmd += ["--record", str(record)]
    if args.foxglove:
        cmd += ["--foxglove", "--foxglove-port", str(args.foxglove_port)]
    session = GraphSession(cmd, name="twipr_demo")
    _say(f"ROS_DOMAIN_ID={os.environ.get('ROS_DOMAIN_ID', '0')}: " + " ".join(session.argv[1:]))
    wall0 = time.monotonic()
    session.start()
    client = session.client
    goal = (args.distance, 0.0, 0.0)
    fails: list[str] = []
    gt: dict[str, Any] | None = None
    try:
        if args.foxglove:
            _wait_for_viewer(args.foxglove_port)
        try:
            ack = client.send(*goal, timeout=120.0)
        except GoalDeliveryError as exc:
            _say(f"FAILED: {exc}")
            return 3
        _say(f"goal {args.distance:.2f} m ahead acknowledged (plan of {ack.plan_poses} "
             f"poses, t_goal = {ack.t_goal:.3f} s sim time)")
        arrival = client.wait_arrival(goal, ack.t_goal, timeout=args.timeout)
        if arrival is None:
            _say(f"not arrived within {args.timeout:.0f} s wall time "
                 f"(sim time {client.latest_sim_time():.2f} s)")
        else:
            end = arrival.t_enter + args.settle
            client.spin_until_sim_time(max(end, ack.t_goal + 4.0), timeout=60.0)
        wall = time.monotonic() - wall0
        sim = client.latest_sim_time()
        gt = client.ground_truth.metrics(goal, ack.t_goal)
        odom = client.odom.metrics(goal, ack.t_goal)
        print()
        print(f"Sec. 5 figures, {args.distance:.2f} m move ({sim:.2f} s sim time; "
              f"{wall:.1f} s wall time including start-up), configuration "
              f"{configuration_name(args.params)}:")
        if gt is not None:
            print(format_figures("ground truth (/ground_truth/odom, run_metrics)", gt))
        if odom is not None:
            print(format_figures("estimate (/odom)", odom))
        print("  paper: ~3.5 s to 1 m, pitch within [-3, 3] deg, yaw within [-0.3, 0.3] deg")
        print(flush=True)
        fails = ["no ground truth received"] if gt is None else check_bar(gt)
    except KeyboardInterrupt:
        _say("interrupted")
        fails = ["interrupted"]
    finally:
        rc = session.stop()
        _say(f"twipr-bringup exited with code {rc}")
        if rc != 0 and not fails:
            fails.append(f"twipr-bringup did not shut down cleanly (exit code {rc})")

    if record is not None:
        _say(f"reviewing the bag in {record}")
        review = subprocess.run([sys.executable, "-m", "twipr_bringup.review.cli", str(record)],
                                check=False)
        if review.returncode != 0:
            _say(f"twipr-review exited with code {review.returncode}")
        _say(f"bag and review report: {record.resolve()}")

    if fails:
        _say("paper's bar NOT met: " + "; ".join(fails))
        return 1
    bar = PAPER_BAR
    _say(f"paper's bar met: reached 1 m within {100 * bar.position_tol_m:g} cm by "
         f"{bar.reach_time_s:g} s, |pitch| <= {bar.pitch_abs_deg:g} deg, |yaw| <= "
         f"{bar.yaw_abs_deg:g} deg" if math.isclose(args.distance, 1.0) else "bar met")
    return 0


if __name__ == "__main__":
    sys.exit(main())
