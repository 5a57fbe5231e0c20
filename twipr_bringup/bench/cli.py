"""`twipr-bench [--quick] [--json] [--out FILE]`: the project's speed figures, in one run.

The command line only; what it measures: bench/measure.py and the modules it calls.
Design notes: docs/internals.md (twipr_bringup.bench).
"""

from __future__ import annotations

import json
import os
import signal
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from twipr_bringup.bench.graph_bench import _kill_leftovers
from twipr_bringup.bench.measure import measure_all
from twipr_bringup.bench.modes import FULL, QUICK, _log
from twipr_bringup.bench.report import format_table
from twipr_msgs_py.cli import OneLineParser, quiet_cli

__all__ = ["main"]


def _parser() -> OneLineParser:
    p = OneLineParser(
        prog="twipr-bench",
        description="Measure the speed figures of the TWIPR graph and runner on this "
                    "machine and compare them with the targets (figures only, no asserts).")
    p.add_argument("--quick", action="store_true",
                   help="short runs (about 2 minutes): shorter sim durations, one run per "
                        "layout, fewer batch runs")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--out", type=Path, default=None, metavar="FILE",
                   help="also write the JSON object to FILE")
    return p


_MAIN_PID: list[int] = []


def _on_term(signum: int, _frame: Any) -> None:
    """SIGTERM/SIGHUP in the bench: unwind like Ctrl-C, so every graph gets stopped. In a
    forked child (a multiprocessing worker of the batch figure) the default action: its
    pool stops workers with SIGTERM and deadlocks if one of them raises instead."""
    if not _MAIN_PID or os.getpid() != _MAIN_PID[0]:
        signal.signal(signum, signal.SIG_DFL)
        os.kill(os.getpid(), signum)
        return
    raise KeyboardInterrupt(f"signal {signum}")


@quiet_cli
def main(argv: Sequence[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    _MAIN_PID[:] = [os.getpid()]
    old = {s: signal.signal(s, _on_term) for s in (signal.SIGTERM, signal.SIGHUP)}
    try:
        report = measure_all(QUICK if args.quick else FULL, quiet=args.json)
    except KeyboardInterrupt:
        _kill_leftovers()
        _log("interrupted: every graph the bench started was stopped")
        return 130
    finally:
        for s, h in old.items():
            signal.signal(s, h)
    text = json.dumps(report, indent=2)
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(text + "\n")
    print(text if args.json else format_table(report), flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
