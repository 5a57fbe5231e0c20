"""Quiet command-line tools: the user sees the project's messages, not its dependencies'.

`quiet_dependency_warnings()` is called first thing in a console script's ``main``. It
hides DeprecationWarning and PendingDeprecationWarning (e.g. lark's "module 'sre_parse'
is deprecated", raised when rclpy loads a message type support) and any other warning
raised inside a third-party module, and keeps every warning of the project's own code
(``twipr_*``: e.g. "bag is truncated"). A user who asks for warnings with ``python -W
...`` or ``PYTHONWARNINGS`` gets exactly what they asked for. Tests do not call it (a
test sees every warning, as pytest shows them).

`show_project_warnings(prog)` prints the project's warnings as ``prog: warning: ...``
lines instead of Python's two-line format.
"""

from __future__ import annotations

import sys
import warnings
from typing import Any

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


def is_project_warning(w: warnings.WarningMessage) -> bool:
    """A recorded warning raised by the project's own code (not a dependency's)."""
    if w.category.__module__.startswith(PROJECT_PREFIX):  # e.g. BagTruncatedWarning
        return True
    if issubclass(w.category, DeprecationWarning | PendingDeprecationWarning):
        return False
    name = str(w.filename).replace("\\", "/")
    return f"/{PROJECT_PREFIX}_" in name or "/tests/" in name


def show_project_warnings(prog: str) -> None:
    """Print warnings as one ``prog: warning: message`` line each."""

    def show(message: Any, category: type, filename: str, lineno: int, file: Any = None,
             line: str | None = None) -> None:
        print(f"{prog}: warning: {message}", file=sys.stderr)

    warnings.showwarning = show
