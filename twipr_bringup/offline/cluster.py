"""A Dask cluster on this host, as a user starts one: `dask scheduler` and `dask worker`.

    with ProcessCluster(n_workers=2) as cluster:      # 127.0.0.1, a free port
        run_sweep(sc, 100, cluster=cluster.address)

Each worker is its own process without a nanny (`--no-nanny --nthreads 1`), so a worker
that is killed stays dead (the bench and the tests kill one on purpose). For a real
cluster, start the same commands on the hosts (docs/sweeps.md).
"""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Any

__all__ = ["ProcessCluster"]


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
            self.procs[name] = subprocess.Popen([dask, *argv], stdout=log,
                                                stderr=subprocess.STDOUT, process_group=0)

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
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()

    def __exit__(self, *exc: Any) -> None:
        if self.client is not None:
            self.client.close()
        for proc in self.procs.values():
            if proc.poll() is None:
                os.killpg(proc.pid, signal.SIGTERM)
        for proc in self.procs.values():
            try:
                proc.wait(timeout=20)
            except subprocess.TimeoutExpired:
                os.killpg(proc.pid, signal.SIGKILL)
                proc.wait()
