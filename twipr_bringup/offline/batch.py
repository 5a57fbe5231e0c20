"""Many ROS-free runs at once (Monte Carlo over seeds, parameter sets, goals).

    from twipr_bringup.offline.batch import RunSpec, run_batch
    logs = run_batch([RunSpec(seed=s) for s in range(200)])            # RunLog each
    for i, row in iter_batch(specs, metrics_only=True): ...             # as they finish
    rows = run_batch(specs, metrics_only=True, cluster="tcp://HOST:8786")  # on Dask
    rows = run_batch([{"seed": s, "pi": "mo"} for s in range(200)], metrics_only=True)

Each spec is run by `ClosedLoop(params, pi, seed, config=config).run(goal, duration,
t_goal)`, so every result is exactly what that single run gives (tests/bringup/test_speed.py).
Runs are spread over worker processes (default: one per available core); loops with the
same params/config/pi are built once per process and only re-seeded. From a process that
runs no thread but its own and OpenBLAS's pools (a command-line run: numpy's and scipy's
imports start those, and they stop themselves before a fork) workers are forked after the
compiled kernel is loaded, so they neither compile nor read the numba cache nor build a
loop; from a process with other threads (rclpy's, a test runner's) they come from a
forkserver instead, since a fork beside running threads can copy a held lock and block
forever.
No rclpy here.
"""

from __future__ import annotations

import json
import multiprocessing as mp
import os
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass, fields
from typing import Any, Literal, overload

from twipr_bringup.offline.runner import ClosedLoop, RunLog, RunnerError
from twipr_sim.params import TwiprParams

__all__ = ["RunSpec", "available_cores", "iter_batch", "run_batch", "specs_for_seeds"]


@dataclass(frozen=True)
class RunSpec:
    """One run of a batch: the `ClosedLoop` arguments and the `run` arguments.

    params None = the default params file's; config None = the default file's other
    sections; pi None = the file's current_pi.design; seed None = params.seed.
    """

    seed: int | None = 0
    pi: str | None = None
    goal: tuple[float, float, float] = (1.0, 0.0, 0.0)
    duration: float = 5.0  # [s] simulated
    t_goal: float = 0.0  # [s]
    params: TwiprParams | None = None
    config: Mapping[str, Any] | None = None
    goals: tuple[tuple[float, tuple[float, float, float]], ...] = ()  # several goals
    # ((t [s], (X, Y, yaw)), ...) instead of goal/t_goal (ClosedLoop.run's goals)
    pushes: tuple[tuple[float, float, float], ...] = ()  # ClosedLoop.run's pushes, if any


def _spec(item: RunSpec | Mapping[str, Any]) -> RunSpec:
    if isinstance(item, RunSpec):
        return item
    if isinstance(item, Mapping):
        known = {f.name for f in fields(RunSpec)}
        unknown = sorted(set(item) - known)
        if unknown:
            raise RunnerError(f"unknown run spec key(s) {unknown}; known: {sorted(known)}")
        return RunSpec(**item)
    raise RunnerError(f"a run spec must be a RunSpec or a mapping, got {type(item).__name__}")


def available_cores() -> int:
    """Cores this process may run on (affinity), at least 1."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not Linux
        return max(1, os.cpu_count() or 1)


class _Runner:
    """Runs specs in one process, building each distinct loop once."""

    def __init__(self, metrics_only: bool) -> None:
        self.metrics_only = metrics_only
        self._loops: dict[str, ClosedLoop] = {}

    def loop(self, spec: RunSpec) -> ClosedLoop:
        key = json.dumps([repr(spec.params), spec.pi, spec.config], sort_keys=True,
                         default=repr)
        base = self._loops.get(key)
        if base is None:
            base = ClosedLoop(spec.params, pi=spec.pi, seed=None, config=spec.config)
            self._loops[key] = base
        return base if spec.seed is None else base.reseeded(spec.seed)

    def __call__(self, spec: RunSpec) -> RunLog | dict[str, Any]:
        extra: dict[str, Any] = {}
        if spec.goals:
            extra["goals"] = spec.goals
        if spec.pushes:
            extra["pushes"] = spec.pushes
        log = self.loop(spec).run(goal=spec.goal, duration=spec.duration, t_goal=spec.t_goal,
                                  **extra)
        return log.metrics() if self.metrics_only else log


# state a forked worker inherits (set just before the pool forks)
_WORK: tuple[list[RunSpec], _Runner] | None = None


def _forked_worker(i: int) -> tuple[int, RunLog | dict[str, Any]]:
    assert _WORK is not None
    specs, runner = _WORK
    return i, runner(specs[i])


# a spawned worker's runners (metrics_only -> _Runner): each distinct loop built once per
# worker process, as a forked worker inherits them
_SPAWNED: dict[bool, _Runner] = {}


def _keep_freed_memory() -> None:
    """A worker's initializer: its malloc keeps the memory the runs free (glibc's mallopt:
    no trimming of the heap's top, no mmap below 32 MiB), so a run's arrays (the 4 kHz
    log, the noise, the tick log: about 3 MB for 5 s) reuse pages already mapped instead
    of faulting in fresh zeroed ones (about 650 page faults per 5 s run, some 5 % of its
    CPU). A no-op where the C library has no mallopt."""
    import ctypes

    try:
        mallopt = ctypes.CDLL(None).mallopt
    except (OSError, AttributeError):
        return
    mallopt.argtypes = (ctypes.c_int, ctypes.c_int)
    mallopt(-1, 256 << 20)  # M_TRIM_THRESHOLD [bytes]
    mallopt(-3, 32 << 20)  # M_MMAP_THRESHOLD [bytes] (glibc's own largest)


def _spawned_worker(args: tuple[int, RunSpec, bool]) -> tuple[int, RunLog | dict[str, Any]]:
    i, spec, metrics_only = args
    runner = _SPAWNED.get(metrics_only)
    if runner is None:
        runner = _SPAWNED[metrics_only] = _Runner(metrics_only)
    return i, runner(spec)


# OpenBLAS's "number of threads" getters, as the builds numpy and scipy ship name them
_BLAS_THREADS = ("openblas_get_num_threads", "openblas_get_num_threads64_",
                 "scipy_openblas_get_num_threads", "scipy_openblas_get_num_threads64_")


def _blas_pool_threads() -> int:
    """Threads the OpenBLAS pools loaded in this process may run beside the calling one
    (each pool: its thread count − 1), 0 if none is found. Each pool shuts itself down
    before a fork (OpenBLAS registers that with pthread_atfork) and starts again on its
    next call, so a fork never copies one of its threads' locks."""
    import ctypes

    try:
        with open("/proc/self/maps") as f:
            libs = {line.split()[-1] for line in f
                    if "openblas" in line.rsplit("/", 1)[-1].lower() and ".so" in line}
    except OSError:
        return 0
    total = 0
    for path in sorted(libs):
        try:
            lib = ctypes.CDLL(path)  # loaded already: the same handle
        except OSError:
            continue
        for name in _BLAS_THREADS:
            get = getattr(lib, name, None)
            if get is not None:
                get.restype = ctypes.c_int
                total += max(int(get()) - 1, 0)
                break
    return total


def _single_threaded() -> bool:
    """True if a fork of this process copies no lock that another thread holds: it runs
    no thread but its own and OpenBLAS's pools (which stop themselves before a fork,
    `_blas_pool_threads`; numpy's and scipy's imports start them), no other Python thread,
    and has not imported rclpy. A process that has used rclpy keeps Fast DDS's native
    threads, and a child forked beside them can block forever on a lock copied in its
    held state."""
    import sys
    import threading

    if "rclpy" in sys.modules or threading.active_count() != 1:
        return False
    try:
        extra = len(os.listdir("/proc/self/task")) - 1
    except OSError:  # no /proc: do not risk it
        return False
    return extra == 0 or extra <= _blas_pool_threads()


def _clean_start() -> str:
    """The start method for workers that must not inherit this process's threads."""
    return "forkserver" if "forkserver" in mp.get_all_start_methods() else "spawn"


def _prepare(specs: Iterable[RunSpec | Mapping[str, Any]], processes: int | None,
             metrics_only: bool, prebuild: bool = True) -> tuple[list[RunSpec], _Runner, int]:
    """The specs checked before any run, the runner and the number of worker processes.

    prebuild: build every spec's loop here (so a bad parameter set fails before any run,
    and forked workers inherit the loops); False: only the first one, the workers build
    theirs (many distinct parameter sets: a sweep whose draws were validated already).
    """
    todo = [_spec(s) for s in specs]
    if processes is not None and (isinstance(processes, bool) or not isinstance(processes, int)
                                  or processes < 1):
        raise RunnerError(f"processes must be a positive integer or None, got {processes!r}")
    n_proc = min(available_cores() if processes is None else processes, max(len(todo), 1))
    runner = _Runner(metrics_only)
    first = runner.loop(todo[0]) if todo else None
    for spec in todo:  # validate all (and build the loops) before any run
        loop = runner.loop(spec) if prebuild else first
        assert loop is not None
        loop._check_goal(spec.goal, float(spec.duration), float(spec.t_goal))
    return todo, runner, n_proc


def iter_batch(specs: Iterable[RunSpec | Mapping[str, Any]], *, processes: int | None = None,
               metrics_only: bool = False, prebuild: bool = True, cluster: str | None = None
               ) -> Iterator[tuple[int, RunLog | dict[str, Any]]]:
    """Run every spec; yields (index into `specs`, result) as each run finishes (in this
    process: in order; in a pool or on a cluster: in the order they finish). Arguments as
    `run_batch`; prebuild False: the workers build the loops (see `_prepare`). Stopping
    the iteration early (an exception in the consumer, `close()`) ends the pool.
    """
    global _WORK
    if cluster is not None:
        from twipr_bringup.offline.cluster import check_address, cluster_results

        check_address(cluster)
        todo, _, _ = _prepare(specs, 1, metrics_only, prebuild)
        yield from cluster_results(todo, cluster, metrics_only=metrics_only)
        return
    todo, runner, n_proc = _prepare(specs, processes, metrics_only, prebuild)
    if n_proc <= 1 or len(todo) <= 1:
        for i, spec in enumerate(todo):
            yield i, runner(spec)
        return
    # runs per task: small, so the workers finish together (a worker slowed by the host's
    # other load leaves at most a few runs for the end; 4 tasks per worker left up to a
    # quarter of its share there), yet a round trip costs under 1 % of a task
    chunk = max(1, len(todo) // (32 * n_proc))
    if "fork" in mp.get_all_start_methods() and _single_threaded():
        _warm_up(runner, todo[0])  # (a forkserver's workers would not inherit it)
        _WORK = (todo, runner)
        try:
            with mp.get_context("fork").Pool(n_proc, _keep_freed_memory) as pool:
                yield from pool.imap_unordered(_forked_worker, range(len(todo)),
                                               chunksize=chunk)
        finally:
            _WORK = None
        return
    ctx = mp.get_context(_clean_start())
    if ctx.get_start_method() == "forkserver":  # its workers start with the runner imported
        ctx.set_forkserver_preload([__name__, "twipr_bringup.offline.preload"])  # and warm
    with ctx.Pool(n_proc, _keep_freed_memory) as pool:
        yield from pool.imap_unordered(_spawned_worker,
                                       [(i, s, metrics_only) for i, s in enumerate(todo)],
                                       chunksize=chunk)


@overload
def run_batch(specs: Iterable[RunSpec | Mapping[str, Any]], *, processes: int | None = None,
              metrics_only: Literal[False] = False,
              progress: Callable[[int, int], None] | None = None,
              cluster: str | None = None) -> list[RunLog]: ...
@overload
def run_batch(specs: Iterable[RunSpec | Mapping[str, Any]], *, processes: int | None = None,
              metrics_only: Literal[True],
              progress: Callable[[int, int], None] | None = None,
              cluster: str | None = None) -> list[dict[str, Any]]: ...
@overload
def run_batch(specs: Iterable[RunSpec | Mapping[str, Any]], *, processes: int | None = None,
              metrics_only: bool = False,
              progress: Callable[[int, int], None] | None = None,
              cluster: str | None = None) -> list[RunLog] | list[dict[str, Any]]: ...


def run_batch(specs: Iterable[RunSpec | Mapping[str, Any]], *, processes: int | None = None,
              metrics_only: bool = False,
              progress: Callable[[int, int], None] | None = None,
              cluster: str | None = None) -> list[RunLog] | list[dict[str, Any]]:
    """Run every spec; results in the order of `specs`.

    processes: worker processes (None = available cores, 1 = in this process, no pool);
    cluster: a Dask scheduler's address (tcp://HOST:PORT) to run them on instead, one task
    per run (twipr_bringup.offline.cluster; the results are the local ones);
    metrics_only: return `RunLog.metrics()` of each run instead of the whole RunLog (a
    RunLog of 5 s is about 1.5 MB to send back from a worker); progress: called as
    progress(done, total) in this process after each finished run. Raises RunnerError on
    a bad spec before anything runs.
    """
    todo = [_spec(s) for s in specs]
    out: list[Any] = [None] * len(todo)
    for done, (i, result) in enumerate(iter_batch(todo, processes=processes,
                                                  metrics_only=metrics_only,
                                                  cluster=cluster), start=1):
        out[i] = result
        if progress is not None:
            progress(done, len(todo))
    return out


def _warm_up(runner: _Runner, spec: RunSpec) -> None:
    """Load the compiled kernels in this process, so forked workers inherit them: two LQR
    ticks, the second one in the compiled tick loop (twipr_bringup.offline.fused)."""
    runner.loop(spec).run(goal=spec.goal, duration=0.005)


def specs_for_seeds(seeds: Sequence[int], **common: Any) -> list[RunSpec]:
    """[RunSpec(seed=s, **common) for s in seeds] (a Monte Carlo over the noise)."""
    return [RunSpec(seed=int(s), **common) for s in seeds]
