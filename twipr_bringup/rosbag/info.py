"""twipr-bag-info BAG: what ``ros2 bag info`` prints, for our MCAP bags (folder or file).

Prints files (all files of a split bag), size, storage, duration, start/end, message
count, chunk compression, the run context (PI design, seed, clock, layout, goals, version,
command line: the ``twipr_run`` record) and, per topic, type, count, rate and
serialization format. ``--check`` also reads and CRC-checks every chunk. Bad bags give
one error line and exit code 2, never a traceback.
"""

from __future__ import annotations

import sys
import warnings
from collections.abc import Sequence
from datetime import UTC, datetime

from twipr_bringup.bag.lock import live_writer
from twipr_bringup.bag.reader import BagError, BagReader, BagTruncatedWarning
from twipr_bringup.bag.run_info import describe
from twipr_bringup.bag.writer import STATUS_KEY, STATUS_RECORDING
from twipr_msgs_py.cli import OneLineParser, quiet_cli


def _size(n: float) -> str:
    for unit in ("B", "KiB", "MiB", "GiB"):
        if n < 1024 or unit == "GiB":
            return f"{n:.1f} {unit}" if unit != "B" else f"{int(n)} B"
        n /= 1024
    return f"{n} B"


def _time(ns: int) -> str:
    # sim-time bags start near 0: show seconds; wall-time bags also as a date
    s = f"{ns // 1_000_000_000}.{ns % 1_000_000_000:09d}"
    if ns > 1_000_000_000 * 3600 * 24 * 365:
        return f"{datetime.fromtimestamp(ns * 1e-9, tz=UTC).isoformat()} ({s})"
    return f"{s} s"


def format_info(r: BagReader, live_pid: int | None = None) -> str:
    """The info text of an opened bag (`live_pid`: the process still recording it)."""
    lines = [
        f"Files:             {', '.join(p.name for p in r.mcap_paths)}",
        f"Bag size:          {_size(r.size_bytes)}",
        "Storage id:        mcap",
        f"Duration:          {r.duration_ns // 1_000_000_000}."
        f"{r.duration_ns % 1_000_000_000:09d}s",
        f"Start:             {_time(r.start_ns)}",
        f"End:               {_time(r.end_ns)}",
        f"Messages:          {r.message_count}",
        f"Chunks:            {r.chunk_count} ({r.compression})"
        + (f", {_size(r.uncompressed_bytes)} -> {_size(r.compressed_bytes)}"
           if r.uncompressed_bytes else ""),
        f"Profile:           {r.profile} (written by {r.library})",
        f"Metadata:          {'metadata.yaml' if r.metadata is not None else 'none (mcap only)'}",
    ]
    if live_pid is not None:
        lines.append("Status:            RECORDING (the recorder"
                     + (f", pid {live_pid}," if live_pid > 0 else "") + " is still writing "
                     "it); showing what is on disk so far (its finished chunks)")
    elif r.truncated:
        lines.append("Status:            TRUNCATED (recorder did not finish the file); "
                     "showing the readable prefix (twipr-bag-reindex completes it)")
    elif ((r.metadata or {}).get("custom_data") or {}).get(STATUS_KEY) == STATUS_RECORDING:
        lines.append("Status:            metadata.yaml is from while recording (recorder "
                     "still running, or killed: twipr-bag-reindex)")
    run = describe(r.run_info)
    for i, text in enumerate(run):
        lines.append(("Run:               " if i == 0 else "                   ") + text)
    width = max((len(t) for t in r.topics), default=0)
    for i, (name, t) in enumerate(sorted(r.topics.items())):
        rate = f"{t.rate_hz:.1f} Hz" if t.rate_hz is not None else "-"
        head = "Topic information: " if i == 0 else "                   "
        lines.append(f"{head}Topic: {name:<{width}} | Type: {t.type} | Count: "
                     f"{t.message_count} | Rate: {rate} | Serialization Format: "
                     f"{t.serialization_format}")
    return "\n".join(lines)


@quiet_cli
def main(argv: Sequence[str] | None = None) -> int:
    from twipr_msgs_py.cli import is_project_warning

    p = OneLineParser(prog="twipr-bag-info", description=__doc__.splitlines()[0])
    p.add_argument("bag", help="bag folder or .mcap file")
    p.add_argument("--check", action="store_true",
                   help="also read every message and check chunk CRCs")
    args = p.parse_args(argv)
    caught: list[warnings.WarningMessage] = []
    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always", BagTruncatedWarning)
            r = BagReader(args.bag)
        live = live_writer(r.bag_dir) if r.bag_dir is not None else None
        for w in caught:
            if issubclass(w.category, BagTruncatedWarning) and live is not None:
                continue  # a live bag ends after its last finished chunk: not truncated
            if issubclass(w.category, BagTruncatedWarning) or is_project_warning(w):
                print(f"twipr-bag-info: warning: {w.message}", file=sys.stderr)
        print(format_info(r, live))
        listed = (r.metadata or {}).get("message_count")
        status = ((r.metadata or {}).get("custom_data") or {}).get(STATUS_KEY)
        if (live is None and not r.truncated and status != STATUS_RECORDING
                and isinstance(listed, int) and listed != r.message_count):
            print(f"twipr-bag-info: warning: metadata.yaml lists {listed} messages, the "
                  f"files hold {r.message_count}: files replaced or damaged after "
                  "recording", file=sys.stderr)
            return 1
        if args.check:
            n = sum(1 for _ in r.messages(decode="raw"))
            print(f"Check:             {n} messages read, chunk CRCs OK")
    except BagError as exc:
        print(f"twipr-bag-info: error: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:
        print(f"twipr-bag-info: error: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
