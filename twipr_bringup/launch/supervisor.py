"""Process supervision for `twipr-bringup` (ROS-free): start, watch, prefix logs, stop.

What `ros2 launch` does for a list of nodes, in plain `subprocess`:

- every child runs in its own process group, so a Ctrl-C typed in the terminal reaches
  only the supervisor, which then stops the children itself, in a fixed order;
- stdout and stderr of each child are printed line by line with the prefix
  `[name-N] ` (N counts processes from 1, as `ros2 launch` numbers them);
- a child that exits on its own makes the supervisor stop all the others and report
  which one died and its exit code, unless it may be respawned (`respawn`): then it is
  started again with the same command line and label (as `ros2 launch`'s respawn=True),
  after `respawn_delay`, at most `max_respawns` times;
- stopping escalates per stop group: SIGINT, then SIGTERM after `sigint_timeout`
  seconds, then SIGKILL after `sigterm_timeout` seconds. Signals go to the child's whole
  process group, so nothing a node spawned is left behind.
- On Linux each child also gets SIGTERM if the supervisor itself dies (PR_SET_PDEATHSIG).
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import TextIO

from twipr_bringup.processes import signal_group, start_group, started_line
from twipr_msgs_py.errors import TwiprError
from twipr_msgs_py.start_gate import GO, START_GATE

__all__ = [
    "ProcessSpec",
    "Supervisor",
    "SupervisorError",
    "SupervisorResult",
    "pid_alive",
]

class SupervisorError(TwiprError, ValueError):
    """Bad process specs (empty argv, duplicate names) or misuse (start twice)."""


@dataclass(frozen=True)
class ProcessSpec:
    """One child process: its label, command line and stop group.

    `stop_group`: children are stopped group by group in ascending order (e.g. the
    plant first so simulated time freezes, the recorder last so it sees everything).
    """

    name: str
    argv: Sequence[str]
    stop_group: int = 0
    env: Mapping[str, str] | None = None  # None: inherit the supervisor's environment


@dataclass
class SupervisorResult:
    """How a supervised run ended."""

    exit_codes: dict[str, int | None] = field(default_factory=dict)  # label -> returncode
    died: str | None = None  # label of the child that exited on its own (first one)
    died_code: int | None = None
    killed: list[str] = field(default_factory=list)  # labels that needed SIGKILL
    requested: bool = False  # stop requested by a signal / request_stop()
    respawned: dict[str, int] = field(default_factory=dict)  # label -> times respawned

    @property
    def clean(self) -> bool:
        """Stopped on request, nobody died, nobody needed SIGKILL."""
        return self.requested and self.died is None and not self.killed

    @property
    def exit_code(self) -> int:
        """0 after a clean shutdown on request, 1 when a node died or had to be killed."""
        return 0 if self.clean else 1


def pid_alive(pid: int) -> bool:
    """True if `pid` exists and is not a zombie (uses os.kill(pid, 0) and /proc)."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    try:
        with open(f"/proc/{pid}/stat") as f:
            state = f.read().rsplit(")", 1)[1].split()[0]
    except (OSError, IndexError):
        return True
    return state not in ("Z", "X")


class Supervisor:
    """Start `specs`, relay their output with name prefixes, stop them in order.

    Typical use: `start()`, then `run()` which blocks until `request_stop()` is called
    (e.g. from a signal handler) or a child exits on its own, then stops everything and
    returns a `SupervisorResult`.
    """

    def __init__(
        self,
        specs: Sequence[ProcessSpec],
        *,
        out: TextIO | None = None,
        sigint_timeout: float = 10.0,  # [s] grace after SIGINT, per stop group
        sigterm_timeout: float = 5.0,  # [s] grace after SIGTERM, per stop group
        on_line: Callable[[str, str], None] | None = None,
        log_prefix: str = "[twipr-bringup] ",
        respawn: Sequence[str] = (),
        respawn_delay: float = 0.5,  # [s] between a child's death and its restart
        max_respawns: int = 10,  # per child; one more death stops everything
        respawn_argv: Callable[[ProcessSpec], Sequence[str]] | None = None,
        on_respawn: Callable[[str, int], None] | None = None,
    ) -> None:
        if not specs:
            raise SupervisorError("nothing to supervise: no process specs given")
        names = [s.name for s in specs]
        if len(set(names)) != len(names):
            raise SupervisorError(f"process names must be unique, got {names}")
        for s in specs:
            if not s.argv:
                raise SupervisorError(f"process {s.name!r} has an empty command line")
        self.specs = list(specs)
        self.labels = [f"{s.name}-{i}" for i, s in enumerate(self.specs, start=1)]
        self.out = out if out is not None else sys.stdout
        self.sigint_timeout = float(sigint_timeout)
        self.sigterm_timeout = float(sigterm_timeout)
        self.on_line = on_line
        self.log_prefix = log_prefix
        self.respawn = set(respawn)  # spec names that are restarted when they die
        unknown = self.respawn - set(names)
        if unknown:
            raise SupervisorError(f"respawn: no process named {', '.join(sorted(unknown))}")
        self.respawn_delay = float(respawn_delay)
        self.max_respawns = int(max_respawns)
        self.respawn_argv = respawn_argv  # the command line of a restart (None: the same)
        self.on_respawn = on_respawn  # called with (spec name, exit code) before a restart
        self.procs: dict[str, subprocess.Popen[bytes]] = {}
        self._readers: list[threading.Thread] = []
        self._lock = threading.RLock()  # re-entrant: signal handlers log too
        self._wake = threading.Event()
        self._stop_requested = False
        self._escalate = 0  # bumped by repeated stop requests: skip grace periods

    # -- output -------------------------------------------------------------------
    def log(self, text: str) -> None:
        """Print one supervisor line (thread-safe, flushed)."""
        self._write(f"{self.log_prefix}{text}\n")

    def _write(self, text: str) -> None:
        with self._lock:
            try:
                self.out.write(text)
                self.out.flush()
            except (OSError, ValueError):
                pass

    def _relay(self, label: str, stream: object) -> None:
        for raw in iter(stream.readline, b""):  # type: ignore[attr-defined]
            line = raw.decode("utf-8", "replace").rstrip("\r\n")
            self._write(f"[{label}] {line}\n")
            if self.on_line is not None:
                try:
                    self.on_line(label, line)
                except Exception as exc:  # a faulty callback must not kill the relay
                    self.log(f"line callback failed: {exc!r}")
        stream.close()  # type: ignore[attr-defined]
        self._wake.set()

    # -- lifecycle ------------------------------------------------------------------
    @property
    def pids(self) -> dict[str, int]:
        """label -> pid of every started child."""
        return {label: p.pid for label, p in self.procs.items()}

    def prestart(self) -> None:
        """Start every child (in spec order) held at its start gate: it imports what it
        needs and waits for `start()` (or `abort()`) before it joins the ROS domain
        (twipr_msgs_py.start_gate). Nothing is logged yet."""
        if self.procs:
            raise SupervisorError("Supervisor.prestart() called after a start")
        for spec, label in zip(self.specs, self.labels, strict=True):
            proc = self._spawn(spec, label, spec.argv, gated=True)
            if proc is None:
                self.abort()
                raise SupervisorError(f"cannot start {label}")
            self.procs[label] = proc

    def abort(self) -> None:
        """End children held at their gate (they never joined the domain): SIGKILL."""
        for proc in self.procs.values():
            signal_group(proc, signal.SIGKILL)
        for proc in self.procs.values():
            proc.wait()
        self.procs.clear()

    def start(self) -> None:
        """Start every child (in spec order) in its own process group, or let the
        children of `prestart()` go on.

        All children are forked before any relay thread starts, so the fork happens in a
        single-threaded process (the pre-exec hook only calls prctl). A respawn forks from
        the running supervisor; its pre-exec hook is the same single prctl call.
        """
        if self._readers:  # a relay per started child: started already
            raise SupervisorError("Supervisor.start() called twice")
        held = dict(self.procs)
        if not held:
            for spec, label in zip(self.specs, self.labels, strict=True):
                proc = self._spawn(spec, label, spec.argv)
                if proc is None:
                    self.request_stop()
                    break
                self.procs[label] = proc
        for label, proc in self.procs.items():
            self._watch(label, proc)
        for proc in held.values():  # the gate: one line, then stdin closes
            try:
                assert proc.stdin is not None
                proc.stdin.write(GO)
                proc.stdin.close()
            except (OSError, ValueError):
                pass  # it died meanwhile: run() reports it

    def _spawn(self, spec: ProcessSpec, label: str, argv: Sequence[str],
               gated: bool = False) -> subprocess.Popen[bytes] | None:
        env = dict(os.environ if spec.env is None else spec.env)
        env.setdefault("PYTHONUNBUFFERED", "1")
        if gated:
            env[START_GATE] = "stdin"
        else:
            env.pop(START_GATE, None)
        try:
            return start_group(argv, stdin=subprocess.PIPE if gated else subprocess.DEVNULL,
                               stdout=subprocess.PIPE, stderr=subprocess.STDOUT, env=env)
        except OSError as exc:
            self.log(f"cannot start {label}: {exc}")
            return None

    def _watch(self, label: str, proc: subprocess.Popen[bytes]) -> None:
        self.log(started_line(proc.pid, label))
        t = threading.Thread(target=self._relay, args=(label, proc.stdout),
                             name=f"relay-{label}", daemon=True)
        t.start()
        self._readers.append(t)

    def _respawn(self, label: str, rc: int, result: SupervisorResult) -> bool:
        """Restart the child `label` that died with `rc`; False if it may not be."""
        spec = self.specs[self.labels.index(label)]
        n = result.respawned.get(label, 0)
        if spec.name not in self.respawn or n >= self.max_respawns:
            return False
        self.log(f"process has died [pid {self.procs[label].pid}, exit code {rc}]: {label}; "
                 f"respawning it ({n + 1} of at most {self.max_respawns})")
        if self.on_respawn is not None:
            try:
                self.on_respawn(spec.name, rc)
            except Exception as exc:  # a faulty callback must not stop the respawn
                self.log(f"respawn callback failed: {exc!r}")
        deadline = time.monotonic() + self.respawn_delay
        while not self._stop_requested and (left := deadline - time.monotonic()) > 0:
            self._wake.wait(left)
            self._wake.clear()
        if self._stop_requested:
            return True  # stopping anyway: nothing to restart
        argv = spec.argv if self.respawn_argv is None else self.respawn_argv(spec)
        proc = self._spawn(spec, label, argv)
        if proc is None:
            return False
        result.respawned[label] = n + 1
        self.procs[label] = proc
        self._watch(label, proc)
        return True

    def request_stop(self) -> None:
        """Ask `run()` to stop everything (safe to call from a signal handler)."""
        if self._stop_requested:
            self._escalate += 1
        self._stop_requested = True
        self._wake.set()

    def _first_exited(self) -> tuple[str, int] | None:
        for label, proc in self.procs.items():
            rc = proc.poll()
            if rc is not None:
                return label, rc
        return None

    def run(self, poll_interval: float = 0.05) -> SupervisorResult:
        """Block until a stop request or a child's own exit, then stop all children."""
        result = SupervisorResult()
        while not self._stop_requested:
            exited = self._first_exited()
            if exited is not None and self._respawn(*exited, result):
                continue
            if exited is not None:
                result.died, result.died_code = exited
                self.log(f"process has died [pid {self.procs[exited[0]].pid}, exit code "
                         f"{exited[1]}]: {exited[0]}; stopping the other nodes")
                break
            self._wake.wait(poll_interval)
            self._wake.clear()
        result.requested = self._stop_requested and result.died is None
        self.stop(result)
        return result

    def _signal(self, label: str, sig: signal.Signals) -> None:
        signal_group(self.procs[label], sig)

    def _wait_all(self, labels: list[str], timeout: float) -> list[str]:
        """Wait up to `timeout` [s] for `labels` to exit; return those still running."""
        deadline = time.monotonic() + timeout
        escalate0 = self._escalate
        alive = [lb for lb in labels if self.procs[lb].poll() is None]
        while alive and time.monotonic() < deadline and self._escalate == escalate0:
            time.sleep(0.02)
            alive = [lb for lb in alive if self.procs[lb].poll() is None]
        return alive

    def stop(self, result: SupervisorResult | None = None) -> SupervisorResult:
        """Stop every child: per stop group SIGINT, SIGTERM, SIGKILL (with timeouts)."""
        result = result if result is not None else SupervisorResult(requested=True)
        groups = sorted({s.stop_group for s in self.specs})
        for group in groups:
            labels = [lb for s, lb in zip(self.specs, self.labels, strict=True)
                      if s.stop_group == group and lb in self.procs]
            for sig, timeout in ((signal.SIGINT, self.sigint_timeout),
                                 (signal.SIGTERM, self.sigterm_timeout)):
                alive = [lb for lb in labels if self.procs[lb].poll() is None]
                if not alive:
                    break
                if sig == signal.SIGTERM:
                    self.log(f"sending SIGTERM to {', '.join(alive)} (no exit after SIGINT)")
                for lb in alive:
                    self._signal(lb, sig)
                self._wait_all(alive, timeout)
            for lb in labels:
                if self.procs[lb].poll() is None:
                    self.log(f"sending SIGKILL to {lb} (no exit after SIGTERM)")
                    self._signal(lb, signal.SIGKILL)
                    result.killed.append(lb)
            for lb in labels:
                proc = self.procs[lb]
                try:
                    rc = proc.wait(timeout=5.0)
                except subprocess.TimeoutExpired:
                    rc = None
                result.exit_codes[lb] = rc
                if lb == result.died:
                    continue
                if rc == 0:
                    self.log(f"process has finished cleanly [pid {proc.pid}]: {lb}")
                else:
                    self.log(f"process has finished [pid {proc.pid}, exit code {rc}]: {lb}")
        for t in self._readers:
            t.join(timeout=2.0)
        return result


class StallDetector:
    """Which nodes have gone silent on /diagnostics (hung, stopped or gone), and which
    came back. Pure bookkeeping on wall times [s]; `GraphWatcher` feeds it.

    Parameters
    ----------
    names : the nodes to watch.
    timeout : silence [s] of wall time after which a node counts as not answering.
    """

    def __init__(self, names: Sequence[str], timeout: float = 3.0) -> None:
        self.timeout = float(timeout)
        self.last: dict[str, float] = {}
        self.stale: set[str] = set()
        self.names = set(names)

    def expect_all(self, now: float) -> None:
        """Every watched node is up (all announced ready) at `now`: one never heard on
        /diagnostics from here on goes stale after `timeout` like one that fell silent."""
        for name in self.names:
            self.last.setdefault(name, now)

    def gone(self, name: str) -> None:
        """`name`'s process died (and is being respawned): "back" once it is heard."""
        if name in self.names:
            self.stale.add(name)

    def heard(self, name: str, now: float) -> str | None:
        """`name` published at `now`; returns "back" if it had been silent."""
        if name not in self.names:
            return None
        self.last[name] = now
        if name in self.stale:
            self.stale.discard(name)
            return "back"
        return None

    def check(self, now: float) -> list[tuple[str, float]]:
        """Nodes that turned silent since the last check, with their silence [s]."""
        out = []
        for name, t in sorted(self.last.items()):
            if name not in self.stale and now - t > self.timeout:
                self.stale.add(name)
                out.append((name, now - t))
        return out
