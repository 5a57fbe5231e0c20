"""Run a command's main() in the test process, as if from the command line.

For command-line checks that start nothing (bad arguments, --dry-run, --json reports):
cheaper than a subprocess; each command keeps at least one real subprocess test.
"""

from __future__ import annotations

import contextlib
import io
import subprocess
from collections.abc import Callable, Sequence


def run_main(main: Callable[[Sequence[str]], int], *args: str
             ) -> subprocess.CompletedProcess[str]:
    """main(args) with stdout/stderr captured; argparse's exit gives its code."""
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            rc = main(list(args))
        except SystemExit as exc:
            rc = exc.code if isinstance(exc.code, int) else 2
    return subprocess.CompletedProcess(list(args), rc, out.getvalue(), err.getvalue())
