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
entry point's own file (one `Kernel` per module, its helpers defined in that module). A
kernel that does call other files' functions (`Kernel(depends=...)`: the other kernels,
and `foreign` functions it registers jitable itself) makes the cache safe another way:
`compiled()` hashes the source of every file its functions come from and, when the hash
differs from the one stored beside numba's cache index, flushes that entry point's cache
(numba then compiles it anew and stores it again). When no cache directory is writable,
the functions compile in memory at first use.
"""

from __future__ import annotations

import hashlib
import inspect
from collections.abc import Callable, Sequence
from pathlib import Path
from types import SimpleNamespace
from typing import Any

__all__ = ["Kernel", "prepare"]


def prepare() -> None:
    """Start numba now: import it and set up its CPU target (about 0.9 s, nearly all of
    what a process's first kernel call costs; the cached kernels then load in
    milliseconds). A node calls it while it waits at its start gate."""
    from numba.core.registry import cpu_target

    cpu_target.target_context.refresh()


def _jit(fn: Callable[..., Any]) -> Any:
    """njit(cache=True), or njit without the disk cache when no cache dir is writable."""
    from numba import njit

    try:
        return njit(cache=True)(fn)
    except RuntimeError:  # numba: "cannot cache function ...: no locator available"
        return njit(fn)


def _flush_if_stale(disp: Any, name: str, fingerprint: str) -> None:
    """Flush numba's disk cache of dispatcher `disp` when the sources it was compiled
    from (`fingerprint`) changed since the stamp beside its cache index; then stamp it."""
    cache = getattr(disp, "_cache", None)
    path = getattr(cache, "_cache_path", None)
    if cache is None or path is None:  # no disk cache (compiled in memory)
        return
    stamp = Path(path) / f"{disp.py_func.__module__}.{name}.sources"
    try:
        if stamp.read_text() == fingerprint:
            return
    except OSError:
        pass
    cache.flush()
    try:
        stamp.write_text(fingerprint)
    except OSError:  # a read-only cache: numba then compiles in every process
        pass


class Kernel:
    """The helpers and entry points of one kernel module (see the module docstring)."""

    def __init__(self, depends: Sequence[Any] = (),
                 foreign: Sequence[Callable[..., Any]] = ()) -> None:
        """depends: the kernels whose helpers this kernel calls (`Kernel`s, or a kernel
        module's `compiled` function, e.g. twipr_sim.kernel.compiled); foreign: plain
        functions of other files it calls that no kernel registers (another kernel's entry
        points as written, twipr_msgs_py.geometry's functions)."""
        self._helpers: list[Callable[..., Any]] = []
        self._primitives: list[Callable[..., Any]] = []
        self._entries: dict[str, Callable[..., Any]] = {}
        self._compiled: SimpleNamespace | None = None
        self._depends = tuple(depends)
        self._foreign = tuple(foreign)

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

            for dep in self._depends:
                dep.compiled() if isinstance(dep, Kernel) else dep()
            for fn in self._primitives:
                overload(fn)(fn.overload)  # type: ignore[attr-defined]
            for fn in (*self._foreign, *self._helpers):
                register_jitable(fn)
            compiled = {n: _jit(f) for n, f in self._entries.items()}
            if self._depends or self._foreign:
                for name, disp in compiled.items():
                    _flush_if_stale(disp, name, self._fingerprint())
            self._compiled = SimpleNamespace(**compiled)
        return self._compiled

    def _fingerprint(self) -> str:
        """sha256 over the source files of every function the entry points may reach:
        this kernel's, its dependencies' (their modules) and the foreign ones."""
        fns = [*self._helpers, *self._entries.values(), *self._foreign]
        for dep in self._depends:
            fns += [*dep._helpers, *dep._entries.values()] if isinstance(dep, Kernel) else [dep]
        files = {inspect.getsourcefile(inspect.unwrap(f)) for f in fns}
        h = hashlib.sha256()
        for f in sorted(str(f) for f in files if f):
            h.update(f.encode() + b"\0" + Path(f).read_bytes() + b"\0")
        return h.hexdigest()

    def functions(self, compiled: bool) -> SimpleNamespace:
        """`compiled()` or `python`."""
        return self.compiled() if compiled else self.python
