"""`--set KEY=VALUE` overrides on top of a params file (dotted keys, YAML values)."""

from __future__ import annotations

import copy
from collections.abc import Iterable, Mapping
from typing import Any

import yaml

from twipr_msgs_py.errors import ParameterError
from twipr_msgs_py.params.file import ParamsFileError, load_rcl_yaml


def parse_set(item: str) -> tuple[str, Any]:
    """One ``KEY=VALUE``: a dotted key and its value read as YAML (``0.25``, ``true``,
    ``[1, 2]``, ``robust``), typed as in a params file (`file.load_rcl_yaml`: ``3e-7`` is
    a number there, where plain YAML 1.1 would read a string).

    Raises
    ------
    ParameterError
        No ``=``, an empty key or part of a key, or a value that is not YAML.
    """
    key, sep, text = item.partition("=")
    key = key.strip()
    if not sep or not key or any(not part for part in key.split(".")):
        raise ParameterError(f"--set {item!r}: expected KEY=VALUE with a dotted KEY, "
                             "e.g. robot.payload_mass=0.25")
    try:
        value = load_rcl_yaml(text) if text.strip() else ""
    except (yaml.YAMLError, ParamsFileError) as exc:
        raise ParameterError(f"--set {key}: value {text!r} is not YAML ({exc})") from None
    return key, value


def apply_sets(config: Mapping[str, Any], items: Iterable[str]) -> dict[str, Any]:
    """A copy of the nested parameter mapping `config` with every ``KEY=VALUE`` applied.

    Values are checked later by the sections that own them (`Section.from_mapping`), so
    an unknown key or a value out of range is reported with the same message as in a
    params file.

    Raises
    ------
    ParameterError
        A malformed item, or a key that runs through a value that is not a section.
    """
    return apply_values(config, (parse_set(item) for item in items))


def apply_values(config: Mapping[str, Any], pairs: Iterable[tuple[str, Any]]
                 ) -> dict[str, Any]:
    """`apply_sets` with values already parsed: (dotted key, value) pairs (a Monte Carlo
    draw; no YAML round trip)."""
    out = copy.deepcopy(dict(config))
    for key, value in pairs:
        *parents, leaf = key.split(".")
        node = out
        for i, part in enumerate(parents):
            nxt = node.setdefault(part, {})
            if not isinstance(nxt, dict):
                where = ".".join(parents[:i + 1])
                raise ParameterError(f"--set {key}: {where} is a value, not a section")
            node = nxt
        node[leaf] = value
    return out


def sets_as_params(items: Iterable[str]) -> dict[str, Any]:
    """The ``KEY=VALUE`` items as flat ROS parameters ({"robot.payload_mass": 0.25})."""
    return dict(parse_set(item) for item in items)
