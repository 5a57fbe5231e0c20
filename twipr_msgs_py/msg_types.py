"""The one lookup from a ROS type name to its Python message class.

rosidl_runtime_py is not shipped by the PyPI wheels (REFERENCE §1), so classes are
imported by module name: "sensor_msgs/msg/JointState" -> sensor_msgs.msg.JointState.
"""

from __future__ import annotations

import importlib
from functools import cache

from twipr_msgs_py.errors import TwiprError

__all__ = ["MessageTypeError", "message_class"]


class MessageTypeError(TwiprError, LookupError):
    """A type name that is not "pkg/msg/Type", or whose package is not installed."""


@cache
def message_class(type_name: str) -> type:
    """The message class of `type_name` ("pkg/msg/Type"; "pkg/Type" is accepted too).

    Raises
    ------
    MessageTypeError : malformed name, or no such package or message.
    """
    parts = type_name.strip("/").split("/")
    if len(parts) == 2:
        parts = [parts[0], "msg", parts[1]]
    if len(parts) != 3 or not all(parts):
        raise MessageTypeError(f"not a ROS message type name: {type_name!r}")
    pkg, kind, name = parts
    try:
        return getattr(importlib.import_module(f"{pkg}.{kind}"), name)
    except (ImportError, AttributeError) as exc:
        raise MessageTypeError(f"unknown message type {type_name!r}: {exc}") from exc
