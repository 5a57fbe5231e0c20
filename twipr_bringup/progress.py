"""Progress bars with an ETA for the long commands (scenario, compare, review, bench).

One place decides how progress looks and when it shows: a `tqdm` bar on stderr, only
when stderr is a terminal and the command does not print JSON, so logs, pipes and
`--json` output stay clean. Environment variable TWIPR_PROGRESS=0 turns bars off, =1 on
(even into a pipe).

    with progress_bar(total=200, desc="monte_carlo_1m", unit="run", quiet=args.json) as bar:
        for ...:
            bar.update()
"""

from __future__ import annotations

import os
import sys
from typing import Any, TextIO

from tqdm import tqdm

__all__ = ["CountProgress", "progress_bar", "progress_enabled", "write_line"]


def progress_enabled(quiet: bool = False, stream: TextIO | None = None) -> bool:
    """Whether a bar shows: not `quiet` (e.g. --json), and stderr a terminal (or
    TWIPR_PROGRESS=1; TWIPR_PROGRESS=0 never)."""
    if quiet:
        return False
    forced = os.environ.get("TWIPR_PROGRESS")
    if forced in ("0", "1"):
        return forced == "1"
    stream = sys.stderr if stream is None else stream
    isatty = getattr(stream, "isatty", None)
    return bool(isatty and isatty())


def progress_bar(total: float | None, desc: str, *, unit: str = "it", quiet: bool = False,
                 initial: float = 0, stream: TextIO | None = None) -> Any:
    """A tqdm bar (a no-op one where `progress_enabled` says no): `update(n)`, `close()`,
    usable as a context manager. total: the amount of work (None = unknown, no ETA);
    initial: work already done (a resumed sweep)."""
    return tqdm(total=total, desc=desc, unit=unit, initial=initial,
                file=sys.stderr if stream is None else stream,
                disable=not progress_enabled(quiet, stream), dynamic_ncols=True,
                leave=False, mininterval=0.5)


class CountProgress:
    """A `progress(done, total)` callback on a bar (`progress_bar`), for code that reports
    counts (a bag reader: messages read of the total); `done()` closes the bar."""

    def __init__(self, desc: str, *, unit: str = "msg", quiet: bool = False,
                 stream: TextIO | None = None) -> None:
        self.bar = progress_bar(None, desc, unit=unit, quiet=quiet, stream=stream)

    def __call__(self, done: int, total: int | None) -> None:
        if total is not None and self.bar.total != total:
            self.bar.total = total
        self.bar.update(done - self.bar.n)

    def done(self) -> None:
        self.bar.close()


def write_line(text: str, stream: TextIO | None = None) -> None:
    """Print one log line without tearing a bar that is showing (tqdm.write)."""
    tqdm.write(text, file=sys.stderr if stream is None else stream)
