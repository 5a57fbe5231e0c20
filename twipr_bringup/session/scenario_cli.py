"""`twipr-scenario`: run a scenario file and check its outcome.

    twipr-scenario FILE|NAME [--runs N] [--graph [--composed]] [--out DIR] [--json]
                   [--processes P]

ROS-free by default (`twipr_bringup.offline.scenario_run.run_scenario`, streamed through
`twipr_bringup.offline.sweep`); with `--graph` through the real node graph
(`twipr_bringup.session.scenario_graph`, one bag per run; only then is ROS imported).
`--runs N` turns it into a Monte Carlo batch over the scenario's `spread` block.
Exit 0 if every run meets `expect`, 1 if one does not, 2 on a bad file or option (one
line naming the file, the key and the reason), 130 interrupted. Format reference:
docs/scenarios.md.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from twipr_bringup.metrics import PAPER_BAR
from twipr_bringup.offline.cluster import ClusterError
from twipr_bringup.offline.scenario import (
    EXIT_FAIL,
    EXIT_INTERRUPTED,
    EXIT_OK,
    EXIT_USAGE,
    MAX_RUNS,
    Scenario,
    ScenarioError,
    _one_line,
    load_scenario,
    shipped_scenarios,
)
from twipr_bringup.offline.scenario_run import (
    _clean,
    format_run,
    summarize,
    summary_table,
    sweep_figure,
)
from twipr_bringup.offline.sweep import STREAM_FILE, SweepError, run_sweep
from twipr_bringup.progress import CountProgress, progress_bar, write_line
from twipr_msgs_py.cli import OneLineParser, integer_in, quiet_cli

__all__ = ["build_parser", "main"]


_runs = integer_in(1, MAX_RUNS)


def build_parser() -> argparse.ArgumentParser:
    p = OneLineParser(prog="twipr-scenario", description=(
        "Run a scenario file (goals, pushes, parameter overrides, seeds, PI designs, "
        "expected outcome) and check the outcome; --runs N makes it a Monte Carlo batch."))
    p.add_argument("scenario", metavar="FILE",
                   help="scenario YAML, or the name of a shipped one (--list)")
    p.add_argument("--runs", type=_runs, default=None, metavar="N",
                   help="Monte Carlo: N runs per design over the scenario's spread block "
                        "(noise seed = first seed + i)")
    p.add_argument("--graph", action="store_true",
                   help="run through the real node graph (twipr-bringup --record), one bag "
                        "per run under --out")
    p.add_argument("--composed", action="store_true",
                   help="with --graph: all nodes in one process (faster in lockstep)")
    p.add_argument("--out", type=Path, default=None, metavar="DIR",
                   help="write results.json (and, for --runs, runs.jsonl as the runs "
                        "finish, summary.md, sweep.png and sweep_report.html) here; "
                        "--graph's bags too. Without --out a ROS-free run writes nothing; "
                        "--graph writes to runs/scenario-NAME-TIME")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", dest="sets",
                   help="override one parameter on top of the scenario's set: dotted key, "
                        "YAML value (repeatable), e.g. --set robot.payload_mass=0.25")
    p.add_argument("--processes", type=_runs, default=None, metavar="P",
                   help="worker processes of the batch runner (default: one per core)")
    p.add_argument("--cluster", default=None, metavar="ADDRESS",
                   help="run on a Dask cluster: the scheduler's address, e.g. "
                        "tcp://host:8786 (docs/sweeps.md); the results are the local ones")
    p.add_argument("--resume", action="store_true",
                   help="continue the interrupted sweep in --out DIR (its runs.jsonl): "
                        "only the runs it lacks are run")
    return p


def _list_lines() -> list[str]:
    out = []
    for f in shipped_scenarios():
        try:
            sc = load_scenario(f)
            out.append(f"{f.stem:<22} {sc.description.splitlines()[0] if sc.description else ''}")
        except ScenarioError as exc:
            out.append(f"{f.stem:<22} (invalid: {exc})")
    return out


def _sweep(sc: Scenario, args: argparse.Namespace) -> Any:
    """The ROS-free runs of the command line, streamed to --out DIR/runs.jsonl, with a
    progress bar (a terminal only, not under --json)."""
    total = len(sc.plan(args.runs))
    with progress_bar(total, sc.name, unit="run", quiet=args.json or total < 2) as bar:
        def on_row(row: Mapping[str, Any], done: int, total: int) -> None:
            bar.update(done - bar.n)

        return run_sweep(sc, args.runs, out_file=None if args.out is None
                         else args.out / STREAM_FILE, resume=args.resume,
                         cluster=args.cluster, processes=args.processes, on_row=on_row)


@quiet_cli
def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of `twipr-scenario`; returns the exit status (0 met, 1 not, 2 bad,
    130 interrupted)."""
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv in (["--list"], ["list"]):
        print("\n".join(_list_lines()))
        return EXIT_OK
    args = build_parser().parse_args(argv)
    usage = None
    if args.graph and args.runs is not None:
        usage = "--graph runs the scenario's own seeds; --runs is ROS-free only"
    elif args.graph and (args.cluster or args.resume):
        usage = "--cluster and --resume are for ROS-free runs, not --graph"
    elif args.resume and args.out is None:
        usage = "--resume needs the --out DIR of the sweep to continue"
    if usage is not None:
        sys.stderr.write(f"twipr-scenario: error: {usage}\n")
        return EXIT_USAGE
    sweep = None
    try:
        sc = load_scenario(args.scenario, args.sets)
        if args.graph:
            out = args.out or Path("runs") / f"scenario-{sc.name}-{time.strftime('%Y%m%d-%H%M%S')}"
            bar = CountProgress(f"{sc.name} (graph)", unit="run", quiet=args.json)
            try:
                from twipr_bringup.session.scenario_graph import run_graph  # needs ROS

                results = run_graph(sc, out, composed=args.composed, progress=bar,
                                    say=lambda t: write_line(f"[twipr-scenario] {t}"))
            finally:
                bar.done()
        else:
            out = args.out
            sweep = _sweep(sc, args)
            results = sweep.results
    except (ScenarioError, SweepError, ClusterError) as exc:
        sys.stderr.write(f"twipr-scenario: error: {_one_line(exc)}\n")
        return EXIT_USAGE
    except (ValueError, TypeError) as exc:  # e.g. a goal the reference rejects
        sys.stderr.write(f"twipr-scenario: error: {args.scenario}: {_one_line(exc)}\n")
        return EXIT_USAGE
    except KeyboardInterrupt:
        sys.stderr.write("twipr-scenario: interrupted before the runs started; nothing new "
                         "was written\n")
        return EXIT_INTERRUPTED
    if sweep is not None and not sweep.complete:
        where = (f"; the {len(sweep.rows)} finished runs are in {out / STREAM_FILE}, continue "
                 f"with the same command and --resume" if out is not None else
                 " (nothing kept: give --out DIR to keep finished runs and --resume)")
        sys.stderr.write(f"twipr-scenario: {sc.name}: interrupted after {len(sweep.rows)} of "
                         f"{sweep.total} runs, no result{where}\n")
        return EXIT_INTERRUPTED
    summary = summarize(results)
    n_met = sum(r.met for r in results)
    report = {"scenario": sc.to_dict(), "mode": "graph" if args.graph else "runner",
              "runs": [r.to_dict() for r in results], "summary": summary,
              "met": n_met == len(results), "bar": PAPER_BAR.__dict__}
    report = _clean(report)
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
        (out / "results.json").write_text(json.dumps(report, indent=1, allow_nan=False) + "\n",
                                          encoding="utf-8")
        if args.runs is not None:
            (out / "summary.md").write_text(summary_table(summary) + "\n", encoding="utf-8")
            sweep_figure(sc, results, out / "sweep.png")
            if sweep is not None:
                from twipr_bringup.offline.sweep_report import write_sweep_report  # matplotlib

                write_sweep_report(sc, sweep.rows, out, sweep.total)
    if args.json:
        print(json.dumps(report, allow_nan=False))
    else:
        if args.runs is None or len(results) <= 20:
            for r in results:
                print(format_run(sc, r))
        else:
            for r in results:
                if not r.met:
                    print(format_run(sc, r))
        if args.runs is not None:
            print(summary_table(summary))
        where = f"; results in {out}" if out is not None else ""
        print(f"twipr-scenario: {sc.name}: {n_met}/{len(results)} runs met the expectation"
              f"{where}")
    return EXIT_OK if n_met == len(results) else EXIT_FAIL


if __name__ == "__main__":
    raise SystemExit(main())
