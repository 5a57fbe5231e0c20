"""ros2msg schema text and type hashes, built exactly as rosbag2's MCAP storage plugin does.

rosbag2 (rosbag2_storage_mcap, MessageDefinitionCache) stores one MCAP schema per message
type: name ``pkg/msg/Type``, encoding ``ros2msg``, data = the type's ``.msg`` file followed
by every dependency, depth first, each introduced by a line of 80 ``=`` and
``MSG: pkg/Type``. The ``.msg`` files come from ``<prefix>/share/<pkg>/msg/`` (found with
the ament index), so Foxglove, PlotJuggler, ``ros2 bag`` and ``mcap-ros2-support`` can decode
the bag without any package of ours. No rclpy import here.
"""

from __future__ import annotations

import json
import os
import re
import sys
from functools import cache
from pathlib import Path

from twipr_msgs_py.errors import TwiprError

SCHEMA_ENCODING = "ros2msg"
MESSAGE_ENCODING = "cdr"
DELIMITER = "=" * 80 + "\n"

# The same expressions rosbag2_storage_mcap uses (message_definition_cache.cpp).
_TYPENAME_RE = re.compile(r"^([a-zA-Z][a-zA-Z0-9_]*)/((?:msg|srv)/)?([a-zA-Z][a-zA-Z0-9_]*)$")
_FIELD_TYPE_RE = re.compile(r"(?:^|\n)\s*([a-zA-Z0-9_/]+)(?:\[[^\]]*\])?\s+")
_PRIMITIVES = frozenset({
    "bool", "byte", "char", "float32", "float64", "int8", "uint8", "int16", "uint16",
    "int32", "uint32", "int64", "uint64", "string",
})
_MAX_DEPTH = 50
# Types whose package the PyPI wheels do not ship: their real .msg text and RIHS01 hash
# (tf2_msgs 0.36, Jazzy; the hash is what rosidl computes, checked against rosbags' store).
# Their dependencies are resolved from the shipped files as usual.
_NOT_SHIPPED = {
    "tf2_msgs/msg/TFMessage": (
        "geometry_msgs/TransformStamped[] transforms\n",
        "RIHS01_e369d0f05a23ae52508854b66f6aa0437f3449d652e8cbf22d5abe85d020f087",
    ),
}


class SchemaError(TwiprError, ValueError):
    """A message type name is malformed or its .msg definition cannot be found."""


def _split(type_name: str) -> tuple[str, str, str]:
    m = _TYPENAME_RE.match(type_name)
    if not m:
        raise SchemaError(
            f"message type {type_name!r} is not of the form 'pkg/msg/Type' or 'pkg/Type'"
        )
    return m.group(1), (m.group(2) or "msg/").rstrip("/"), m.group(3)


def _share_dirs(package: str) -> list[Path]:
    dirs: list[Path] = []
    try:
        from ament_index_python.packages import get_package_share_directory

        dirs.append(Path(get_package_share_directory(package)))
    except Exception:
        pass
    prefixes = [p for p in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep) if p]
    prefixes.append(sys.prefix)
    dirs.extend(Path(p) / "share" / package for p in prefixes)
    return dirs


def _find_file(type_name: str, suffix: str) -> Path | None:
    package, namespace, name = _split(type_name)
    for share in _share_dirs(package):
        candidate = share / namespace / f"{name}{suffix}"
        if candidate.is_file():
            return candidate
    return None


@cache
def _msg_text(type_name: str) -> str:
    path = _find_file(type_name, ".msg")
    if path is None and normalize_type(type_name) in _NOT_SHIPPED:
        return _NOT_SHIPPED[normalize_type(type_name)][0]
    if path is None:
        package = _split(type_name)[0]
        raise SchemaError(
            f"no .msg definition for {type_name!r}: looked under share/{package}/ of the ament "
            "index (AMENT_PREFIX_PATH) and of this Python prefix"
        )
    return path.read_text()


def _dependencies(text: str, package: str) -> list[str]:
    deps: set[str] = set()
    for m in _FIELD_TYPE_RE.finditer(text):
        t = m.group(1)
        if t in _PRIMITIVES:
            continue
        deps.add(t if "/" in t else f"{package}/{t}")
    return sorted(deps)  # std::set order, as rosbag2


@cache
def message_definition(type_name: str) -> str:
    """Full ros2msg text of ``type_name`` ("pkg/msg/Type") with its dependencies appended.

    Byte-for-byte what rosbag2's MCAP plugin writes as schema data. Raises SchemaError.
    """
    seen: set[str] = set()

    def append(name: str, depth: int) -> str:
        if depth <= 0:
            raise SchemaError(f"maximum recursion depth resolving definition of {type_name!r}")
        text = _msg_text(name)
        out = text
        for dep in _dependencies(text, _split(name)[0]):
            if dep not in seen:
                seen.add(dep)
                out += "\n" + DELIMITER + f"MSG: {dep}\n" + append(dep, depth - 1)
        return out

    return append(type_name, _MAX_DEPTH)


@cache
def type_description_hash(type_name: str) -> str:
    """RIHS01 type hash ("RIHS01_<hex>") from the shipped ``.json`` type description, or ""."""
    path = _find_file(type_name, ".json")
    if path is None:
        return _NOT_SHIPPED.get(normalize_type(type_name), ("", ""))[1]
    try:
        data = json.loads(path.read_text())
    except (OSError, ValueError):
        return ""
    package, _, name = _split(type_name)
    full = f"{package}/msg/{name}"
    for entry in data.get("type_hashes", []):
        if entry.get("type_name") == full:
            return str(entry.get("hash_string", ""))
    return ""


def normalize_type(type_name: str) -> str:
    """'pkg/Type' or 'pkg/msg/Type' -> 'pkg/msg/Type' (the form rosbag2 stores)."""
    package, namespace, name = _split(type_name)
    return f"{package}/{namespace}/{name}"
