"""Offline review of recorded runs: `twipr-review BAG [BAG ...] [--out DIR] [--json]`.

Reads rosbag2-layout MCAP bags (the folder with metadata.yaml, or the .mcap file), computes
the paper's Sec. 5 figures from the ground truth with the same `run_metrics` the live run
uses, adds current-loop figures (tracking error, step overshoot and T2%, saturation), and
writes PNG figures (paper Fig. 10-20 style) plus one self-contained HTML report.

Time base: every data series uses its header stamps (simulated time, exact integer ns);
the goal's arrival time is the /goal_pose message's log time (the recorder's sim clock
when the goal arrived), because a goal's header stamp is whatever its sender put there.
Times are shown relative to the first ground-truth sample (sim time 0 in a lockstep run).
"""


from __future__ import annotations

import json
import math
import sys
from collections.abc import Sequence
from pathlib import Path

from twipr_bringup.progress import CountProgress
from twipr_bringup.review.current_loop import DEFAULT_STEP_MIN
from twipr_bringup.review.data import ReviewError, _reason
from twipr_bringup.review.report import (
    limits_from_params,
    review_bag,
    text_report,
    write_outputs,
)
from twipr_msgs_py.cli import OneLineParser, quiet_cli


def default_out_dir(bags: Sequence[str]) -> Path:
    """<bag>/review for one bag folder, else ./review-<name>[-vs-<name>...]."""
    if len(bags) == 1 and Path(bags[0]).is_dir():
        return Path(bags[0]) / "review"
    names = []
    for b in bags:
        p = Path(b).resolve()
        if p.is_file() and (p.parent / "metadata.yaml").is_file():
            names.append(p.parent.name)
        else:
            names.append(p.stem if p.suffix == ".mcap" else p.name)
    return Path.cwd() / ("review-" + "-vs-".join(names))[:120]


def _parser() -> OneLineParser:
    ap = OneLineParser(
        prog="twipr-review",
        description="Review recorded runs (rosbag2 MCAP): paper Sec. 5 figures, current-loop "
                    "figures, PNG plots and one self-contained HTML report.")
    ap.add_argument("bags", nargs="+", metavar="BAG",
                    help="bag folder (with metadata.yaml) or .mcap file; several are overlaid")
    ap.add_argument("--out", metavar="DIR",
                    help="output folder (default: BAG/review, or ./review-NAME)")
    ap.add_argument("--json", action="store_true",
                    help="print one JSON object keyed by bag path (keys of twipr-simulate "
                         "--json plus current_loop, estimation, bag)")
    ap.add_argument("--params", metavar="FILE",
                    help="params file for the supply voltage and LQR current limit "
                         "(default: the project's twipr.yaml)")
    ap.add_argument("--step-min", type=float, default=DEFAULT_STEP_MIN, metavar="A",
                    help="smallest setpoint change analysed as a current step [A] "
                         f"(default {DEFAULT_STEP_MIN})")
    ap.add_argument("--no-figures", action="store_true", help="tables/JSON only")
    ap.add_argument("--quiet", action="store_true",
                    help="no progress bar (there is none anyway when stderr is not a terminal "
                         "or with --json)")
    return ap


@quiet_cli


def main(argv: Sequence[str] | None = None) -> int:
    """Console entry point `twipr-review`; exit 0 on success, 2 on bad input."""
    args = _parser().parse_args(argv)
    try:
        if not (args.step_min > 0 and math.isfinite(args.step_min)):
            raise ReviewError(f"--step-min must be a positive number, got {args.step_min}")
        supply, limit = limits_from_params(args.params)
        reviews = []
        for bag in args.bags:
            prog = CountProgress(Path(bag).name or bag, unit="msg",
                                 quiet=args.quiet or args.json)
            try:
                reviews.append(review_bag(bag, supply, limit, args.step_min, prog))
            finally:
                prog.done()
        for r in reviews:
            for w in r.run.info.warnings:
                print(f"twipr-review: warning: {r.run.info.path}: {w}", file=sys.stderr)
        html_path = None
        if not args.no_figures:
            html_path = write_outputs(reviews, Path(args.out) if args.out
                                      else default_out_dir(args.bags))
    except ReviewError as exc:
        print(f"twipr-review: error: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:
        print(f"twipr-review: error: {_reason(exc)}", file=sys.stderr)
        return 2
    if args.json:
        print(json.dumps({r.run.info.path: r.as_json() for r in reviews}, indent=2))
    else:
        for r in reviews:
            print(text_report(r))
        if html_path is not None:
            print(f"report: {html_path}")
    return 0

if __name__ == "__main__":
    sys.exit(main())
