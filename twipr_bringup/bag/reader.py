"""Read rosbag2 MCAP bags: topics, counts, times, run context and messages (raw or decoded).

Design notes: docs/internals.md (twipr_bringup.bag.reader).
"""

from __future__ import annotations

import heapq
import io
import json
import os
import re
import struct
import warnings
from collections.abc import Iterable, Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, NamedTuple

from mcap.data_stream import ReadDataStream
from mcap.exceptions import McapError
from mcap.opcode import Opcode
from mcap.reader import SeekingReader
from mcap.records import Channel, Chunk, Message, Metadata, Schema
from mcap.stream_reader import CRCValidationError, breakup_chunk

from twipr_bringup.bag.metadata import MetadataError, parse_qos_profiles, read_metadata
from twipr_msgs_py.errors import TwiprError

MAGIC = b"\x89MCAP0\r\n"
_FOOTER_LEN = 1 + 8 + 20  # opcode + length + (summary_start, summary_offset_start, crc)
RUN_RECORD = "twipr_run"  # MCAP metadata record (and custom_data prefix) of the run context


class BagError(TwiprError, ValueError):
    """The bag is missing, not an MCAP/rosbag2 bag, or corrupted."""


class BagTruncatedWarning(UserWarning):
    """The MCAP file ends early (recorder killed); only its readable prefix is used."""


class BagMessage(NamedTuple):
    """One message: topic, log time [ns], payload (decoded object or raw CDR bytes), ..."""

    topic: str
    log_time_ns: int
    message: Any
    publish_time_ns: int
    type: str


@dataclass
class TopicInfo:
    """A recorded topic: name, type ("pkg/msg/Type"), message count, offered QoS, type hash."""

    name: str
    type: str
    message_count: int
    offered_qos_profiles: list[dict[str, Any]] = field(default_factory=list)
    type_description_hash: str = ""
    serialization_format: str = "cdr"
    first_ns: int | None = None
    last_ns: int | None = None

    @property
    def rate_hz(self) -> float | None:
        """Mean rate over the topic's own span [Hz] (None with fewer than 2 messages)."""
        if self.message_count < 2 or self.first_ns is None or self.last_ns is None:
            return None
        span = (self.last_ns - self.first_ns) * 1e-9
        return (self.message_count - 1) / span if span > 0 else None


def split_index(path: Path) -> tuple[int, str]:
    m = re.search(r"_(\d+)\.mcap$", path.name)
    return (int(m.group(1)) if m else -1, path.name)


def resolve_bag(path: str | Path) -> tuple[list[Path], Path | None]:
    """Bag folder or .mcap file -> (its mcap files in order, bag folder with metadata.yaml
    or None)."""
    p = Path(path)
    if not p.exists():
        raise BagError(f"bag not found: {p}")
    if p.is_dir():
        meta: dict[str, Any] | None = None
        if (p / "metadata.yaml").is_file():
            try:
                meta = read_metadata(p)
            except MetadataError as exc:
                raise BagError(str(exc)) from exc
            if meta.get("storage_identifier") not in (None, "mcap"):
                raise BagError(
                    f"{p}: storage {meta.get('storage_identifier')!r} is not supported "
                    "(only MCAP bags)"
                )
            listed = [p / rel for rel in meta.get("relative_file_paths") or []
                      if str(rel).endswith(".mcap") and (p / rel).is_file()]
            if listed:
                # files written after the last metadata.yaml update (killed recorder)
                extra = [f for f in sorted(p.glob("*.mcap"), key=split_index)
                         if f not in listed and split_index(f) > split_index(listed[-1])]
                return listed + extra, p
        files = sorted(p.glob("*.mcap"), key=split_index)
        if not files:
            raise BagError(f"{p}: no .mcap file in this folder")
        return files, p if (p / "metadata.yaml").is_file() else None
    if p.suffix != ".mcap":
        raise BagError(f"{p}: expected a bag folder or a .mcap file")
    folder = p.parent if (p.parent / "metadata.yaml").is_file() else None
    return [p], folder


class _Scan(NamedTuple):
    schemas: dict[int, Schema]
    channels: dict[int, Channel]
    messages: list[Message]
    metadata: list[Metadata]
    chunk_count: int
    good_bytes: int


def _scan_records(f: io.BufferedReader, size: int) -> tuple[_Scan, bool]:
    """Walk top-level records; stop at the first record that runs past the end of file.

    Returns the records read and whether the file was truncated. CRC or parse errors in a
    complete record mean corruption (BagError).
    """
    schemas: dict[int, Schema] = {}
    channels: dict[int, Channel] = {}
    messages: list[Message] = []
    metadata: list[Metadata] = []
    chunks = 0
    pos = len(MAGIC)
    f.seek(pos)
    truncated = True
    while pos + 9 <= size:
        head = f.read(9)
        opcode, length = struct.unpack("<BQ", head)
        if pos + 9 + length > size:
            break
        body = f.read(length)
        try:
            records: list[Any]
            if opcode == Opcode.CHUNK:
                chunk = Chunk.read(ReadDataStream(io.BytesIO(body)))
                records = breakup_chunk(chunk, validate_crc=True)
                chunks += 1
            elif opcode == Opcode.SCHEMA:
                records = [Schema.read(ReadDataStream(io.BytesIO(body)))]
            elif opcode == Opcode.CHANNEL:
                records = [Channel.read(ReadDataStream(io.BytesIO(body)))]
            elif opcode == Opcode.MESSAGE:
                records = [Message.read(ReadDataStream(io.BytesIO(body)), length)]
            elif opcode == Opcode.METADATA:
                records = [Metadata.read(ReadDataStream(io.BytesIO(body)))]
            elif opcode == Opcode.DATA_END:
                truncated = False  # complete data section; the summary is broken instead
                records = []
            else:
                records = []
        except CRCValidationError as exc:
            raise BagError(f"corrupted bag: record at byte {pos} fails its CRC check ({exc})"
                           ) from exc
        except Exception as exc:
            raise BagError(f"corrupted bag: cannot parse record (opcode {opcode:#x}) at byte "
                           f"{pos}: {exc}") from exc
        for r in records:
            if isinstance(r, Schema):
                schemas[r.id] = r
            elif isinstance(r, Channel):
                channels[r.id] = r
            elif isinstance(r, Message):
                messages.append(r)
            elif isinstance(r, Metadata):
                metadata.append(r)
        pos += 9 + length
        if opcode == Opcode.DATA_END:
            break
    return _Scan(schemas, channels, messages, metadata, chunks, pos), truncated


_STUB_MAX = 4096  # [bytes] a file this small without a readable header holds no message


def is_stub(path: Path) -> bool:
    """A file cut before its MCAP header was complete (recorder killed right after it
    created the file, e.g. at a split): nothing in it can be read."""
    size = os.path.getsize(path)
    if size >= _STUB_MAX:
        return False
    with open(path, "rb") as f:
        data = f.read()
    if len(data) < len(MAGIC):
        return MAGIC.startswith(data)
    if not data.startswith(MAGIC):
        return False
    if len(data) < len(MAGIC) + 9:
        return True
    opcode, length = struct.unpack_from("<BQ", data, len(MAGIC))
    return opcode == Opcode.HEADER and len(MAGIC) + 9 + length > len(data)


class McapFile:
    """One MCAP file of a bag, opened for reading (see the module docstring)."""

    def __init__(self, path: Path, metadata: Mapping[str, Any] | None = None) -> None:
        self.path = path
        self.size_bytes = os.path.getsize(path)
        self.truncated = False
        self._scan: _Scan | None = None
        self._summary: Any = None
        with open(path, "rb") as f:
            magic = f.read(len(MAGIC))
            if magic != MAGIC:
                raise BagError(f"{path}: not an MCAP file (bad magic {magic[:8]!r})")
            f.seek(0)
            reader = SeekingReader(f, validate_crcs=True)
            try:
                header = reader.get_header()
            except Exception as exc:
                raise BagError(f"{path}: corrupted MCAP header: {exc}") from exc
            self.profile, self.library = header.profile, header.library
            summary = None
            if self._footer_ok(f):
                try:
                    summary = reader.get_summary()
                except Exception as exc:
                    raise BagError(f"{path}: corrupted summary section: {exc}") from exc
            if summary is None or summary.statistics is None:
                scan, truncated = _scan_records(f, self.size_bytes)
                self._scan = scan
                self.truncated = truncated
                if truncated:
                    warnings.warn(
                        f"{path} is truncated (recorder stopped without finishing "
                        f"it): using the readable first {scan.good_bytes} of "
                        f"{self.size_bytes} bytes, {len(scan.messages)} messages "
                        "(twipr-bag-reindex completes it)",
                        BagTruncatedWarning, stacklevel=3,
                    )
                self._init_from_scan(scan, metadata)
                self.metadata_records = [(m.name, dict(m.metadata)) for m in scan.metadata]
            else:
                self._init_from_summary(summary)
                self.metadata_records = self._read_metadata_records(f, reader)

    @staticmethod
    def _read_metadata_records(f: Any, reader: SeekingReader) -> list[tuple[str, dict]]:
        try:
            return [(m.name, dict(m.metadata)) for m in reader.iter_metadata()]
        except Exception as exc:
            raise BagError(f"corrupted metadata record: {exc}") from exc

    @staticmethod
    def _footer_ok(f: Any) -> bool:
        f.seek(0, io.SEEK_END)
        size = f.tell()
        if size < len(MAGIC) * 2 + _FOOTER_LEN:
            return False
        f.seek(size - len(MAGIC))
        if f.read(len(MAGIC)) != MAGIC:
            return False
        f.seek(size - len(MAGIC) - _FOOTER_LEN)
        return f.read(1)[0] == Opcode.FOOTER

    def _topic_qos(self, channel: Channel) -> tuple[list[dict[str, Any]], str]:
        try:
            qos = parse_qos_profiles(channel.metadata.get("offered_qos_profiles", ""))
        except MetadataError:
            qos = []
        return qos, channel.metadata.get("topic_type_hash", "")

    def _init_from_summary(self, summary: Any) -> None:
        self._summary = summary
        stats = summary.statistics
        self._channels: dict[int, Channel] = dict(summary.channels)
        self._schemas: dict[int, Schema] = dict(summary.schemas)
        self.topics: dict[str, TopicInfo] = {}
        firsts: dict[int, int] = {}
        lasts: dict[int, int] = {}
        for ci in summary.chunk_indexes:  # per-topic span from chunk indexes (refined below)
            for cid in ci.message_index_offsets:
                firsts[cid] = min(firsts.get(cid, ci.message_start_time), ci.message_start_time)
                lasts[cid] = max(lasts.get(cid, ci.message_end_time), ci.message_end_time)
        for cid, ch in sorted(self._channels.items()):
            schema = self._schemas.get(ch.schema_id)
            qos, th = self._topic_qos(ch)
            self.topics[ch.topic] = TopicInfo(
                ch.topic, schema.name if schema else "", int(stats.channel_message_counts.get(
                    cid, 0)), qos, th, ch.message_encoding, firsts.get(cid), lasts.get(cid))
        self.message_count = int(stats.message_count)
        self.start_ns = int(stats.message_start_time) if self.message_count else 0
        self.end_ns = int(stats.message_end_time) if self.message_count else 0
        self.chunk_count = int(stats.chunk_count)
        comps = {ci.compression for ci in summary.chunk_indexes}
        self.compression = ",".join(sorted(c or "none" for c in comps)) or "none"
        self.compressed_bytes = sum(ci.compressed_size for ci in summary.chunk_indexes)
        self.uncompressed_bytes = sum(ci.uncompressed_size for ci in summary.chunk_indexes)
        self._refine_topic_spans()

    def _refine_topic_spans(self) -> None:
        """Exact first/last log time per topic from the message indexes (no decompression)."""
        from mcap.records import MessageIndex

        by_channel: dict[int, list[Any]] = {}
        for ci in self._summary.chunk_indexes:
            for cid in ci.message_index_offsets:
                by_channel.setdefault(cid, []).append(ci)
        with open(self.path, "rb") as f:
            for cid, cis in by_channel.items():
                ch = self._channels.get(cid)
                if ch is None:
                    continue
                times: list[int] = []
                for ci in (cis[0], cis[-1]) if len(cis) > 1 else cis:  # file order
                    try:
                        f.seek(ci.message_index_offsets[cid] + 9)
                        idx = MessageIndex.read(ReadDataStream(f))
                    except Exception:
                        continue
                    times.extend(t for t, _ in idx.records)
                if times:
                    self.topics[ch.topic].first_ns = min(times)
                    self.topics[ch.topic].last_ns = max(times)

    def _init_from_scan(self, scan: _Scan, metadata: Mapping[str, Any] | None) -> None:
        self._summary = None
        self._channels = dict(scan.channels)
        self._schemas = dict(scan.schemas)
        counts: dict[int, int] = {}
        firsts: dict[int, int] = {}
        lasts: dict[int, int] = {}
        for m in scan.messages:
            counts[m.channel_id] = counts.get(m.channel_id, 0) + 1
            firsts.setdefault(m.channel_id, m.log_time)
            lasts[m.channel_id] = m.log_time
        self.topics = {}
        for cid, ch in sorted(self._channels.items()):
            schema = self._schemas.get(ch.schema_id)
            qos, th = self._topic_qos(ch)
            self.topics[ch.topic] = TopicInfo(
                ch.topic, schema.name if schema else "", counts.get(cid, 0), qos, th,
                ch.message_encoding, firsts.get(cid), lasts.get(cid))
        times = [m.log_time for m in scan.messages]
        self.message_count = len(times)
        self.start_ns = min(times) if times else 0
        self.end_ns = max(times) if times else 0
        self.chunk_count = scan.chunk_count
        self.compression = "zstd" if scan.chunk_count else "none"
        self.compressed_bytes = 0
        self.uncompressed_bytes = 0
        # QoS from metadata.yaml when the channel had none
        for t in (metadata or {}).get("topics_with_message_count") or []:
            tm = t.get("topic_metadata", {})
            info = self.topics.get(tm.get("name"))
            if info is not None and not info.offered_qos_profiles:
                info.offered_qos_profiles = parse_qos_profiles(tm.get("offered_qos_profiles"))

    def schema_of(self, channel: Channel) -> Schema | None:
        return self._schemas.get(channel.schema_id)

    def channels(self) -> dict[int, Channel]:
        return dict(self._channels)

    def scanned(self) -> _Scan | None:
        """The records read by a scan (a file without a usable summary), else None."""
        return self._scan

    def raw(self, topics: set[str] | None, start_ns: int | None, end_ns: int | None
            ) -> Iterator[tuple[Channel, Message]]:
        """(channel, message) in log-time order (ties in file order)."""
        if self._scan is not None:
            ids = {cid for cid, ch in self._channels.items() if topics is None or
                   ch.topic in topics}
            msgs = [m for m in self._scan.messages if m.channel_id in ids
                    and (start_ns is None or m.log_time >= start_ns)
                    and (end_ns is None or m.log_time < end_ns)]
            msgs.sort(key=lambda m: m.log_time)  # stable: file order for equal times
            for m in msgs:
                yield self._channels[m.channel_id], m
            return
        with open(self.path, "rb") as f:
            reader = SeekingReader(f, validate_crcs=True)
            it = reader.iter_messages(
                topics=sorted(topics) if topics is not None else None,
                log_time_order=True, starting_at=start_ns, ending_before=end_ns,
            )
            while True:
                try:
                    item = next(it)
                except StopIteration:
                    return
                except CRCValidationError as exc:
                    raise BagError(f"corrupted bag {self.path}: a chunk fails its CRC "
                                   f"check ({exc})") from exc
                except (McapError, struct.error, ValueError, EOFError, OSError) as exc:
                    raise BagError(f"corrupted bag {self.path}: {exc}") from exc
                except Exception as exc:
                    raise BagError(f"corrupted bag {self.path}: {type(exc).__name__}: "
                                   f"{exc}") from exc
                _, channel, message = item
                yield channel, message


def _parse_run_value(v: str) -> Any:
    try:
        return json.loads(v)
    except (TypeError, ValueError):
        return v


def parse_run_info(record: Mapping[str, str]) -> dict[str, Any]:
    """A ``twipr_run`` record (key -> text; JSON where it parses) -> values."""
    return {str(k): _parse_run_value(v) for k, v in record.items()}


class BagReader:
    """A rosbag2 MCAP bag opened for reading (folder, split folder or one .mcap file).

    Attributes: ``mcap_paths`` (every file, in order), ``mcap_path`` (the first),
    ``files`` (`McapFile` per file), ``bag_dir`` (None for a lone file), ``metadata`` (the
    metadata.yaml mapping or None), ``topics`` (name -> TopicInfo, summed over the
    files), ``start_ns``, ``end_ns``, ``message_count``, ``chunk_count``,
    ``compression``, ``size_bytes``, ``truncated`` (a file without summary: only its
    readable prefix is used), ``profile``, ``library``, ``run_info`` (dict, empty if the
    bag has none).
    """

    def __init__(self, path: str | Path) -> None:
        self.mcap_paths, self.bag_dir = resolve_bag(path)
        self.mcap_path = self.mcap_paths[0]
        self.metadata: dict[str, Any] | None = None
        if self.bag_dir is not None:
            try:
                self.metadata = read_metadata(self.bag_dir)
            except MetadataError as exc:
                raise BagError(str(exc)) from exc
        stubs = [p for p in self.mcap_paths[1:] if is_stub(p)]
        for p in stubs:
            warnings.warn(f"{p} was cut before its header was written (recorder killed): "
                          "skipped (twipr-bag-reindex removes it)", BagTruncatedWarning,
                          stacklevel=2)
        self.mcap_paths = [p for p in self.mcap_paths if p not in stubs]
        self.mcap_path = self.mcap_paths[0]
        self.files = [McapFile(p, self.metadata) for p in self.mcap_paths]
        self.truncated_stubs = [p.name for p in stubs]
        first = self.files[0]
        self.profile, self.library = first.profile, first.library
        self.size_bytes = sum(f.size_bytes for f in self.files)
        self.truncated = any(f.truncated for f in self.files) or bool(stubs)
        self.topics: dict[str, TopicInfo] = {}
        for f in self.files:
            for name, t in f.topics.items():
                agg = self.topics.get(name)
                if agg is None:
                    self.topics[name] = TopicInfo(
                        t.name, t.type, t.message_count, list(t.offered_qos_profiles),
                        t.type_description_hash, t.serialization_format, t.first_ns,
                        t.last_ns)
                    continue
                agg.message_count += t.message_count
                if t.first_ns is not None:
                    agg.first_ns = t.first_ns if agg.first_ns is None else min(agg.first_ns,
                                                                               t.first_ns)
                if t.last_ns is not None:
                    agg.last_ns = t.last_ns if agg.last_ns is None else max(agg.last_ns,
                                                                            t.last_ns)
                if not agg.offered_qos_profiles:
                    agg.offered_qos_profiles = list(t.offered_qos_profiles)
        with_msgs = [f for f in self.files if f.message_count]
        self.message_count = sum(f.message_count for f in self.files)
        self.start_ns = min((f.start_ns for f in with_msgs), default=0)
        self.end_ns = max((f.end_ns for f in with_msgs), default=0)
        self.chunk_count = sum(f.chunk_count for f in self.files)
        comps = {c for f in self.files for c in f.compression.split(",") if f.chunk_count}
        self.compression = ",".join(sorted(comps)) or "none"
        self.compressed_bytes = sum(f.compressed_bytes for f in self.files)
        self.uncompressed_bytes = sum(f.uncompressed_bytes for f in self.files)
        self._summary = first._summary  # the first file's (tests poke at chunk indexes)
        self.run_info = self._run_info()

    def _run_info(self) -> dict[str, Any]:
        """The last ``twipr_run`` record of any file, else metadata.yaml's custom_data."""
        for f in reversed(self.files):
            recs = [r for name, r in f.metadata_records if name == RUN_RECORD]
            if recs:
                return parse_run_info(recs[-1])
        custom = (self.metadata or {}).get("custom_data") or {}
        prefix = RUN_RECORD + "."
        if isinstance(custom, Mapping):
            return parse_run_info({k[len(prefix):]: v for k, v in custom.items()
                                   if str(k).startswith(prefix)})
        return {}

    @property
    def duration_ns(self) -> int:
        return max(0, self.end_ns - self.start_ns)

    def message_definition(self, topic: str) -> str:
        """The stored ros2msg schema text of a topic."""
        for f in self.files:
            for ch in f.channels().values():
                schema = f.schema_of(ch)
                if ch.topic == topic and schema is not None:
                    return schema.data.decode()
        raise BagError(f"topic {topic} is not in {self.mcap_path}")

    # -- messages ----------------------------------------------------------------------
    def messages(
        self,
        topics: Iterable[str] | None = None,
        decode: str = "mcap",
        start_ns: int | None = None,
        end_ns: int | None = None,
    ) -> Iterator[BagMessage]:
        """Messages in log-time order (ties in file order), over every file of the bag.

        ``decode``: "raw" (CDR bytes), "mcap" (mcap-ros2-support objects, attribute access
        like ROS messages, no rclpy) or "rclpy" (real message classes). ``start_ns``/
        ``end_ns`` bound the log time [ns] (half-open).
        """
        if decode not in ("raw", "mcap", "rclpy"):
            raise BagError(f"decode must be 'raw', 'mcap' or 'rclpy', got {decode!r}")
        wanted = set(topics) if topics is not None else None
        decoders: dict[str, Any] = {}

        def one(i: int, f: McapFile) -> Iterator[BagMessage]:
            types: dict[int, str] = {}
            for cid, ch in f.channels().items():
                schema = f.schema_of(ch)
                types[cid] = schema.name if schema is not None else ""
            for channel, m in f.raw(wanted, start_ns, end_ns):
                tname = types.get(channel.id, "")
                if decode == "raw":
                    payload: Any = m.data
                else:
                    key = f"{channel.topic}\0{tname}"
                    dec = decoders.get(key)
                    if dec is None:
                        dec = self._decoder(f, channel, decode)
                        decoders[key] = dec
                    try:
                        payload = dec(m.data)
                    except Exception as exc:
                        raise BagError(f"cannot decode a {tname} message on {channel.topic} "
                                       f"at {m.log_time} ns: {exc}") from exc
                yield BagMessage(channel.topic, m.log_time, payload, m.publish_time, tname)

        its = [one(i, f) for i, f in enumerate(self.files)]
        if len(its) == 1:
            yield from its[0]
        else:  # split files may overlap a little in time: merge (stable across files)
            yield from heapq.merge(*its, key=lambda bm: bm.log_time_ns)

    @staticmethod
    def _decoder(f: McapFile, channel: Channel, decode: str) -> Any:
        schema = f.schema_of(channel)
        if schema is None:
            raise BagError(f"topic {channel.topic} has no schema; only raw reading works")
        if decode == "rclpy":
            from rclpy.serialization import deserialize_message

            from twipr_msgs_py.msg_types import message_class

            msg_class = message_class(schema.name)
            return lambda data: deserialize_message(data, msg_class)
        from mcap_ros2.decoder import DecoderFactory

        dec = DecoderFactory().decoder_for(channel.message_encoding, schema)
        if dec is None:
            raise BagError(f"topic {channel.topic}: no decoder for encoding "
                           f"{channel.message_encoding!r} / schema {schema.encoding!r}")
        return dec


def read_messages(
    path: str | Path, topics: Iterable[str] | None = None, decode: str = "mcap"
) -> Iterator[tuple[str, int, Any]]:
    """(topic, log_time_ns, message) of every message of a bag, in log-time order."""
    for m in BagReader(path).messages(topics=topics, decode=decode):
        yield m.topic, m.log_time_ns, m.message
