"""Quiet command-line tools: the user sees the project's messages, not its dependencies'.

Design notes: docs/internals.md (twipr_msgs_py.cli).
"""

from __future__ import annotations

import functools
import sys
import warnings
from collections.abc import Callable
from typing import Any, TypeVar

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


def quiet_cli(main: _F) -> _F:
    """Decorator of a CLI ``main``: dependency warnings hidden while it runs."""

    @functools.wraps(main)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        with warnings.catch_warnings():
            quiet_dependency_warnings()
            return main(*args, **kwargs)

    return wrapper  # type: ignore[return-value]


def is_project_warning(w: warnings.WarningMessage) -> bool:
    """A recorded warning raised by the project's own code (not a dependency's)."""
    if w.category.__module__.startswith(PROJECT_PREFIX):  # e.g. BagTruncatedWarning
        return True
    if issubclass(w.category, DeprecationWarning | PendingDeprecationWarning):
        return False
    name = str(w.filename).replace("\\", "/")
    return f"/{PROJECT_PREFIX}_" in name or "/tests/" in name
