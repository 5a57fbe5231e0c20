"""Sweeps: the runs of a scenario streamed to a JSON-lines file, resumable, local or on Dask.

    from twipr_bringup.offline.sweep import run_sweep
    sweep = run_sweep(load_scenario("monte_carlo_1m"), runs=500, out_file=Path("mc/runs.jsonl"),
                      cluster="tcp://127.0.0.1:8786")      # None = local processes
    sweep.complete, sweep.results                          # RunResult per run, plan order

The runs are `Scenario.plan(runs)`, each one `Scenario.run_spec` run by the batch runner
(`twipr_bringup.offline.batch`): in local processes, or as one task per run on a Dask
`distributed` cluster (`cluster` = the scheduler's address). A run is deterministic, so
both give the same rows, run for run. Each finished run is appended at once to the
stream file as one JSON line (the first line is the sweep's header: the scenario, the
number of runs and a digest of the plan):

    {"i": 7, "pi": "robust", "seed": 7, "draw": {...}, "metrics": {...}, "met": true,
     "failures": []}

`resume=True` reads the file, keeps every complete row of the same sweep (a last line
cut short by a kill is dropped) and runs only the rest. Rows are keyed by the run's index
in the plan, so none appears twice: a run that a dying Dask worker did not finish is
redone by the scheduler on another worker, and a result arriving for a run already
written is ignored. Ctrl-C stops the sweep after the rows written so far
(`Sweep.complete` False).

Errors (one line): `SweepError`, a stream file of another sweep, a file that exists
without resume; `twipr_bringup.offline.cluster.ClusterError`, an unreachable scheduler,
no workers.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from twipr_bringup.offline.batch import RunSpec, iter_batch
from twipr_bringup.offline.cluster import CLUSTER_TIMEOUT, cluster_results
from twipr_bringup.offline.scenario import Scenario
from twipr_bringup.offline.scenario_run import RunResult, _clean
from twipr_msgs_py.errors import TwiprError

__all__ = ["STREAM_FILE", "Sweep", "SweepError", "read_stream", "run_sweep"]

STREAM_FILE = "runs.jsonl"  # the stream's name in a sweep's --out directory
FORMAT = 1  # the stream's format version (its header says it)


class SweepError(TwiprError, ValueError):
    """A sweep that cannot start or go on: one line saying why."""


@dataclass
class Sweep:
    """A sweep's outcome: the rows written (plan order), and whether every run is in."""

    header: dict[str, Any]
    rows: list[dict[str, Any]]
    total: int
    resumed: int = 0  # rows taken from the file at the start
    interrupted: bool = False

    @property
    def complete(self) -> bool:
        return len(self.rows) == self.total

    @property
    def results(self) -> list[RunResult]:
        return [RunResult(r["pi"], r["seed"], dict(r["draw"]), dict(r["metrics"]),
                          list(r["failures"])) for r in self.rows]


def sweep_header(sc: Scenario, runs: int | None,
                 plan: Sequence[tuple[str, int, Mapping[str, float]]]) -> dict[str, Any]:
    """The stream's first line: what the sweep is; `digest` identifies it on resume."""
    scenario = {k: v for k, v in sc.to_dict().items() if k != "file"}
    body = json.dumps({"scenario": scenario, "runs": runs,
                       "plan": [[d, s, dict(w)] for d, s, w in plan]}, sort_keys=True)
    return {"twipr_sweep": FORMAT, "scenario": sc.name, "file": str(sc.path), "runs": runs,
            "total": len(plan), "digest": hashlib.sha256(body.encode()).hexdigest()}


def read_stream(path: Path) -> tuple[dict[str, Any], list[dict[str, Any]], int]:
    """(header, complete rows, byte length of the complete lines) of a stream file.

    A last line without its newline (a process killed while writing it) is left out;
    any other line that is not a JSON object raises SweepError.
    """
    data = path.read_bytes()
    end = data.rfind(b"\n") + 1
    lines = data[:end].splitlines()
    if not lines:
        raise SweepError(f"{path}: empty sweep file (no header line)")
    parsed = []
    for n, line in enumerate(lines, start=1):
        try:
            obj = json.loads(line)
        except ValueError:
            raise SweepError(f"{path}: line {n} is not JSON") from None
        if not isinstance(obj, dict):
            raise SweepError(f"{path}: line {n} is not a JSON object")
        parsed.append(obj)
    header = parsed[0]
    if header.get("twipr_sweep") != FORMAT:
        raise SweepError(f"{path}: not a twipr sweep file (no twipr_sweep: {FORMAT} header)")
    return header, parsed[1:], end


class _Stream:
    """The stream file: rows appended one JSON line each, flushed as they come."""

    def __init__(self, path: Path, header: dict[str, Any], plan: Sequence[Any],
                 resume: bool) -> None:
        self.path = path
        self.done: dict[int, dict[str, Any]] = {}
        if path.exists() and not resume:
            raise SweepError(f"{path} exists: pass --resume to continue that sweep, or "
                             "choose another --out")
        if path.exists():
            old, rows, end = read_stream(path)
            if old.get("digest") != header["digest"]:
                raise SweepError(f"{path} holds another sweep (scenario {old.get('scenario')},"
                                 f" {old.get('runs')} runs, or other settings): resume it with "
                                 "the same scenario, --set and --runs, or choose another --out")
            for row in rows:
                i = row.get("i")
                if not (isinstance(i, int) and 0 <= i < len(plan)
                        and [row.get("pi"), row.get("seed")] == list(plan[i][:2])):
                    raise SweepError(f"{path}: row {row.get('i')!r} does not belong to the "
                                     "plan of this sweep")
                self.done.setdefault(i, row)
            with path.open("r+b") as f:  # drop a half-written last line
                f.truncate(end)
            self.file = path.open("a", encoding="utf-8")
        else:
            path.parent.mkdir(parents=True, exist_ok=True)
            self.file = path.open("w", encoding="utf-8")
            self.write(header)

    def write(self, obj: Mapping[str, Any]) -> None:
        self.file.write(json.dumps(obj, allow_nan=False) + "\n")
        self.file.flush()

    def close(self) -> None:
        self.file.close()


# --------------------------------------------------------------------------- executors


def _local_results(specs: Sequence[RunSpec], processes: int | None,
                   ) -> Iterator[tuple[int, dict[str, Any]]]:
    # the draws were validated by Scenario.run_spec; each worker builds its own loops
    yield from iter_batch(specs, processes=processes, metrics_only=True,  # type: ignore[misc]
                          prebuild=False)


# --------------------------------------------------------------------------- the sweep


def run_sweep(sc: Scenario, runs: int | None = None, *, out_file: Path | None = None,
              resume: bool = False, cluster: str | None = None, processes: int | None = None,
              cluster_timeout: float = CLUSTER_TIMEOUT,
              on_row: Callable[[dict[str, Any], int, int], None] | None = None) -> Sweep:
    """Run the scenario's plan (`Scenario.plan(runs)`), streaming rows to `out_file`.

    resume: continue the sweep `out_file` holds (only the runs it lacks are run);
    cluster: a Dask scheduler address (None = local processes, `processes` of them);
    on_row(row, done, total): after each new row is written. Ctrl-C returns the rows so
    far with `interrupted` set. Raises ScenarioError/SweepError before anything runs.
    """
    plan = sc.plan(runs)
    header = sweep_header(sc, runs, plan)
    stream = _Stream(out_file, header, plan, resume) if out_file is not None else None
    done: dict[int, dict[str, Any]] = dict(stream.done) if stream is not None else {}
    sweep = Sweep(header, [], len(plan), resumed=len(done))
    try:
        todo = [i for i in range(len(plan)) if i not in done]
        specs = [sc.run_spec(*plan[i], where=f"spread (run {i})") for i in todo]
        results = (cluster_results(specs, cluster, cluster_timeout) if cluster is not None
                   else _local_results(specs, processes))
        try:
            for j, metrics in results:
                i = todo[j]
                if i in done:
                    continue  # a run reported twice counts once
                design, seed, draw = plan[i]
                row = _clean({"i": i, "pi": design, "seed": seed, "draw": dict(draw),
                              "metrics": dict(metrics),
                              "met": not (fails := sc.expect.failures(metrics)),
                              "failures": fails})
                done[i] = row
                if stream is not None:
                    stream.write(row)
                if on_row is not None:
                    on_row(row, len(done), len(plan))
        except KeyboardInterrupt:
            sweep.interrupted = True
        finally:
            close = getattr(results, "close", None)
            if close is not None:
                close()
    finally:
        if stream is not None:
            stream.close()
    sweep.rows = [done[i] for i in sorted(done)]
    return sweep


def sweep_rate(n_runs: int, duration: float, cluster: str | None = None,
               processes: int | None = None) -> float:
    """Throughput [runs/s of wall time] of a sweep of `monte_carlo_1m` (one design, runs of
    `duration` [s]), local processes or on the cluster at `cluster` (the bench's figure;
    the spec building is inside the timing, as a user waits for it too)."""
    import dataclasses
    import time

    from twipr_bringup.offline.scenario import load_scenario

    sc = load_scenario("monte_carlo_1m")
    sc = dataclasses.replace(sc, duration=float(duration), designs=sc.designs[:1])
    t0 = time.perf_counter()
    sweep = run_sweep(sc, n_runs, cluster=cluster, processes=processes)
    wall = time.perf_counter() - t0
    if not sweep.complete:
        raise SweepError("the bench's sweep was interrupted")
    return n_runs / wall
