"""One text, run two ways: a registry of the functions a kernel module compiles (no rclpy).

A kernel module (twipr_estimation.kernel, twipr_control.kernel) writes its per-tick
arithmetic once, as plain Python functions on floats and float64 vectors, and registers
them on a `Kernel`:

- `Kernel.helper`: a function the entry points call (registered jitable when compiled,
  still a plain function for CPython callers);
- `Kernel.entry`: an entry point `_name`; `kernel.python.name` runs it as written (the
  CPython reference), `kernel.compiled().name` is the same function njit(cache=True).

No fastmath: numba then emits no fused multiply-add and reorders nothing, and
math.sin/cos/atan2 are the C library's, as in CPython, so both runs give the same floats
bit for bit (each kernel's tests compare them with ==).

numba's on-disk cache (cache=True) is keyed on the file of each entry point and does not
notice a change in a helper of another file. So every entry point's helpers live in the
entry point's own file (one `Kernel` per module, its helpers defined in that module); a
kernel may call another module's *plain* functions only if they are its own helpers too.
When no cache directory is writable, the functions compile in memory at first use.
"""

from __future__ import annotations

from collections.abc import Callable
from types import SimpleNamespace
from typing import Any

__all__ = ["Kernel"]


def _jit(fn: Callable[..., Any]) -> Any:
    """njit(cache=True), or njit without the disk cache when no cache dir is writable."""
    from numba import njit

    try:
        return njit(cache=True)(fn)
    except RuntimeError:  # numba: "cannot cache function ...: no locator available"
        return njit(fn)


class Kernel:
    """The helpers and entry points of one kernel module (see the module docstring)."""

    def __init__(self) -> None:
        self._helpers: list[Callable[..., Any]] = []
        self._primitives: list[Callable[..., Any]] = []
        self._entries: dict[str, Callable[..., Any]] = {}
        self._compiled: SimpleNamespace | None = None

    def helper(self, fn: Callable[..., Any]) -> Callable[..., Any]:
        """Mark a function the entry points call (returned unchanged)."""
        self._helpers.append(fn)
        return fn

    def primitive(self, fn: Callable[..., Any]) -> Callable[..., Any]:
        """Mark a library call numba spells another way (returned unchanged): CPython runs
        `fn`, compiled code the implementation `fn.overload(*types)` returns (a numba
        overload's typing function, set after the definition), the same C function (e.g.
        math.fmod and np.fmod)."""
        self._primitives.append(fn)
        return fn

    def entry(self, fn: Callable[..., Any]) -> Callable[..., Any]:
        """Mark an entry point `_name` (returned unchanged): `python.name`, `compiled().name`."""
        self._entries[fn.__name__.lstrip("_")] = fn
        return fn

    @property
    def python(self) -> SimpleNamespace:
        """The entry points as written, run by CPython (the reference)."""
        return SimpleNamespace(**self._entries)

    def compiled(self) -> SimpleNamespace:
        """The entry points compiled by numba (numba imported here, on first use): each
        compiles at its first call, or loads from numba's disk cache."""
        if self._compiled is None:
            from numba.extending import overload, register_jitable

            for fn in self._primitives:
                overload(fn)(fn.overload)  # type: ignore[attr-defined]
            for fn in self._helpers:
                register_jitable(fn)
            self._compiled = SimpleNamespace(**{n: _jit(f) for n, f in self._entries.items()})
        return self._compiled

    def functions(self, compiled: bool) -> SimpleNamespace:
        """`compiled()` or `python`."""
        return self.compiled() if compiled else self.python
