"""cli.exit_now: a node process's last call ends it at once with its exit code, and what
it wrote before (Python's buffered streams and C's stdio, where rcutils logs) still
reaches a pipe."""

from __future__ import annotations

import subprocess
import sys
import textwrap


def test_exit_now_keeps_every_line_and_the_exit_code() -> None:
    code = textwrap.dedent("""
        import atexit, ctypes, sys
        from twipr_msgs_py.cli import exit_now
        atexit.register(lambda: print("atexit ran"))  # skipped: no teardown
        print("python stdout", end="")  # buffered: a pipe, no newline, no flush
        print("python stderr", file=sys.stderr, end="")
        libc = ctypes.CDLL(None)
        libc.printf(b"c stdout")  # C stdio, block-buffered into a pipe
        exit_now(3)
        print("never")
    """)
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                       timeout=60)
    assert r.returncode == 3
    assert r.stdout in ("python stdoutc stdout", "c stdoutpython stdout"), r.stdout
    assert r.stderr == "python stderr"
