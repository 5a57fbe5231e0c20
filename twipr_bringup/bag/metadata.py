"""rosbag2 ``metadata.yaml`` (version 9, Jazzy) and QoS profiles in rosbag2's YAML form.

A bag folder is ``DIR/metadata.yaml`` + ``DIR/DIR_0.mcap`` (+ ``DIR_1.mcap`` ... when
split). The YAML layout matches what
rosbag2 (rosbag2_storage/yaml.hpp, qos.cpp) writes for version 9: the top key
``rosbag2_bagfile_information``, ``storage_identifier: mcap``, times in integer nanoseconds,
``topics_with_message_count[].topic_metadata`` with ``offered_qos_profiles`` (a list of
mappings with lower-case policy names) and ``type_description_hash`` (RIHS01). The same
mapping, without the top key, goes into the MCAP file as the ``rosbag2`` metadata record
(``serialized_metadata``), which is how ``ros2 bag`` reads a lone ``.mcap``.
No rclpy import at module level (QoS conversion imports it lazily).
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

import yaml

from twipr_msgs_py.errors import TwiprError

METADATA_FILE = "metadata.yaml"
METADATA_VERSION = 9
STORAGE_ID = "mcap"
ROS_DISTRO = "jazzy"
_INFINITE_NS = 9223372036854775807  # RMW_DURATION_INFINITE [ns]


class MetadataError(TwiprError, ValueError):
    """metadata.yaml is missing, unreadable or not a rosbag2 bag description."""


def _duration_dict(value: Any) -> dict[str, int]:
    """rclpy Duration / int [ns] / {sec, nsec} -> {'sec': s, 'nsec': ns}."""
    if isinstance(value, Mapping):
        return {"sec": int(value.get("sec", 0)), "nsec": int(value.get("nsec", 0))}
    ns = int(getattr(value, "nanoseconds", value) or 0)
    if ns >= _INFINITE_NS:
        return {"sec": 9223372036, "nsec": 854775807}
    sec, nsec = divmod(ns, 1_000_000_000)
    return {"sec": sec, "nsec": nsec}


def _policy_name(value: Any) -> str:
    name = getattr(value, "name", None)
    return str(name if name is not None else value).lower()


def qos_to_dict(qos: Any) -> dict[str, Any]:
    """rclpy QoSProfile (or an already converted mapping) -> rosbag2 v9 QoS mapping."""
    if isinstance(qos, Mapping):
        return dict(qos)
    return {
        "history": _policy_name(qos.history),
        "depth": int(qos.depth),
        "reliability": _policy_name(qos.reliability),
        "durability": _policy_name(qos.durability),
        "deadline": _duration_dict(qos.deadline),
        "lifespan": _duration_dict(qos.lifespan),
        "liveliness": _policy_name(qos.liveliness),
        "liveliness_lease_duration": _duration_dict(qos.liveliness_lease_duration),
        "avoid_ros_namespace_conventions": bool(qos.avoid_ros_namespace_conventions),
    }


def qos_from_dict(d: Mapping[str, Any]) -> Any:
    """rosbag2 QoS mapping (v9 names or v<=8 integers) -> rclpy QoSProfile (for the player).

    Like ``ros2 bag play``: history keep_last, depth kept (at least 1); infinite or unset
    deadlines/lifespans stay default.
    """
    from rclpy.duration import Duration
    from rclpy.qos import (
        DurabilityPolicy,
        HistoryPolicy,
        LivelinessPolicy,
        QoSProfile,
        ReliabilityPolicy,
    )

    def policy(enum: Any, value: Any, default: Any) -> Any:
        try:
            if isinstance(value, int):
                return enum(value)
            return enum[str(value).upper()]
        except (KeyError, ValueError):
            return default

    def duration(v: Any) -> Duration | None:
        if not isinstance(v, Mapping):
            return None
        ns = int(v.get("sec", 0)) * 1_000_000_000 + int(v.get("nsec", 0))
        return None if ns <= 0 or ns >= _INFINITE_NS or v.get("sec", 0) >= 2**31 - 1 else (
            Duration(nanoseconds=ns)
        )

    kwargs: dict[str, Any] = {
        "history": HistoryPolicy.KEEP_LAST,
        "depth": int(d.get("depth") or 10),  # 0 = unknown (DDS discovery) -> 10
        "reliability": policy(ReliabilityPolicy, d.get("reliability"), ReliabilityPolicy.RELIABLE),
        "durability": policy(DurabilityPolicy, d.get("durability"), DurabilityPolicy.VOLATILE),
        "liveliness": policy(LivelinessPolicy, d.get("liveliness"), LivelinessPolicy.AUTOMATIC),
    }
    for key in ("deadline", "lifespan", "liveliness_lease_duration"):
        dur = duration(d.get(key))
        if dur is not None:
            kwargs[key] = dur
    return QoSProfile(**kwargs)


def parse_qos_profiles(value: Any) -> list[dict[str, Any]]:
    """offered_qos_profiles as stored (list, or YAML string in v<=8 / MCAP channels) -> list."""
    if value is None or value == "":
        return []
    if isinstance(value, str):
        try:
            value = yaml.safe_load(value)
        except yaml.YAMLError as exc:
            raise MetadataError(f"offered_qos_profiles is not valid YAML: {exc}") from exc
    if not isinstance(value, list):
        raise MetadataError("offered_qos_profiles must be a list of QoS mappings")
    return [dict(v) for v in value if isinstance(v, Mapping)]


def dump_qos_profiles(profiles: Iterable[Any]) -> str:
    """QoS list -> the YAML string rosbag2 puts into the MCAP channel's offered_qos_profiles."""
    items = [qos_to_dict(p) for p in profiles]
    return yaml.safe_dump(items, sort_keys=False, default_flow_style=False).strip() if items else ""


def topic_entry(
    name: str,
    type_name: str,
    message_count: int,
    offered_qos_profiles: Sequence[Any] = (),
    type_description_hash: str = "",
    serialization_format: str = "cdr",
) -> dict[str, Any]:
    """One element of ``topics_with_message_count``."""
    return {
        "topic_metadata": {
            "name": name,
            "type": type_name,
            "serialization_format": serialization_format,
            "offered_qos_profiles": [qos_to_dict(q) for q in offered_qos_profiles],
            "type_description_hash": type_description_hash,
        },
        "message_count": int(message_count),
    }


def file_entry(path: str, start_ns: int, end_ns: int, message_count: int) -> dict[str, Any]:
    """One element of ``files``: a bag file's first log time, span and message count."""
    n = int(message_count)
    return {
        "path": path,
        "starting_time": {"nanoseconds_since_epoch": int(start_ns) if n else 0},
        "duration": {"nanoseconds": max(0, int(end_ns) - int(start_ns)) if n else 0},
        "message_count": n,
    }


def build_metadata(
    files: str | Sequence[Mapping[str, Any]],
    topics: Sequence[Mapping[str, Any]],
    start_ns: int,
    end_ns: int,
    custom_data: Mapping[str, str] | None = None,
) -> dict[str, Any]:
    """The ``rosbag2_bagfile_information`` mapping of an MCAP bag.

    ``files`` is the one file's name, or `file_entry` mappings of every file of a split
    bag, in order; ``topics`` are `topic_entry` mappings; start/end are the first/last log
    time [ns] of the whole bag. Chunk compression lives inside the MCAP file, so
    compression_format/mode stay '' (as rosbag2 writes them for MCAP storage-level
    compression).
    """
    count = sum(int(t["message_count"]) for t in topics)
    duration = max(0, int(end_ns) - int(start_ns)) if count else 0
    start = int(start_ns) if count else 0
    if isinstance(files, str):
        entries = [file_entry(files, start, start + duration, count)]
    else:
        entries = [dict(f) for f in files]
    return {
        "version": METADATA_VERSION,
        "storage_identifier": STORAGE_ID,
        "duration": {"nanoseconds": duration},
        "starting_time": {"nanoseconds_since_epoch": start},
        "message_count": count,
        "topics_with_message_count": [dict(t) for t in topics],
        "compression_format": "",
        "compression_mode": "",
        "relative_file_paths": [f["path"] for f in entries],
        "files": entries,
        "custom_data": {str(k): str(v) for k, v in (custom_data or {}).items()},
        "ros_distro": ROS_DISTRO,
    }


_Dumper: Any = getattr(yaml, "CSafeDumper", yaml.SafeDumper)  # libyaml when available


def dump_metadata(info: Mapping[str, Any]) -> str:
    """YAML text of ``rosbag2_bagfile_information`` without the top key (MCAP record)."""
    return yaml.dump(dict(info), Dumper=_Dumper, sort_keys=False, default_flow_style=False)


def write_metadata(bag_dir: str | Path, info: Mapping[str, Any]) -> Path:
    """Write ``bag_dir/metadata.yaml`` atomically (temp file + rename)."""
    path = Path(bag_dir) / METADATA_FILE
    tmp = path.with_suffix(".yaml.tmp")
    try:
        tmp.write_text(yaml.dump({"rosbag2_bagfile_information": dict(info)}, Dumper=_Dumper,
                                 sort_keys=False, default_flow_style=False))
        tmp.replace(path)
    except BaseException:  # a full disk: the old metadata.yaml stays, no temp file left
        tmp.unlink(missing_ok=True)
        raise
    return path


def read_metadata(bag_dir: str | Path) -> dict[str, Any]:
    """Parse ``bag_dir/metadata.yaml`` -> the ``rosbag2_bagfile_information`` mapping."""
    path = Path(bag_dir) / METADATA_FILE
    try:
        data = yaml.safe_load(path.read_text())
    except FileNotFoundError as exc:
        raise MetadataError(f"no {METADATA_FILE} in {bag_dir}") from exc
    except UnicodeDecodeError as exc:
        raise MetadataError(f"cannot read {path}: not UTF-8 text (byte {exc.start})") from exc
    except (OSError, yaml.YAMLError) as exc:
        raise MetadataError(f"cannot read {path}: {exc}") from exc
    if not isinstance(data, Mapping) or not isinstance(
        data.get("rosbag2_bagfile_information"), Mapping
    ):
        raise MetadataError(f"{path}: missing rosbag2_bagfile_information")
    info = dict(data["rosbag2_bagfile_information"])
    for key in ("version", "storage_identifier", "relative_file_paths"):
        if key not in info:
            raise MetadataError(f"{path}: rosbag2_bagfile_information has no {key!r}")
    return info
