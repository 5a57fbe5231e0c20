"""Write serialized (CDR) messages into a rosbag2-layout MCAP bag folder.

``BagWriter(DIR)`` creates ``DIR/<name>_0.mcap`` (profile ``ros2``, schemas ``ros2msg``,
message encoding ``cdr``, zstd-compressed chunks with message indexes, chunk index,
statistics and summary offsets) and, on `close`, ``DIR/metadata.yaml`` (rosbag2 version 9)
plus the ``rosbag2`` metadata record inside the MCAP. Chunks are small (1 MiB by default)
and `flush` finishes the open chunk, so after a hard kill every finished chunk stays
readable. Not thread-safe: one thread writes. No rclpy import here.
"""

from __future__ import annotations

import os
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from mcap.writer import CompressionType, Writer

from twipr_bringup.bag.metadata import (
    build_metadata,
    dump_metadata,
    dump_qos_profiles,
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

DEFAULT_CHUNK_SIZE = 1024 * 1024  # [bytes] uncompressed chunk size before it is written
_COMPRESSION = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4,
                "none": CompressionType.NONE, "": CompressionType.NONE}


class BagWriteError(ValueError):
    """The bag cannot be created or a write is invalid (unknown topic, closed bag...)."""


def mcap_file_name(bag_dir: str | Path) -> str:
    """rosbag2's file name for the first (only) file of bag folder DIR: ``DIR_0.mcap``."""
    return f"{Path(bag_dir).resolve().name}_0.mcap"


class _Topic:
    __slots__ = ("channel_id", "count", "first_ns", "last_ns", "name", "qos", "type", "type_hash")

    def __init__(self, name: str, type_name: str, channel_id: int, qos: list[Any],
                 type_hash: str) -> None:
        self.name, self.type, self.channel_id = name, type_name, channel_id
        self.qos, self.type_hash = qos, type_hash
        self.count = 0
        self.first_ns = -1
        self.last_ns = -1


class BagWriter:
    """rosbag2-compatible MCAP bag writer.

    ``BagWriter(bag_dir, chunk_size=1 MiB, compression="zstd", overwrite=False)``; then
    `add_topic` for each topic, `write` serialized CDR bytes with log/publish times [ns],
    and `close` (or use it as a context manager). ``bag_dir`` may exist only if empty (or
    with ``overwrite=True``, which replaces an earlier bag there).
    """

    def __init__(
        self,
        bag_dir: str | Path,
        *,
        chunk_size: int = DEFAULT_CHUNK_SIZE,
        compression: str = "zstd",
        overwrite: bool = False,
        library: str = "twipr",
    ) -> None:
        self.bag_dir = Path(bag_dir)
        if compression not in _COMPRESSION:
            raise BagWriteError(f"compression must be one of zstd, lz4, none; got {compression!r}")
        if int(chunk_size) <= 0:
            raise BagWriteError(f"chunk_size must be > 0 bytes, got {chunk_size}")
        if self.bag_dir.exists():
            if not self.bag_dir.is_dir():
                raise BagWriteError(f"{self.bag_dir} exists and is not a directory")
            if any(self.bag_dir.iterdir()):
                if not overwrite:
                    raise BagWriteError(
                        f"{self.bag_dir} already contains files; choose a new folder "
                        "(bags are never overwritten silently)"
                    )
                for name in (mcap_file_name(self.bag_dir), "metadata.yaml"):
                    (self.bag_dir / name).unlink(missing_ok=True)
        try:
            self.bag_dir.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise BagWriteError(f"cannot create bag folder {self.bag_dir}: {exc}") from exc
        self.file_name = mcap_file_name(self.bag_dir)
        self.path = self.bag_dir / self.file_name
        self.compression = compression if compression != "" else "none"
        self._stream = open(self.path, "wb")
        self._writer = Writer(
            self._stream,
            chunk_size=int(chunk_size),
            compression=_COMPRESSION[compression],
        )
        self._writer.start(profile="ros2", library=library)
        self._schemas: dict[str, int] = {}
        self._topics: dict[str, _Topic] = {}
        self._by_channel: dict[int, _Topic] = {}
        self._start_ns = -1
        self._end_ns = -1
        self._closed = False
        self.wall_start = time.time()
        # rosbag2 reads the bag's metadata version from this record when it opens a lone
        # .mcap; without it, it would parse the v9 QoS strings as v8 integers.
        self._writer.add_metadata("rosbag2", {"serialized_metadata": dump_metadata(
            build_metadata(self.file_name, [], 0, 0))})

    # -- topics -------------------------------------------------------------------------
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
        schema_id = self._schemas.get(type_name)
        if schema_id is None:
            schema_id = self._writer.register_schema(
                name=type_name, encoding=SCHEMA_ENCODING,
                data=message_definition(type_name).encode(),
            )
            self._schemas[type_name] = schema_id
        qos = list(offered_qos_profiles)
        th = type_description_hash(type_name) if type_hash is None else type_hash
        channel_id = self._writer.register_channel(
            topic=name, message_encoding=MESSAGE_ENCODING, schema_id=schema_id,
            metadata={"offered_qos_profiles": dump_qos_profiles(qos), "topic_type_hash": th},
        )
        topic = _Topic(name, type_name, channel_id, qos, th)
        self._topics[name] = topic
        self._by_channel[channel_id] = topic
        return channel_id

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
        self._writer.add_message(
            channel_id=t.channel_id, log_time=log_time_ns, data=data,
            publish_time=log_time_ns if publish_time_ns is None else int(publish_time_ns),
            sequence=sequence,
        )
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
    def message_count(self) -> int:
        return sum(t.count for t in self._topics.values())

    def flush(self) -> None:
        """Finish the open chunk and push it to the OS (readable after a crash from here)."""
        self._check_open()
        self._writer.flush()
        self._stream.flush()

    def metadata(self, custom_data: Mapping[str, str] | None = None) -> dict[str, Any]:
        """The rosbag2 metadata mapping for what has been written so far."""
        topics = [
            topic_entry(t.name, t.type, t.count, t.qos, t.type_hash) for t in self._topics.values()
        ]
        return build_metadata(self.file_name, topics, max(self._start_ns, 0),
                              max(self._end_ns, 0), custom_data)

    def close(self, custom_data: Mapping[str, str] | None = None) -> dict[str, Any]:
        """Finish the MCAP (summary, indexes, statistics), write metadata.yaml; idempotent."""
        if self._closed:
            return self.metadata(custom_data)
        info = self.metadata(custom_data)
        self._writer.add_metadata("rosbag2", {"serialized_metadata": dump_metadata(info)})
        self._writer.finish()
        self._stream.flush()
        os.fsync(self._stream.fileno())
        self._stream.close()
        self._closed = True
        write_metadata(self.bag_dir, info)
        return info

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
