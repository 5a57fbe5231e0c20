"""What every figure of twipr-bench shares: the modes (how long, how often), the
goal, the ROS_DOMAIN_IDs, the log line.

Design notes: docs/internals.md (twipr_bringup.bench).
"""

from __future__ import annotations

import math
import os
import statistics
import sys
from collections.abc import Sequence
from dataclasses import dataclass

from twipr_bringup.progress import write_line

__all__ = [
    "DOMAIN_RANGE",
    "FULL",
    "GOAL",
    "QUICK",
    "Domains",
    "Mode",
]


GOAL = (1.0, 0.0, 0.0)  # the paper's 1 m move
DOMAIN_RANGE = (120, 200)  # ROS_DOMAIN_IDs the bench picks from when none is set


@dataclass(frozen=True)
class Mode:
    """How long and how often each figure is measured."""

    quick: bool
    graph_sim: float  # [s] sim time per lockstep graph run
    repeats: int  # graph runs per layout (median reported)
    realtime_window: float  # [s] wall window of the realtime run
    runner_sim: float  # [s] sim time of one runner run
    runner_repeats: int  # best of
    batch_runs: int
    batch_sim: float  # [s] per batch run
    baseline_sim: float  # [s] sim time of the solve_ivp baseline
    review_bag_s: float  # [s] length of the bag reviewed (scaled to 60 s if shorter)
    review_run_sim: float  # [s] of a real ClosedLoop run in that bag (the rest repeats)
    skeleton_sim: float  # [s] per skeleton run
    skeleton_all: bool  # all eight variants (else the 2-PI rows and the graph's layout)
    skeleton_repeats: int
    pipelined_run: bool = False  # also one process per node with a 1-sample PI delay


QUICK = Mode(quick=True, graph_sim=2.0, repeats=1, realtime_window=5.0, runner_sim=2.0,
             runner_repeats=1, batch_runs=20, batch_sim=2.0,
             baseline_sim=0.5, review_bag_s=60.0, review_run_sim=5.0, skeleton_sim=1.0,
             skeleton_all=False, skeleton_repeats=1, pipelined_run=False)
FULL = Mode(quick=False, graph_sim=5.0, repeats=3, realtime_window=15.0, runner_sim=5.0,
            runner_repeats=3, batch_runs=200, batch_sim=5.0,
            baseline_sim=2.0, review_bag_s=60.0, review_run_sim=60.0, skeleton_sim=2.0,
            skeleton_all=True, skeleton_repeats=3, pipelined_run=True)


def _log(text: str) -> None:
    write_line(f"[twipr-bench] {text}")  # above the progress bar, if one shows


def _ros_env_defaults() -> None:
    """Discovery on the loopback and the venv's ament index, unless the user set them."""
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    os.environ.setdefault("AMENT_PREFIX_PATH", sys.prefix)


class Domains:
    """ROS_DOMAIN_IDs for the runs: the user's if set, else a fresh one per run."""

    def __init__(self) -> None:
        env = os.environ.get("ROS_DOMAIN_ID", "").strip()
        self.fixed = int(env) if env.isdigit() else None
        lo, hi = DOMAIN_RANGE
        self._next = lo + os.getpid() % (hi - lo)

    def next(self) -> int:
        if self.fixed is not None:
            return self.fixed
        lo, hi = DOMAIN_RANGE
        d = self._next
        self._next = lo + (d + 1 - lo) % (hi - lo)
        return d


def _median(xs: Sequence[float]) -> float:
    good = [x for x in xs if isinstance(x, float) and math.isfinite(x)]
    return statistics.median(good) if good else math.nan
