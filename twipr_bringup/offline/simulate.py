"""`twipr-simulate`: the closed loop without ROS (same cores, same timing as the graph).

    twipr-simulate [--goal X Y [YAW_DEG]] [--pi robust|mo|ga] [--seed N] [--duration S]
                   [--params FILE] [--set KEY=VALUE ...] [--push T_S FORCE_N DURATION_S ...]
                   [--json]

Default: the paper's Sec. 5 move, 1 m straight ahead, robust PI, 5 s. Prints a short
human-readable summary, or with --json one JSON object with the keys of
`twipr_bringup.metrics.METRIC_KEYS` and `PLAN_KEYS` (the band-entry and rest
times beside their floors in the summary). Exit status: 0 when the run ends balanced,
4 when the robot fell (as `twipr-goal --wait`), 2 on bad input with one line on stderr
(no traceback).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections.abc import Sequence

from twipr_bringup.metrics import METRIC_KEYS, PLAN_KEYS
from twipr_control.pi_design import DESIGN_NAMES
from twipr_control.reference import FLOOR_1M_BAND_S, FLOOR_1M_REST_S
from twipr_msgs_py.cli import EXIT_USAGE, OneLineParser, finite, integer_in, quiet_cli

PI_CHOICES = DESIGN_NAMES
EXIT_FALLEN = 4  # the robot fell during the run (twipr-goal --wait's code for it)


def _duration(text: str) -> float:
    v = finite(text)
    if v <= 0.0:
        raise argparse.ArgumentTypeError(f"must be positive [s], got {text!r}")
    if v > 3600.0:
        raise argparse.ArgumentTypeError(f"must be at most 3600 s, got {text!r}")
    return v


_seed = integer_in(0)


def build_parser() -> argparse.ArgumentParser:
    p = OneLineParser(prog="twipr-simulate", description=(
        "Simulate the TWIPR closed loop (nonlinear plant, sensor noise, Kalman filter and "
        "odometry, LQR with reference, two current PIs) without ROS and print the metrics."))
    p.add_argument("--goal", nargs="+", type=finite, metavar="V", default=(1.0, 0.0, 0.0),
                   help="goal in the odom frame: X [m] Y [m] [YAW_DEG], the yaw optional "
                   "(0) as in twipr-goal (default 1 0 0)")
    p.add_argument("--pi", choices=PI_CHOICES, default="robust",
                   help="current-loop PI design: robust (paper), mo, ga (default robust)")
    p.add_argument("--seed", type=_seed, default=None,
                   help="master seed of the sensor noise (default: the params file's seed)")
    p.add_argument("--duration", type=_duration, default=5.0,
                   help="simulated time [s] (default 5)")
    p.add_argument("--params", metavar="FILE", default=None,
                   help="ROS params YAML (default: twipr_bringup/config/twipr.yaml)")
    p.add_argument("--push", nargs=3, type=finite, action="append", default=[],
                   metavar=("T_S", "FORCE_N", "DURATION_S"),
                   help="push the body along its heading with FORCE_N [N] during the plant "
                   "steps starting in [T_S, T_S + DURATION_S) [s] (repeatable, no overlap)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override one parameter of the params file, dotted key, YAML value "
                   "(e.g. robot.payload_mass=0.25; repeatable)")
    p.add_argument("--json", action="store_true", help="print one JSON object of the metrics")
    return p


def _secs(v: float | None) -> str:
    return "none" if v is None else f"{v:.3f} s"


def _summary(m: dict, goal: Sequence[float], pi: str, duration: float, rtf: float,
             configuration: str, events: Sequence[tuple[float, str]]) -> str:
    reach = m["reach_time_s"]
    reach_s = f"{reach:.3f} s" if reach is not None else "not reached"
    stops = [f"{t:.3f} s: {what}" for t, what in events]
    return "\n".join([
        f"twipr-simulate: goal X={goal[0]:.3f} m Y={goal[1]:.3f} m yaw={goal[2]:.1f} deg, "
        f"{pi} PI, {duration:g} s simulated ({rtf:.1f}x real time)",
        f"  configuration:         {configuration}",
        f"  reached (2 cm, 2 deg):  {reach_s}  (band entry; 1 m LP floor "
        f"{FLOOR_1M_BAND_S:.2f} s)",
        f"  plan at rest at goal:  {_secs(m['rest_time_s'])}  (1 m LP floor "
        f"{FLOOR_1M_REST_S:.2f} s)",
        f"  final position error:  {m['final_position_error_m'] * 100:.2f} cm",
        f"  final yaw error:       {m['final_yaw_error_deg']:.3f} deg",
        f"  pitch range:           [{m['pitch_min_deg']:.2f}, {m['pitch_max_deg']:.2f}] deg "
        "from the floor",
        f"  pitch from gravity:    [{m['pitch_gravity_min_deg']:.2f}, "
        f"{m['pitch_gravity_max_deg']:.2f}] deg",
        f"  yaw range:             [{m['yaw_min_deg']:.3f}, {m['yaw_max_deg']:.3f}] deg",
        f"  fallen:                {'yes' if m['fallen'] else 'no'}",
        f"  balance first:         {'; '.join(stops) if stops else 'never needed'}",
    ])


@quiet_cli
def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the `twipr-simulate` console script; returns the exit status."""
    parser = build_parser()
    args = parser.parse_args(argv)
    if len(args.goal) not in (2, 3):
        parser.error(f"argument --goal: expected X Y [YAW_DEG], got {len(args.goal)} values")
    args.goal = (*args.goal, 0.0)[:3]
    import time

    from twipr_bringup.graph import DEFAULT_PARAMS_FILE, configuration_name
    from twipr_bringup.offline.runner import ClosedLoop
    from twipr_msgs_py.params.file import read_params_file
    from twipr_msgs_py.params.overrides import apply_sets
    from twipr_sim.params import params_from_mapping
    from twipr_sim.plant import check_pushes

    try:
        pushes = check_pushes(args.push)
    except ValueError as exc:
        sys.stderr.write(f"twipr-simulate: error: --push: {exc}\n")
        return EXIT_USAGE
    try:
        cfg = apply_sets(read_params_file(args.params or DEFAULT_PARAMS_FILE), args.set)
        loop = ClosedLoop(params_from_mapping(cfg), pi=args.pi, seed=args.seed, config=cfg)
    except (ValueError, OSError) as exc:
        sys.stderr.write(f"twipr-simulate: error: {exc}\n".replace("\n", " ").rstrip() + "\n")
        return EXIT_USAGE
    gx, gy, gyaw_deg = args.goal
    goal = (gx, gy, math.radians(gyaw_deg))
    try:
        t0 = time.perf_counter()
        log = loop.run(goal=goal, duration=args.duration, pushes=pushes)
        wall = time.perf_counter() - t0
    except ValueError as exc:  # e.g. a goal the reference generator rejects
        sys.stderr.write(f"twipr-simulate: error: {exc}\n".replace("\n", " ").rstrip() + "\n")
        return EXIT_USAGE
    m = log.metrics()
    configuration = configuration_name(args.params)
    if args.json:
        print(json.dumps({**{k: m[k] for k in (*METRIC_KEYS, *PLAN_KEYS)},
                          "configuration": configuration,
                          "balance_events": [list(e) for e in loop.events]}))
    else:
        print(_summary(m, args.goal, args.pi, args.duration, args.duration / max(wall, 1e-9),
                       configuration, loop.events))
    if m["fallen"]:
        print("twipr-simulate: the robot fell", file=sys.stderr)
        return EXIT_FALLEN
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
