"""Runs on a Dask `distributed` cluster, and a cluster on this host to try it.

`cluster_results(specs, address)`: one task per run (`RunSpec`) on the scheduler at
`address`, results as they finish; the batch runner (`iter_batch(..., cluster=)`) and
sweeps (`run_sweep(..., cluster=)`) use it. `ProcessCluster`: a cluster as a user
starts one, `dask scheduler` and `dask worker`:

    with ProcessCluster(n_workers=2) as cluster:      # 127.0.0.1, a free port
        run_sweep(sc, 100, cluster=cluster.address)

Each worker is its own process without a nanny (`--no-nanny --nthreads 1`), so a worker
that is killed stays dead (the bench and the tests kill one on purpose). For a real
cluster, start the same commands on the hosts (docs/sweeps.md).
"""

from __future__ import annotations

import signal
import socket
import subprocess
import sys
import tempfile
import uuid
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

from twipr_bringup.processes import signal_group, start_group, stop_group
from twipr_msgs_py.errors import TwiprError

__all__ = ["CLUSTER_TIMEOUT", "ClusterError", "ProcessCluster", "check_address",
           "cluster_results", "connect", "run_on_worker", "warm_worker"]

CLUSTER_TIMEOUT = 10.0  # [s] wall time to reach a scheduler and see a worker


class ClusterError(TwiprError, ValueError):
    """A cluster that cannot take the runs: one line saying why."""


_WORKER_RUNNERS: dict[bool, Any] = {}  # per Dask worker process: its runners (loops kept)


def warm_worker() -> float:
    """Import the runner and load (or compile) the numba kernel in this worker process
    (`client.run` calls it on every worker before the runs, REFERENCE §12); returns the
    wall time [s]."""
    from twipr_bringup.offline.warm import warm

    return warm()


def run_on_worker(spec: Any, metrics_only: bool = True) -> Any:
    """One run (a Dask task): its metrics, or its RunLog. `twipr_bringup` must be
    importable on the worker (the same version as the client's)."""
    from twipr_bringup.offline.batch import _Runner  # the batch runner builds on this module

    runner = _WORKER_RUNNERS.get(metrics_only)
    if runner is None:
        runner = _WORKER_RUNNERS[metrics_only] = _Runner(metrics_only)
    return runner(spec)


def check_address(address: str) -> str:
    """A scheduler address `tcp://HOST:PORT` (or `HOST:PORT`), checked for its form."""
    text = address.strip()
    rest = text.split("://", 1)[1] if "://" in text else text
    host, _, port = rest.rpartition(":")
    if not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise ClusterError(f"--cluster {address!r}: not a scheduler address such as "
                         "tcp://HOST:8786")
    return text if "://" in text else f"tcp://{text}"


def connect(address: str, timeout: float = CLUSTER_TIMEOUT) -> Any:
    """A `distributed.Client` on the scheduler at `address` that has a worker.

    Raises ClusterError (one line) if `distributed` is missing, the scheduler does not
    answer within `timeout` [s] or has no worker by then.
    """
    try:
        from distributed import Client
    except ImportError:
        raise ClusterError("--cluster needs Dask distributed: pip install 'twipr[cluster]'"
                         ) from None
    address = check_address(address)
    try:
        client = Client(address, timeout=f"{timeout}s", set_as_default=False)
    except (OSError, TimeoutError) as exc:
        raise ClusterError(f"cannot reach the Dask scheduler at {address} within {timeout:g} s"
                         f" ({' '.join(str(exc).split()) or type(exc).__name__})") from None
    try:
        client.wait_for_workers(1, timeout=timeout)
    except (OSError, TimeoutError):
        client.close()
        raise ClusterError(f"the Dask scheduler at {address} has no worker after {timeout:g} s "
                         "(start one: dask worker ADDRESS --nthreads 1)") from None
    return client


def cluster_results(specs: Sequence[Any], address: str, timeout: float = CLUSTER_TIMEOUT,
                    metrics_only: bool = True) -> Iterator[tuple[int, Any]]:
    """One task per run (`RunSpec`) on the cluster at `address`; yields (index, metrics or
    RunLog) as they finish.

    The scheduler reschedules the tasks of a worker that dies on the others (up to its
    `allowed-failures`, then the run's future raises KilledWorker).
    """
    from distributed import as_completed
    from distributed.scheduler import KilledWorker

    client = connect(address, timeout)
    tag = uuid.uuid4().hex[:12]
    try:
        client.run(warm_worker)  # every worker once, not every run (a worker joining later
        # warms itself with its first run)
        futures = {client.submit(run_on_worker, spec, metrics_only, key=f"twipr-run-{tag}-{i}",
                                 pure=False): i for i, spec in enumerate(specs)}
        try:
            for fut in as_completed(list(futures), loop=client.loop):
                yield futures[fut], fut.result()
                fut.release()
        except KilledWorker as exc:
            raise ClusterError(f"a run killed every worker it was given ({exc})") from None
        finally:
            client.cancel(list(futures))
    finally:
        client.close()




def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class ProcessCluster:
    """A scheduler and `n_workers` workers as child processes on 127.0.0.1.

    Attributes: address (tcp://127.0.0.1:PORT), procs {"scheduler", "w0", "w1", ...:
    Popen}, client (a `distributed.Client` of its own, for inspection), logs (folder).
    """

    def __init__(self, n_workers: int = 2, timeout: float = 120.0,
                 logs: Path | None = None) -> None:
        self.n_workers, self.timeout = n_workers, timeout
        self.logs = Path(tempfile.mkdtemp(prefix="twipr-dask-")) if logs is None else logs
        self.address = f"tcp://127.0.0.1:{_free_port()}"
        self.procs: dict[str, subprocess.Popen[bytes]] = {}
        self.client: Any = None

    def _start(self, name: str, argv: list[str]) -> None:
        dask = str(Path(sys.executable).parent / "dask")
        with (self.logs / f"{name}.log").open("wb") as log:
            self.procs[name] = start_group([dask, *argv], stdout=log,
                                           stderr=subprocess.STDOUT)

    def __enter__(self) -> ProcessCluster:
        from distributed import Client

        port = self.address.rsplit(":", 1)[1]
        try:
            self._start("scheduler", ["scheduler", "--host", "127.0.0.1", "--port", port,
                                      "--no-dashboard"])
            for n in range(self.n_workers):
                self._start(f"w{n}", ["worker", self.address, "--name", f"w{n}",
                                      "--nthreads", "1", "--no-nanny", "--host", "127.0.0.1",
                                      "--no-dashboard"])
            self.client = Client(self.address, timeout=f"{self.timeout}s",
                                 set_as_default=False)
            self.client.wait_for_workers(self.n_workers, timeout=self.timeout)
        except BaseException:
            self.__exit__()
            raise
        return self

    def worker_address(self, name: str) -> str:
        """The scheduler's address of worker `name` (w0, w1, ...)."""
        workers = self.client.scheduler_info(n_workers=-1)["workers"]
        return next(a for a, w in workers.items() if w["name"] == name)

    def kill(self, name: str) -> None:
        """SIGKILL process `name` (no clean shutdown: as a node of a cluster dies)."""
        proc = self.procs[name]
        signal_group(proc, signal.SIGKILL)
        proc.wait()

    def __exit__(self, *exc: Any) -> None:
        """Stop the workers first, then the scheduler (a worker that loses its scheduler
        while it closes waits for it for a long time)."""
        if self.client is not None:
            self.client.close()
        workers = [p for n, p in self.procs.items() if n != "scheduler"]
        for group in (workers, [p for n, p in self.procs.items() if n == "scheduler"]):
            for proc in group:  # all of a group at once, then each to its end
                signal_group(proc, signal.SIGTERM)
            for proc in group:
                stop_group(proc, ((signal.SIGTERM, 20.0), (signal.SIGKILL, 30.0)))
