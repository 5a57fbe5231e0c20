"""The project's exception base (no ROS imports).

Every error the project raises on purpose derives from `TwiprError`, so a caller (a CLI,
a node) can tell the project's own one-line errors from bugs.
"""

from __future__ import annotations

__all__ = ["ParameterError", "TwiprError"]


class TwiprError(Exception):
    """Base of every error the project raises on purpose (one-line message)."""


class ParameterError(TwiprError, ValueError):
    """A parameter is missing, unknown, of the wrong type or out of its valid range."""
