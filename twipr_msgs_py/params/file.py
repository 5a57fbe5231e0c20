"""ROS-style parameter files shared by the nodes and the ROS-free runner.

One YAML file configures everything. Shared values sit under the wildcard section
`/**: ros__parameters:` (rclpy applies it to every node), per-node values under the node
name. The cores read the nested mapping; nodes see the same values as dotted parameter
names (`robot.body_mass`), exactly as `--ros-args --params-file FILE` would give them.
"""

from __future__ import annotations

import math
import re
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import yaml

from twipr_msgs_py.errors import TwiprError


class ParamsFileError(TwiprError, ValueError):
    """The parameter file is missing, unreadable or not in ROS params layout."""


def rcl_scalar(text: str) -> bool | int | float | str:
    """A plain (unquoted) YAML scalar typed as rcl's parameter parser types it
    (rcl_yaml_param_parser, parse.c `get_value`): a bool word (true/True/TRUE, yes, on, y
    and their opposites), else an integer if C `strtol(text, base 0)` takes all of it
    (``0x10`` = 16, ``010`` = 8), else a double if `strtod` does (``1e9``, ``inf``,
    ``.nan``, ``0x1p3``), else the string. Not YAML 1.1: ``1_000``, ``0b11`` and
    ``12:30`` stay strings, ``1.5e3`` is a double."""
    if text in _RCL_TRUE:
        return True
    if text in _RCL_FALSE:
        return False
    m = _STRTOL.fullmatch(text)
    if m is not None:
        sign, digits = (-1 if m.group(1) == "-" else 1), m.group(2)
        if digits[:2].lower() == "0x":
            value = int(digits[2:], 16)
        elif len(digits) > 1 and digits[0] == "0":
            value = int(digits, 8)
        else:
            value = int(digits)
        value *= sign
        if -(2**63) <= value < 2**63:  # out of range: strtol fails, strtod takes it
            return value
    if text in _RCL_SPECIAL:
        return float(text.lstrip("+").replace(".", "", 1))
    if _STRTOD.fullmatch(text):
        try:
            number = float.fromhex(text) if "x" in text.lower() else float(text)
        except (ValueError, OverflowError):
            return text
        # strtod's ERANGE (overflow to inf, underflow to 0): rcl keeps the string
        if math.isinf(number) and "inf" not in text.lower():
            return text
        if number == 0.0 and any(c in "123456789" for c in text.lower().split("e")[0]
                                .split("p")[0].replace("0x", "")):
            return text
        return number
    return text


_RCL_TRUE = {"Y", "y", "yes", "Yes", "YES", "true", "True", "TRUE", "on", "On", "ON"}
_RCL_FALSE = {"N", "n", "no", "No", "NO", "false", "False", "FALSE", "off", "Off", "OFF"}
_RCL_SPECIAL = {f"{s}.{w}" for s in ("", "+", "-") for w in ("inf", "Inf", "INF")} | {
    ".nan", ".NaN", ".NAN"}
_STRTOL = re.compile(r"\s*([+-]?)(0[xX][0-9a-fA-F]+|0[0-7]*|[1-9][0-9]*)")
_STRTOD = re.compile(
    r"\s*[+-]?(?:(?:[0-9]+\.?[0-9]*|\.[0-9]+)(?:[eE][+-]?[0-9]+)?"
    r"|0[xX](?:[0-9a-fA-F]+\.?[0-9a-fA-F]*|\.[0-9a-fA-F]+)(?:[pP][+-]?[0-9]+)?"
    r"|(?i:inf|infinity|nan))")


class _RclLoader(yaml.SafeLoader):
    """PyYAML with rcl's scalar types (`rcl_scalar`) and duplicate keys refused."""


_RclLoader.yaml_implicit_resolvers = {}  # every plain scalar is text until typed below


def _construct_scalar(loader: yaml.SafeLoader, node: yaml.ScalarNode) -> Any:
    text = loader.construct_scalar(node)
    if node.style is not None:  # quoted (or a block scalar): a string, as in rcl
        return text
    return None if text == "" else rcl_scalar(text)


def _construct_mapping(loader: yaml.SafeLoader, node: yaml.MappingNode) -> dict[str, Any]:
    loader.flatten_mapping(node)
    out: dict[str, Any] = {}
    for key_node, value_node in node.value:
        key = str(loader.construct_scalar(key_node)) if isinstance(
            key_node, yaml.ScalarNode) else str(loader.construct_object(key_node))
        if key in out:
            raise ParamsFileError(f"duplicate key {key!r} at line {key_node.start_mark.line + 1}"
                                  " (rcl would silently keep the last one)")
        out[key] = loader.construct_object(value_node, deep=True)
    return out


_RclLoader.add_constructor("tag:yaml.org,2002:str", _construct_scalar)
_RclLoader.add_constructor("tag:yaml.org,2002:map", _construct_mapping)


def load_rcl_yaml(text: str) -> Any:
    """YAML text as rcl reads a params file (`rcl_scalar` types; duplicate keys raise
    ParamsFileError)."""
    return yaml.load(text, Loader=_RclLoader)


def read_params_file(path: str | Path | None = None, node: str | None = None, *,
                     raw: bool = False) -> dict[str, Any]:
    """Nested parameter mapping: the `/**` section, then `node`'s section on top
    (`raw`: the whole file, every section). Scalars are typed as rcl types them
    (`rcl_scalar`), so the file means to the project what it means to the nodes; a
    duplicate key is an error.

    A plain mapping without `ros__parameters` is accepted too (handy for small test
    files). `path=None` is no file: every parameter keeps its declared default.
    """
    if path is None:
        return {}
    p = Path(path)
    try:
        data = load_rcl_yaml(p.read_text())
    except FileNotFoundError as exc:
        raise ParamsFileError(f"parameter file not found: {p}") from exc
    except ParamsFileError as exc:
        raise ParamsFileError(f"{p}: {exc}") from exc
    except UnicodeDecodeError as exc:
        raise ParamsFileError(f"cannot read parameter file {p}: not UTF-8 text") from exc
    except (OSError, yaml.YAMLError) as exc:
        raise ParamsFileError(f"cannot read parameter file {p}: {exc}") from exc
    if data is None:
        return {}
    if not isinstance(data, Mapping):
        raise ParamsFileError(f"{p}: top level must be a mapping, got {type(data).__name__}")
    if raw:
        return dict(data)
    sections = [k for k, v in data.items() if isinstance(v, Mapping) and "ros__parameters" in v]
    if not sections:
        return dict(data)
    merged: dict[str, Any] = {}
    for key in ("/**", node, f"/{node}" if node else None):
        if key and key in data:
            section = data[key].get("ros__parameters") or {}
            if not isinstance(section, Mapping):
                raise ParamsFileError(f"{p}: {key}.ros__parameters must be a mapping")
            _deep_update(merged, section)
    return merged


def _deep_update(dst: dict[str, Any], src: Mapping[str, Any]) -> None:
    for k, v in src.items():
        if isinstance(v, Mapping) and isinstance(dst.get(k), dict):
            _deep_update(dst[k], v)
        else:
            dst[k] = dict(v) if isinstance(v, Mapping) else v


def flatten(mapping: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    """{'robot': {'body_mass': 0.5}} -> {'robot.body_mass': 0.5} (ROS parameter names)."""
    out: dict[str, Any] = {}
    for k, v in mapping.items():
        name = f"{prefix}{k}"
        if isinstance(v, Mapping):
            out.update(flatten(v, name + "."))
        else:
            out[name] = v
    return out


def unflatten(flat: Mapping[str, Any]) -> dict[str, Any]:
    """Inverse of `flatten`: dotted names back to a nested mapping."""
    out: dict[str, Any] = {}
    for name, v in flat.items():
        node = out
        *parents, leaf = name.split(".")
        for part in parents:
            node = node.setdefault(part, {})
        node[leaf] = v
    return out


def format_param(value: Any) -> str:
    """A value as the right-hand side of `-p name:=value` (YAML, as rcl parses it)."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (list, tuple)):
        return "[" + ",".join(format_param(v) for v in value) + "]"
    if isinstance(value, float):
        return repr(value)
    if (isinstance(value, str) and not _PLAIN.fullmatch(value)) or value in _YAML_WORDS:
        return "'" + str(value).replace("'", "''") + "'"  # a YAML single-quoted string
    return str(value)


# strings rcl's YAML reads back as the same string without quotes
_PLAIN = re.compile(r"[A-Za-z_/][A-Za-z0-9_./-]*")
_YAML_WORDS = {"true", "false", "yes", "no", "on", "off", "null", "~", "True", "False",
               "TRUE", "FALSE", "Null", "NULL", "y", "n", "Y", "N"}


def node_args(params_file: str | Path, name: str, params: Mapping[str, Any]) -> list[str]:
    """`--ros-args` of one node: params file, node name remap, `-p key:=value` overrides.

    The same arguments serve a node in its own process (bringup) and a node composed in
    one process (`Node(cli_args=...)`), so both read their parameters the same way.
    """
    args = ["--ros-args", "--params-file", str(params_file), "-r", f"__node:={name}"]
    for key, value in params.items():
        args += ["-p", f"{key}:={format_param(value)}"]
    return args


def split_ros_args(argv: Sequence[str]) -> tuple[list[str], list[str]]:
    """Split a command line into the tool's own arguments and `--ros-args ...` (for rclpy)."""
    args = list(argv)
    if "--ros-args" in args:
        i = args.index("--ros-args")
        return args[:i], args[i:]
    return args, []
