"""Quiet command-line tools: the user sees the project's messages, not its dependencies'.

Design notes: docs/internals.md (twipr_msgs_py.cli).
"""

from __future__ import annotations

import argparse
import functools
import math
import os
import sys
import warnings
from collections.abc import Callable
from typing import Any, NoReturn, TypeVar

_F = TypeVar("_F", bound=Callable[..., Any])

PROJECT_PREFIX = "twipr"


def quiet_dependency_warnings() -> None:
    """Ignore warnings from outside the project (unless the user set -W/PYTHONWARNINGS)."""
    if sys.warnoptions:
        return
    warnings.filterwarnings("ignore", category=DeprecationWarning)
    warnings.filterwarnings("ignore", category=PendingDeprecationWarning)
    # anything else raised from third-party code; the project's own modules keep theirs
    warnings.filterwarnings("ignore", module=r"(?!" + PROJECT_PREFIX + r"|__main__)")
    warnings.filterwarnings("default", module=PROJECT_PREFIX)


EXIT_BROKEN_PIPE = 141  # 128 + SIGPIPE: what a shell tool exits with when its reader left


def quiet_cli(main: _F) -> _F:
    """Decorator of a CLI ``main``: dependency warnings hidden while it runs, and a reader
    that goes away (``twipr-goal ... | head``) ends the tool quietly, without a traceback
    (exit 141, as ``SIGPIPE`` ends a shell tool)."""

    @functools.wraps(main)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        try:
            with warnings.catch_warnings():
                quiet_dependency_warnings()
                result = main(*args, **kwargs)
            sys.stdout.flush()  # a broken pipe shows here, not at the interpreter's exit
            return result
        except BrokenPipeError:
            _drop_stdout()
            return EXIT_BROKEN_PIPE

    wrapper.quiet_cli = True  # type: ignore[attr-defined]  # (tests check every CLI has it)
    return wrapper  # type: ignore[return-value]


def exit_now(code: int | None) -> NoReturn:
    """End the process with `code` at once, after flushing Python's and C's output
    streams: the interpreter's teardown (module cleanup, numba's and LLVM's finalizers,
    about 0.3 s) is skipped, which a supervisor's stop would otherwise wait for. Only for
    a process that has nothing left to deliver (the recorder: its bag closed, its threads
    joined): a publishing node must end normally, since its writers may still be
    repairing their last samples to a reader after rclpy's shutdown (with os._exit a
    recorder lost the last /odom or /motors/voltages of a run on a loaded host). No
    atexit handler and no other thread runs after it.
    """
    import ctypes

    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (OSError, ValueError, AttributeError):
            pass
    try:
        ctypes.CDLL(None).fflush(None)  # rcutils' log lines (C stdio)
    except (OSError, AttributeError):
        pass
    os._exit(int(code or 0))


def _drop_stdout() -> None:
    """Point stdout at /dev/null, so that the interpreter's last flush cannot fail again."""
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        os.close(devnull)
    except (OSError, ValueError, AttributeError):  # no real file descriptor (a test's capture)
        pass


def say_waiting(prog: str, what: str, timeout: float) -> None:
    """One line on stderr, at once, before a tool blocks on the graph: what it waits for,
    for how long [s] of wall time, and on which ROS_DOMAIN_ID."""
    domain = os.environ.get("ROS_DOMAIN_ID", "0")
    print(f"{prog}: waiting up to {timeout:g} s for {what} (ROS_DOMAIN_ID={domain})",
          file=sys.stderr, flush=True)


def is_project_warning(w: warnings.WarningMessage) -> bool:
    """A recorded warning raised by the project's own code (not a dependency's)."""
    if w.category.__module__.startswith(PROJECT_PREFIX):  # e.g. BagTruncatedWarning
        return True
    if issubclass(w.category, DeprecationWarning | PendingDeprecationWarning):
        return False
    name = str(w.filename).replace("\\", "/")
    return f"/{PROJECT_PREFIX}_" in name or "/tests/" in name


# --- argument types and the parser every console script uses --------------------------

EXIT_USAGE = 2  # a bad command line or input file


class OneLineParser(argparse.ArgumentParser):
    """argparse that reports an error as one line ``PROG: error: ...`` and exits 2."""

    def error(self, message: str) -> None:  # type: ignore[override]
        sys.stderr.write(f"{self.prog}: error: {message}\n")
        raise SystemExit(EXIT_USAGE)


def finite(text: str) -> float:
    """An argparse type: a finite float."""
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not math.isfinite(v):
        raise argparse.ArgumentTypeError(f"must be finite, got {text!r}")
    return v


def positive(text: str) -> float:
    """An argparse type: a finite float > 0 (a time [s], a timeout)."""
    v = finite(text)
    if v <= 0.0:
        raise argparse.ArgumentTypeError(f"must be positive [s], got {text!r}")
    return v


def integer_in(lo: int, hi: int | None = None) -> Callable[[str], int]:
    """An argparse type: an integer in [lo, hi] (hi None = no upper bound)."""

    def parse(text: str) -> int:
        try:
            v = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"not an integer: {text!r}") from None
        if v < lo or (hi is not None and v > hi):
            bound = f"must be >= {lo}" if hi is None else f"must be in [{lo}, {hi}]"
            raise argparse.ArgumentTypeError(f"{bound}, got {v}")
        return v

    return parse
