"""Project-wide conventions: one exception base, one name per exception class."""

from __future__ import annotations

import importlib
import inspect
import pkgutil
from collections import Counter

from twipr_msgs_py.errors import TwiprError

PACKAGES = ("twipr_msgs_py", "twipr_sim", "twipr_estimation", "twipr_control", "twipr_bringup")


def project_exceptions() -> list[type[BaseException]]:
    """Every exception class (warnings aside) defined in the project's modules."""
    out = []
    for name in PACKAGES:
        pkg = importlib.import_module(name)
        for info in pkgutil.walk_packages(pkg.__path__, name + "."):
            mod = importlib.import_module(info.name)
            out += [c for _, c in inspect.getmembers(mod, inspect.isclass)
                    if issubclass(c, BaseException) and not issubclass(c, Warning)
                    and c.__module__ == mod.__name__]
    return out


def test_every_project_exception_derives_from_twipr_error():
    found = project_exceptions()
    assert len(found) > 20
    assert [f"{c.__module__}.{c.__name__}" for c in found if not issubclass(c, TwiprError)] \
        == []


def test_exception_names_are_unique():
    names = Counter(c.__name__ for c in project_exceptions())
    assert [n for n, k in names.items() if k > 1] == []
