"""Is a recording complete? What the nodes say they published against the bag on disk.

Every graph node logs ``published: /topic=N ...`` when it stops
(`twipr_msgs_py.node.graph_node.GraphNode.report_published`; the recorder logs the
recorded topics it publishes itself). `PublishedTally` adds those lines up, and
`compare_recording` sets them against the message counts of the closed bag, read from
its files. Two things are not compared, because no reader can have them:

- /diagnostics: every node reports from its start on the wall clock, before the
  recorder's reader has matched it (a volatile topic, REFERENCE §10);
- the plant's one /clock announce at 0, sent as its publisher is created, before any
  reader has matched (so /clock may be exactly one short).
"""

from __future__ import annotations

import re
import warnings
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path

from twipr_msgs_py.topics import CLOCK, DIAGNOSTICS

__all__ = ["PublishedTally", "RecordingCheck", "compare_recording", "parse_published"]

_PUBLISHED = re.compile(r"\[(\w+)\]: published: (.*)$")
NOT_COMPARED = (DIAGNOSTICS.name,)
ANNOUNCES = {CLOCK.name: 1}  # sent before any reader can have matched: may be missing


def parse_published(line: str) -> tuple[str, dict[str, int]] | None:
    """(node, {topic: messages}) of a ``[node]: published: /t=N ...`` log line, else None."""
    m = _PUBLISHED.search(line)
    if m is None:
        return None
    counts: dict[str, int] = {}
    for tok in m.group(2).split():
        topic, _, n = tok.rpartition("=")
        if topic and n.isdigit():
            counts[topic] = counts.get(topic, 0) + int(n)
    return m.group(1), counts


@dataclass
class PublishedTally:
    """The ``published:`` lines of a run, added up per topic (`feed` each log line)."""

    counts: dict[str, int] = field(default_factory=dict)
    nodes: list[str] = field(default_factory=list)  # one entry per line (a node twice: twice)

    def feed(self, _label: str, line: str) -> None:
        got = parse_published(line)
        if got is None:
            return
        node, counts = got
        self.nodes.append(node)
        for topic, n in counts.items():
            self.counts[topic] = self.counts.get(topic, 0) + n


@dataclass(frozen=True)
class RecordingCheck:
    """The verdict: `complete`, the messages compared, and a one-line `summary`."""

    complete: bool
    compared: int
    summary: str


def compare_recording(bag_dir: str | Path, tally: PublishedTally,
                      nodes: Iterable[str]) -> RecordingCheck:
    """Compare the closed bag at `bag_dir` with what `nodes` (each once) said they
    published. Not complete when a node did not report (died, killed), reported twice
    (respawned), or a compared topic's count on disk differs."""
    from twipr_bringup.bag.reader import BagError, BagReader, BagTruncatedWarning

    nodes = list(nodes)
    missing = [n for n in nodes if n not in tally.nodes]
    twice = sorted({n for n in tally.nodes if tally.nodes.count(n) > 1})
    if missing or twice:
        why = (f"no 'published' line from {', '.join(missing)}" if missing else
               f"{', '.join(twice)} ran more than once (respawned)")
        return RecordingCheck(False, 0, f"recording NOT verified: {why}, so what was "
                              "published is not known")
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", BagTruncatedWarning)
            reader = BagReader(bag_dir)
    except (BagError, OSError) as exc:
        return RecordingCheck(False, 0, f"recording NOT verified: cannot read the bag: {exc}")
    disk = {name: t.message_count for name, t in reader.topics.items()}
    lost: list[str] = []
    compared = 0
    for topic, n in sorted(tally.counts.items()):
        if topic in NOT_COMPARED or topic not in disk:
            continue  # not recorded (the recorder's own progress reports)
        short = n - disk[topic]
        if short and not 0 <= short <= ANNOUNCES.get(topic, 0):
            lost.append(f"{topic} {disk[topic]} on disk of {n} published")
        compared += disk[topic]
    if reader.truncated:
        lost.append("a file of the bag is truncated")
    if lost:
        return RecordingCheck(False, compared, "recording INCOMPLETE: " + "; ".join(lost))
    return RecordingCheck(True, compared, f"recording complete: the {compared} messages the "
                          f"nodes published are on disk, nothing lost (not compared: "
                          f"{', '.join(NOT_COMPARED)}, published from each node's start)")
