"""`twipr-bag-reindex BAG_DIR`: make the bag of a killed recorder complete again.

Like ``ros2 bag reindex``, but a file without its end (a recorder killed with SIGKILL
leaves the MCAP without summary, chunk indexes and footer, which strict readers such as
rosbags refuse: "File end magic is invalid") is rewritten, not just described: its
readable prefix (every finished chunk; the last, half-written chunk is lost) goes into a
new complete MCAP (same schemas, channels, messages in file order, metadata records;
summary, chunk and message indexes, statistics, footer), which replaces the file
atomically. Files that are complete are left as they are. Then metadata.yaml is written
for all files (topics, counts, QoS, per-file times) with the custom data the recorder had
written early (its run context) plus the goals found in the messages, and
``twipr_bag_status: reindexed``. Exit code 0 on success, 2 on a bad or damaged bag.
"""

from __future__ import annotations

import os
import sys
import warnings
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from mcap.writer import CompressionType, Writer

from twipr_bringup.bag import run_info as ri
from twipr_bringup.bag.lock import LOCK_FILE, live_writer
from twipr_bringup.bag.metadata import (
    build_metadata,
    dump_metadata,
    file_entry,
    topic_entry,
    write_metadata,
)
from twipr_bringup.bag.reader import (
    RUN_RECORD,
    BagError,
    BagTruncatedWarning,
    McapFile,
    is_stub,
    parse_run_info,
    resolve_bag,
    split_index,
)
from twipr_bringup.bag.writer import DEFAULT_CHUNK_SIZE, STATUS_KEY
from twipr_msgs_py.cli import OneLineParser, quiet_cli

GOAL_TOPIC = "/goal_pose"
PLAN_TOPIC = "/plan"


@dataclass
class ReindexResult:
    """What `reindex` did: files rewritten / kept / dropped, messages kept per file."""

    bag_dir: Path
    rewritten: list[str] = field(default_factory=list)
    kept: list[str] = field(default_factory=list)
    dropped: list[str] = field(default_factory=list)  # empty stubs without an MCAP header
    messages: dict[str, int] = field(default_factory=dict)
    metadata: dict[str, Any] = field(default_factory=dict)


def _rewrite(f: McapFile, dest: Path, info: dict[str, Any], records: list[tuple[str, dict]],
             chunk_size: int) -> None:
    """Write the scanned prefix of `f` as a complete MCAP at `dest`."""
    scan = f.scanned()
    assert scan is not None
    tmp = dest.with_name(dest.name + ".reindex-tmp")
    try:
        _write_complete(scan, f, tmp, info, records, chunk_size, dest.name)
    except BaseException as exc:  # a full disk: the original stays, no temp file left
        tmp.unlink(missing_ok=True)
        if isinstance(exc, OSError):
            raise BagError(f"cannot rewrite {dest.name}: {exc.strerror or exc} (the file "
                           "is left as it was)") from exc
        raise
    os.replace(tmp, dest)


def _write_complete(scan: Any, f: McapFile, tmp: Path, info: dict[str, Any],
                    records: list[tuple[str, dict]], chunk_size: int, name: str) -> None:
    with open(tmp, "wb") as out:
        w = Writer(out, chunk_size=chunk_size, compression=CompressionType.ZSTD)
        w.start(profile=f.profile, library=f.library)
        w.add_metadata("rosbag2", {"serialized_metadata": dump_metadata(
            build_metadata(name, [], 0, 0))})
        schema_ids: dict[int, int] = {}
        for sid, s in sorted(scan.schemas.items()):
            schema_ids[sid] = w.register_schema(name=s.name, encoding=s.encoding, data=s.data)
        channel_ids: dict[int, int] = {}
        for cid, ch in sorted(scan.channels.items()):
            channel_ids[cid] = w.register_channel(
                topic=ch.topic, message_encoding=ch.message_encoding,
                schema_id=schema_ids.get(ch.schema_id, 0), metadata=dict(ch.metadata))
        for m in scan.messages:
            w.add_message(channel_id=channel_ids[m.channel_id], log_time=m.log_time,
                          data=m.data, publish_time=m.publish_time, sequence=m.sequence)
        w.add_metadata("rosbag2", {"serialized_metadata": dump_metadata(info)})
        for name, rec in records:
            w.add_metadata(name, rec)
        w.finish()
        out.flush()
        os.fsync(out.fileno())


def _decoded(files: Sequence[McapFile], topic: str) -> list[tuple[int, Any]]:
    from mcap_ros2.decoder import DecoderFactory

    out: list[tuple[int, Any]] = []
    for f in files:
        decoders: dict[int, Any] = {}
        for ch, m in f.raw({topic}, None, None):
            dec = decoders.get(ch.id)
            if dec is None:
                schema = f.schema_of(ch)
                if schema is None:
                    break
                dec = decoders[ch.id] = DecoderFactory().decoder_for(ch.message_encoding,
                                                                     schema)
            try:
                out.append((m.log_time, dec(m.data)))
            except Exception:
                continue  # a goal we cannot decode is left out of the run context
    out.sort(key=lambda x: x[0])
    return out


def _goals(files: Sequence[McapFile]) -> list[dict[str, Any]]:
    """Goals of the run context: /goal_pose messages, else the /plan end poses."""
    goals = [ri.goal_entry(t, m) for t, m in _decoded(files, GOAL_TOPIC)]
    if goals:
        return goals
    out: list[dict[str, Any]] = []
    for t, m in _decoded(files, PLAN_TOPIC):
        if len(m.poses):
            e = ri.goal_entry(t, m.poses[-1], PLAN_TOPIC)
            if not ri.same_goal(out[-1] if out else None, e):
                out.append(e)
    return out


def reindex(bag_dir: str | Path, chunk_size: int = DEFAULT_CHUNK_SIZE) -> ReindexResult:
    """Complete every truncated file of the bag folder and rewrite its metadata.yaml."""
    d = Path(bag_dir)
    if not d.is_dir():
        raise BagError(f"{d}: expected a bag folder")
    pid = live_writer(d)
    if pid is not None:
        raise BagError(f"{d} is being recorded (writer pid {pid}, still running): "
                       "reindex it once the recorder has stopped")
    result = ReindexResult(d)
    try:
        paths, _ = resolve_bag(d)
    except BagError:  # an unreadable metadata.yaml: the files decide (it is rewritten)
        paths = sorted(d.glob("*.mcap"), key=split_index)
        if not paths:
            raise
    old_meta: dict[str, Any] = {}
    if (d / "metadata.yaml").is_file():
        from twipr_bringup.bag.metadata import MetadataError, read_metadata

        try:
            old_meta = read_metadata(d)
        except MetadataError:
            old_meta = {}  # a half-written or foreign metadata.yaml: rebuilt from the files
    files: list[McapFile] = []
    for p in paths:
        if is_stub(p):  # killed before the header was written: nothing to keep
            p.unlink()
            result.dropped.append(p.name)
            continue
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", BagTruncatedWarning)
            files.append(McapFile(p, old_meta or None))
    if not files:
        raise BagError(f"{d}: no readable .mcap file")

    # metadata of the whole bag (every file as it will be after the repair)
    topics: dict[str, dict[str, Any]] = {}
    qos: dict[str, list[dict[str, Any]]] = {}
    entries = []
    for f in files:
        for name, t in f.topics.items():
            e = topics.setdefault(name, {"type": t.type, "count": 0,
                                         "hash": t.type_description_hash})
            e["count"] += t.message_count
            if t.offered_qos_profiles and name not in qos:
                qos[name] = t.offered_qos_profiles
        entries.append(file_entry(f.path.name, f.start_ns, f.end_ns, f.message_count))
    for t in old_meta.get("topics_with_message_count") or []:  # topics without a message
        tm = t.get("topic_metadata") if isinstance(t, dict) else None
        if isinstance(tm, dict) and tm.get("name") and tm["name"] not in topics:
            topics[tm["name"]] = {"type": tm.get("type", ""), "count": 0,
                                  "hash": tm.get("type_description_hash", "")}
            qos[tm["name"]] = list(tm.get("offered_qos_profiles") or [])
    with_msgs = [f for f in files if f.message_count]
    start = min((f.start_ns for f in with_msgs), default=0)
    end = max((f.end_ns for f in with_msgs), default=0)
    custom = {str(k): str(v) for k, v in (old_meta.get("custom_data") or {}).items()}
    run = _run_info(files, custom)
    if run:
        run["goals"] = _goals(files)
        custom.update(ri.to_custom_data(run))
    custom[STATUS_KEY] = "reindexed"
    info = build_metadata(
        entries, [topic_entry(n, e["type"], e["count"], qos.get(n, []), e["hash"])
                  for n, e in topics.items()], start, end, custom)

    for f in files:
        if f.scanned() is None:
            result.kept.append(f.path.name)
        else:
            recs = [(n, r) for n, r in f.metadata_records if n not in ("rosbag2", RUN_RECORD)]
            if run:
                recs.append((RUN_RECORD, ri.to_record(run)))
            _rewrite(f, f.path, info, recs, chunk_size)
            result.rewritten.append(f.path.name)
        result.messages[f.path.name] = f.message_count
    try:
        write_metadata(d, info)
    except OSError as exc:
        raise BagError(f"cannot write {d / 'metadata.yaml'}: {exc.strerror or exc}") from exc
    (d / LOCK_FILE).unlink(missing_ok=True)  # the killed recorder's lock, free
    result.metadata = info
    return result


def _run_info(files: Sequence[McapFile], custom: dict[str, str]) -> dict[str, Any]:
    """The run context: the last twipr_run record of the files, else the custom_data."""

    for f in reversed(files):
        recs = [r for n, r in f.metadata_records if n == RUN_RECORD]
        if recs:
            return parse_run_info(recs[-1])
    prefix = ri.CUSTOM_PREFIX
    return parse_run_info({k[len(prefix):]: v for k, v in custom.items()
                           if k.startswith(prefix)})


@quiet_cli
def main(argv: Sequence[str] | None = None) -> int:
    """Console script twipr-bag-reindex."""
    p = OneLineParser(prog="twipr-bag-reindex",
                                description=__doc__.splitlines()[0].split(": ", 1)[1])
    p.add_argument("bag", help="bag folder (DIR with DIR_0.mcap ...)")
    p.add_argument("--chunk-size", type=int, default=DEFAULT_CHUNK_SIZE,
                   help="chunk size of rewritten files [bytes]")
    args = p.parse_args(argv)
    try:
        res = reindex(args.bag, args.chunk_size)
    except (BagError, OSError) as exc:
        print(f"twipr-bag-reindex: error: {exc}", file=sys.stderr)
        return 2
    for name in res.rewritten:
        print(f"{name}: rewritten as a complete MCAP with its {res.messages[name]} readable "
              "messages")
    for name in res.kept:
        print(f"{name}: complete, kept ({res.messages[name]} messages)")
    for name in res.dropped:
        print(f"{name}: empty (no MCAP header), removed")
    print(f"metadata.yaml: {res.metadata['message_count']} messages in "
          f"{len(res.metadata['relative_file_paths'])} file(s), "
          f"{len(res.metadata['topics_with_message_count'])} topics")
    return 0


if __name__ == "__main__":
    sys.exit(main())
