"""Write serialized (CDR) messages into a rosbag2-layout MCAP bag folder.

Design notes: docs/internals.md (twipr_bringup.bag.writer).
"""

from __future__ import annotations

import os
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from mcap.writer import CompressionType, Writer

from twipr_bringup.bag.lock import LOCK_FILE, BagLock, BagLockedError
from twipr_bringup.bag.metadata import (
    build_metadata,
    dump_metadata,
    dump_qos_profiles,
    file_entry,
    topic_entry,
    write_metadata,
)
from twipr_bringup.bag.schema import (
    MESSAGE_ENCODING,
    SCHEMA_ENCODING,
    message_definition,
    normalize_type,
    type_description_hash,
)
from twipr_msgs_py.errors import TwiprError

DEFAULT_CHUNK_SIZE = 1024 * 1024  # [bytes] uncompressed chunk size before it is written
_COMPRESSION = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4,
                "none": CompressionType.NONE, "": CompressionType.NONE}


# custom_data key of the bag's state: "recording" in the metadata.yaml written while the
# bag is open (a bag left so was not finished: twipr-bag-reindex), "complete" once closed.
STATUS_KEY = "twipr_bag_status"
STATUS_RECORDING = "recording"


class BagWriteError(TwiprError, ValueError):
    """The bag cannot be created or a write is invalid (unknown topic, closed bag...)."""


def mcap_file_name(bag_dir: str | Path, index: int = 0) -> str:
    """rosbag2's name for file `index` of bag folder DIR: ``DIR_<index>.mcap``."""
    return f"{Path(bag_dir).resolve().name}_{int(index)}.mcap"


def prepare_bag_dir(bag_dir: str | Path, *, overwrite: bool = False, resume: bool = False,
                    create: bool = True) -> bool:
    """Check (and with `create`, make) the folder of a new bag; True if `resume` finds
    files to go on after.

    Raises
    ------
    BagWriteError : the path is a file, holds a bag (without `overwrite` or `resume`), is
        being recorded by a live process, or cannot be created (one line).
    """
    from twipr_bringup.bag.lock import live_writer

    d = Path(bag_dir)
    if d.exists() or d.is_symlink():
        if not d.is_dir():
            raise BagWriteError(f"{d} exists and is not a directory")
        pid = live_writer(d)
        if pid is not None:
            raise BagWriteError(f"{d} is being recorded by a live process"
                                + (f" (pid {pid})" if pid > 0 else ""))
        if resume and any(d.glob("*.mcap")):
            return True
        if any(p.name != LOCK_FILE for p in d.iterdir()) and not overwrite:
            raise BagWriteError(f"{d} already contains files; choose a new folder "
                                "(bags are never overwritten silently)")
        return False
    for parent in d.parents:  # the first existing ancestor must be a writable folder
        if parent.exists():
            if not parent.is_dir():
                raise BagWriteError(f"cannot create bag folder {d}: {parent} is not a "
                                    "directory")
            if not os.access(parent, os.W_OK | os.X_OK):
                raise BagWriteError(f"cannot create bag folder {d}: {parent} is not "
                                    "writable")
            break
    if create:
        try:
            d.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise BagWriteError(f"cannot create bag folder {d}: {exc.strerror or exc}"
                                ) from exc
    return False


class _Topic:
    __slots__ = ("channel_id", "count", "first_ns", "last_ns", "layout", "name", "qos",
                 "trimmed", "type", "type_hash", "untrimmable")

    def __init__(self, name: str, type_name: str, channel_id: int, qos: list[Any],
                 type_hash: str) -> None:
        self.name, self.type, self.channel_id = name, type_name, channel_id
        self.qos, self.type_hash = qos, type_hash
        self.count = 0
        self.first_ns = -1
        self.last_ns = -1
        self.layout: Any = None  # CdrLayout of the type (exact CDR), None: written as given
        self.trimmed = 0  # messages written without the bytes after their encoding
        self.untrimmable = 0  # messages whose encoded length could not be computed


def _layout(type_name: str) -> Any:
    """CdrLayout of a message type, None if its Python class is not installed."""
    from twipr_msgs_py.cdr import CdrError, CdrLayout
    from twipr_msgs_py.msg_types import MessageTypeError, message_class

    try:
        return CdrLayout(message_class(type_name))
    except (MessageTypeError, CdrError):
        return None


class _File:
    """One MCAP file of the bag: path, writer, and what was written into it."""

    __slots__ = ("count", "first_ns", "last_ns", "name", "path", "start_ns", "stream",
                 "writer")

    def __init__(self, name: str, path: Path, stream: Any, writer: Writer) -> None:
        self.name, self.path, self.stream, self.writer = name, path, stream, writer
        self.count = 0
        self.start_ns = -1  # log time of the first message written (the duration split)
        self.first_ns = -1  # earliest log time in the file
        self.last_ns = -1

    def entry(self) -> dict[str, Any]:
        return file_entry(self.name, max(self.first_ns, 0), max(self.last_ns, 0), self.count)


class BagWriter:
    """rosbag2-compatible MCAP bag writer.

    ``BagWriter(bag_dir, chunk_size=1 MiB, compression="zstd", overwrite=False,
    max_bag_size=0, max_bag_duration=0)``; then `add_topic` for each topic, `write`
    serialized CDR bytes with log/publish times [ns], and `close` (or use it as a context
    manager). ``bag_dir`` may exist only if empty (or with ``overwrite=True``, which
    replaces an earlier bag there). ``custom_data`` (metadata.yaml) and ``records`` (MCAP
    metadata records, name -> {key: value}, written into every file when it is opened and
    again, as they are then, when it is finished) may be changed until `close`.
    ``resume=True`` goes on in a bag folder that already holds files (a respawned
    recorder): the new files are numbered after the last one
    there, and metadata.yaml lists the earlier files first (with their entries from the
    old metadata.yaml where it has them).
    """

    def __init__(
        self,
        bag_dir: str | Path,
        *,
        chunk_size: int = DEFAULT_CHUNK_SIZE,
        compression: str = "zstd",
        overwrite: bool = False,
        library: str = "twipr",
        max_bag_size: int = 0,
        max_bag_duration: float = 0.0,
        metadata_period: float = 5.0,
        custom_data: Mapping[str, str] | None = None,
        records: Mapping[str, Mapping[str, str]] | None = None,
        exact_cdr: bool = True,
        resume: bool = False,
    ) -> None:
        self.bag_dir = Path(bag_dir)
        self._previous: list[dict[str, Any]] = []  # file entries of an earlier recorder
        self._first_index = 0  # index of this writer's first file
        self.exact_cdr = bool(exact_cdr)
        if compression not in _COMPRESSION:
            raise BagWriteError(f"compression must be one of zstd, lz4, none; got {compression!r}")
        if int(chunk_size) <= 0:
            raise BagWriteError(f"chunk_size must be > 0 bytes, got {chunk_size}")
        if int(max_bag_size) < 0 or not float(max_bag_duration) >= 0:
            raise BagWriteError("max_bag_size and max_bag_duration must be >= 0 (0 = no limit)")
        if prepare_bag_dir(self.bag_dir, overwrite=overwrite, resume=resume):
            self._resume_entries()
        try:
            self._lock: BagLock | None = BagLock(self.bag_dir)
        except (BagLockedError, OSError) as exc:
            raise BagWriteError(f"cannot lock bag folder {self.bag_dir}: {exc}") from exc
        if overwrite and not resume:
            for old in self.bag_dir.glob("*.mcap"):
                old.unlink()
            (self.bag_dir / "metadata.yaml").unlink(missing_ok=True)
        self.compression = compression if compression != "" else "none"
        self._chunk_size = int(chunk_size)
        self._library = library
        self.max_bag_size = int(max_bag_size)
        self._max_ns = round(float(max_bag_duration) * 1e9)
        self._metadata_period = float(metadata_period)
        self.custom_data: dict[str, str] = dict(custom_data or {})
        self.records: dict[str, dict[str, str]] = {k: dict(v) for k, v in (records or {}
                                                                              ).items()}
        self._schemas: dict[str, int] = {}
        self._topics: dict[str, _Topic] = {}
        self._by_channel: dict[int, _Topic] = {}
        self._done: list[_File] = []
        self._start_ns = -1
        self._end_ns = -1
        self._closed = False
        self.wall_start = time.time()
        try:
            self._file = self._open_file(self._first_index)
            self._last_metadata = time.monotonic()
            self.write_metadata()
        except OSError as exc:  # e.g. a full disk: nothing written, nothing locked
            self._lock.release()
            raise BagWriteError(f"cannot write bag {self.bag_dir}: {exc}") from exc

    # -- files --------------------------------------------------------------------------
    def _resume_entries(self) -> None:
        """Entries of the files already in the folder; this writer numbers on after them."""
        from twipr_bringup.bag.metadata import MetadataError, read_metadata

        def index(p: Path) -> int:
            tail = p.stem.rsplit("_", 1)[-1]
            return int(tail) if tail.isdigit() else -1

        old = sorted(self.bag_dir.glob("*.mcap"), key=index)
        try:
            listed = {f.get("path"): dict(f) for f in read_metadata(self.bag_dir).get(
                "files") or [] if isinstance(f, Mapping)}
        except MetadataError:
            listed = {}
        self._previous = [listed.get(p.name) or file_entry(p.name, 0, 0, 0) for p in old]
        self._first_index = max(index(p) for p in old) + 1

    def _open_file(self, index: int) -> _File:
        name = mcap_file_name(self.bag_dir, index)
        path = self.bag_dir / name
        stream = open(path, "wb")
        writer = Writer(stream, chunk_size=self._chunk_size,
                        compression=_COMPRESSION[self.compression])
        writer.start(profile="ros2", library=self._library)
        f = _File(name, path, stream, writer)
        # rosbag2 reads the bag's metadata version from this record when it opens a lone
        # .mcap; without it, it would parse the v9 QoS strings as v8 integers.
        writer.add_metadata("rosbag2", {"serialized_metadata": dump_metadata(
            build_metadata(name, [], 0, 0))})
        # the run context at the start of the file too (again, up to date, at its end): the
        # prefix a killed recorder leaves still says which run it holds
        for rec_name, rec in self.records.items():
            writer.add_metadata(rec_name, {str(k): str(v) for k, v in rec.items()})
        schemas: dict[str, int] = {}
        for t in self._topics.values():  # every file knows every topic (as rosbag2)
            if t.type not in schemas:
                schemas[t.type] = writer.register_schema(
                    name=t.type, encoding=SCHEMA_ENCODING,
                    data=message_definition(t.type).encode())
            cid = writer.register_channel(
                topic=t.name, message_encoding=MESSAGE_ENCODING, schema_id=schemas[t.type],
                metadata=self._channel_metadata(t))
            if cid != t.channel_id:  # registration order is the same in every file
                raise BagWriteError(f"channel id of {t.name} changed across split files")
        if self._topics:
            self._schemas = schemas
        return f

    def _finish_file(self, final_info: Mapping[str, Any]) -> None:
        f = self._file
        f.writer.add_metadata("rosbag2", {"serialized_metadata": dump_metadata(final_info)})
        for name, rec in self.records.items():
            f.writer.add_metadata(name, {str(k): str(v) for k, v in rec.items()})
        f.writer.finish()
        f.stream.flush()
        os.fsync(f.stream.fileno())
        f.stream.close()
        self._done.append(f)

    def split(self) -> None:
        """Finish the current file and continue in the next one (``DIR_<n+1>.mcap``)."""
        self._check_open()
        self._finish_file(self.metadata())
        self._file = self._open_file(self._first_index + len(self._done))
        self.write_metadata()

    @property
    def path(self) -> Path:
        """The file being written."""
        return self._file.path

    @property
    def file_name(self) -> str:
        return self._file.name

    @property
    def paths(self) -> list[Path]:
        """Every file of the bag so far, in order."""
        return [f.path for f in self._done] + ([] if self._closed else [self._file.path])

    @property
    def _stream(self) -> Any:  # the current file's stream (tests simulate crashes with it)
        return self._file.stream

    # -- topics -------------------------------------------------------------------------
    @staticmethod
    def _channel_metadata(t: _Topic) -> dict[str, str]:
        return {"offered_qos_profiles": dump_qos_profiles(t.qos), "topic_type_hash": t.type_hash}

    def add_topic(
        self,
        name: str,
        type_name: str,
        offered_qos_profiles: Sequence[Any] = (),
        type_hash: str | None = None,
    ) -> int:
        """Register a topic (schema + channel) and return its MCAP channel id.

        ``type_name`` is "pkg/msg/Type"; ``offered_qos_profiles`` are rclpy QoSProfiles or
        rosbag2 QoS mappings (stored in the channel metadata and metadata.yaml).
        Adding the same topic with the same type again returns the existing id.
        """
        self._check_open()
        type_name = normalize_type(type_name)
        known = self._topics.get(name)
        if known is not None:
            if known.type != type_name:
                raise BagWriteError(
                    f"topic {name} already recorded as {known.type}, not {type_name}"
                )
            return known.channel_id
        writer = self._file.writer
        schema_id = self._schemas.get(type_name)
        if schema_id is None:
            schema_id = writer.register_schema(
                name=type_name, encoding=SCHEMA_ENCODING,
                data=message_definition(type_name).encode(),
            )
            self._schemas[type_name] = schema_id
        qos = list(offered_qos_profiles)
        th = type_description_hash(type_name) if type_hash is None else type_hash
        topic = _Topic(name, type_name, 0, qos, th)
        if self.exact_cdr and type_name.count("/") == 2:
            topic.layout = _layout(type_name)
        topic.channel_id = writer.register_channel(
            topic=name, message_encoding=MESSAGE_ENCODING, schema_id=schema_id,
            metadata=self._channel_metadata(topic),
        )
        self._topics[name] = topic
        self._by_channel[topic.channel_id] = topic
        return topic.channel_id

    def has_topic(self, name: str) -> bool:
        return name in self._topics

    # -- messages -----------------------------------------------------------------------
    def write(
        self,
        topic: str | int,
        data: bytes,
        log_time_ns: int,
        publish_time_ns: int | None = None,
        sequence: int = 0,
    ) -> None:
        """Append one serialized message; ``topic`` is a name or a channel id from add_topic."""
        t = self._by_channel.get(topic) if isinstance(topic, int) else self._topics.get(topic)
        if t is None:
            raise BagWriteError(f"unknown topic {topic!r}: call add_topic first")
        if self._closed:
            raise BagWriteError(f"bag {self.bag_dir} is closed")
        log_time_ns = int(log_time_ns)
        if log_time_ns < 0:
            raise BagWriteError(f"log time must be >= 0 ns, got {log_time_ns}")
        if t.layout is not None:  # write exactly the encoding, whoever made the bytes
            try:
                n = t.layout.length(data)
            except ValueError:  # CdrError: not sizeable, written as given
                t.untrimmable += 1
            else:
                if n != len(data):
                    data = data[:n]
                    t.trimmed += 1
        f = self._file
        if f.count and (
            (self._max_ns and log_time_ns - f.start_ns >= self._max_ns)
            or (self.max_bag_size and f.stream.tell() >= self.max_bag_size)
        ):
            self.split()
            f = self._file
        if not f.count:
            f.start_ns = log_time_ns
        f.writer.add_message(
            channel_id=t.channel_id, log_time=log_time_ns, data=data,
            publish_time=log_time_ns if publish_time_ns is None else int(publish_time_ns),
            sequence=sequence,
        )
        f.count += 1
        if f.first_ns < 0 or log_time_ns < f.first_ns:
            f.first_ns = log_time_ns
        if log_time_ns > f.last_ns:
            f.last_ns = log_time_ns
        t.count += 1
        if t.first_ns < 0:
            t.first_ns = log_time_ns
        t.last_ns = log_time_ns
        if self._start_ns < 0 or log_time_ns < self._start_ns:
            self._start_ns = log_time_ns
        if log_time_ns > self._end_ns:
            self._end_ns = log_time_ns

    @property
    def counts(self) -> dict[str, int]:
        """Messages written per topic."""
        return {name: t.count for name, t in self._topics.items()}

    @property
    def trimmed(self) -> dict[str, int]:
        """Messages per topic that came with bytes after their CDR encoding (cut off)."""
        return {name: t.trimmed for name, t in self._topics.items() if t.trimmed}

    @property
    def untrimmable(self) -> dict[str, int]:
        """Messages per topic whose encoded length could not be computed (written as is)."""
        return {name: t.untrimmable for name, t in self._topics.items() if t.untrimmable}

    @property
    def message_count(self) -> int:
        return sum(t.count for t in self._topics.values())

    def flush(self) -> None:
        """Finish the open chunk and push it to the OS (readable after a crash from here);
        every `metadata_period` seconds also rewrite metadata.yaml."""
        self._check_open()
        self._file.writer.flush()
        self._file.stream.flush()
        if self._metadata_period > 0 and (
            time.monotonic() - self._last_metadata >= self._metadata_period
        ):
            self.write_metadata()

    def metadata(self, custom_data: Mapping[str, str] | None = None) -> dict[str, Any]:
        """The rosbag2 metadata mapping for what has been written so far."""
        topics = [
            topic_entry(t.name, t.type, t.count, t.qos, t.type_hash) for t in self._topics.values()
        ]
        files = [*self._previous, *(f.entry() for f in self._done)]
        if not self._closed:
            files.append(self._file.entry())
        custom = dict(self.custom_data)
        custom.update(custom_data or {})
        custom.setdefault(STATUS_KEY, "complete" if self._closed else STATUS_RECORDING)
        return build_metadata(files, topics, max(self._start_ns, 0), max(self._end_ns, 0),
                              custom)

    def write_metadata(self) -> dict[str, Any]:
        """Write metadata.yaml for what has been written so far (cheap: one small file)."""
        info = self.metadata()
        write_metadata(self.bag_dir, info)
        self._last_metadata = time.monotonic()
        return info

    def close(self, custom_data: Mapping[str, str] | None = None) -> dict[str, Any]:
        """Finish the MCAP (summary, indexes, statistics), write metadata.yaml; idempotent."""
        if self._closed:
            return self.metadata(custom_data)
        if custom_data:
            self.custom_data.update(custom_data)
        try:
            self._finish_file(self.metadata())
            self._closed = True
            info = self.metadata()
            write_metadata(self.bag_dir, info)
        except BaseException:
            self.abort()
            raise
        self._release()
        return info

    def abort(self) -> None:
        """Stop writing after a failed write (a full disk, an I/O error): close the file
        as it is (readable up to its last finished chunk, twipr-bag-reindex completes it)
        and drop the lock; never raises."""
        if not self._closed:
            self._closed = True
            self._done.append(self._file)
            try:
                self._file.stream.close()
            except OSError:
                pass
        self._release()

    def _release(self) -> None:
        if self._lock is not None:
            self._lock.release()
            self._lock = None

    @property
    def bytes_written(self) -> int:
        """Bytes in the files of this writer so far (the open one up to its position)."""
        done = 0
        for f in self._done:
            try:
                done += f.path.stat().st_size
            except OSError:
                pass
        if not self._closed:
            try:
                done += self._file.stream.tell()
            except (OSError, ValueError):
                pass
        return done

    @property
    def closed(self) -> bool:
        return self._closed

    def _check_open(self) -> None:
        if self._closed:
            raise BagWriteError(f"bag {self.bag_dir} is closed")

    def __enter__(self) -> BagWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
