"""One declarative parameter schema for every core (no ROS imports).

Design notes: docs/internals.md (twipr_msgs_py.params.schema).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import MISSING, dataclass, field, fields
from typing import Any, ClassVar, Self

from twipr_msgs_py.errors import ParameterError, TwiprError

__all__ = ["ParamSpec", "ParameterError", "Section", "param", "section_specs"]


@dataclass(frozen=True)
class ParamSpec:
    """One declared parameter.

    Parameters
    ----------
    name : dotted parameter name (`robot.body_mass`; no dot for top-level names).
    default : default value; its type is the parameter's (bool, int, float, str, or a
        tuple/list of one of those).
    unit : SI unit of the value ("" if none).
    description : what it is, one line.
    min, max : inclusive valid range of numbers (every element of an array); a positive
        `min` means "must be positive".
    choices : allowed values of a string parameter.
    length : required number of elements of an array (None = any).
    """

    name: str
    default: Any
    unit: str = ""
    description: str = ""
    min: float | None = None
    max: float | None = None
    choices: tuple[str, ...] = ()
    length: int | None = None

    @property
    def summary(self) -> str:
        """Description with unit and choices, as a ROS descriptor shows it."""
        out = self.description + (f" [{self.unit}]" if self.unit else "")
        if self.choices:
            out += f" (one of {', '.join(self.choices)})"
        return out

    @property
    def is_array(self) -> bool:
        return isinstance(self.default, (tuple, list))

    def check(self, value: Any, error: type[TwiprError] = ParameterError) -> Any:
        """The clean value (ints become floats for float parameters, arrays tuples).

        Raises
        ------
        ParameterError (or `error`) with a one-line message naming the parameter.
        """
        if not self.is_array:
            return self._scalar(self.name, type(self.default), value, error)
        if isinstance(value, (str, bytes)) or not isinstance(value, Sequence):
            n = f"{self.length} " if self.length else ""
            raise error(f"{self.name} must be a list of {n}numbers, got {value!r}")
        if self.length is not None and len(value) != self.length:
            raise error(f"{self.name} must have {self.length} entries, got {len(value)}")
        kind = type(self.default[0]) if self.default else float
        return tuple(self._scalar(f"{self.name}[{i}]", kind, v, error)
                     for i, v in enumerate(value))

    def _scalar(self, name: str, kind: type, value: Any, error: type[TwiprError]) -> Any:
        if kind is bool:
            if not isinstance(value, bool):
                raise error(f"{name} must be true or false, got {value!r}")
            return value
        if kind is str:
            if not isinstance(value, str):
                raise error(f"{name} must be a string, got {value!r}")
            if self.choices and value not in self.choices:
                raise error(f"{name} must be one of {list(self.choices)}, got {value!r}")
            return value
        unit = f" {self.unit}" if self.unit else ""
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise error(f"{name} must be a number [{self.unit}], got "
                        f"{type(value).__name__} {value!r}")
        if kind is int:
            if isinstance(value, float):
                if not value.is_integer():
                    raise error(f"{name} must be an integer, got {value!r}")
                value = int(value)
        else:
            value = float(value)
            if not math.isfinite(value):
                raise error(f"{name} must be finite, got {value!r}")
        lo, hi = self.min, self.max
        if lo is not None and lo > 0 and value <= 0:
            raise error(f"{name} = {value!r}{unit} must be positive (> 0; {self.description})")
        if (lo is not None and value < lo) or (hi is not None and value > hi):
            sign = " (must be >= 0)" if lo == 0 and value < 0 else ""
            raise error(f"{name} = {value!r}{unit} is out of its valid range [{lo}, {hi}]"
                        f"{sign} ({self.description})")
        return value


def param(default: Any, unit: str, description: str, min: float | None = None,
          max: float | None = None, *, choices: Sequence[str] = (),
          length: int | None = None) -> Any:
    """A dataclass field of a `Section` with its declaration (see `ParamSpec`)."""
    meta = {"unit": unit, "description": description, "min": min, "max": max,
            "choices": tuple(choices), "length": length}
    if isinstance(default, (list, tuple)):
        frozen = tuple(default)
        return field(default_factory=lambda: frozen, metadata=meta)
    return field(default=default, metadata=meta)


class Section:
    """Base of the params-file sections: frozen dataclasses of `param` fields.

    Subclasses set `SECTION` (the params-file key; "" for top-level names) and may set
    `ERROR`, the `ParameterError` subclass they raise.
    """

    SECTION: ClassVar[str] = ""
    ERROR: ClassVar[type[ParameterError]] = ParameterError

    def __post_init__(self) -> None:
        for spec in self.specs():
            key = spec.name.rsplit(".", 1)[-1]
            object.__setattr__(self, key, spec.check(getattr(self, key), self.ERROR))

    @classmethod
    def specs(cls) -> tuple[ParamSpec, ...]:
        """The declared parameters, with dotted names."""
        prefix = f"{cls.SECTION}." if cls.SECTION else ""
        out = []
        for f in fields(cls):  # type: ignore[arg-type]
            meta = f.metadata
            if "unit" not in meta:
                continue
            default = f.default if f.default_factory is MISSING else f.default_factory()
            out.append(ParamSpec(prefix + f.name, default, meta["unit"], meta["description"],
                                 meta["min"], meta["max"], meta["choices"], meta["length"]))
        return tuple(out)

    @classmethod
    def defaults(cls) -> dict[str, Any]:
        """{field name: default} (arrays as lists, as ROS parameters take them)."""
        return {s.name.rsplit(".", 1)[-1]: list(s.default) if s.is_array else s.default
                for s in cls.specs()}

    @classmethod
    def from_mapping(cls, mapping: Mapping[str, Any] | None) -> Self:
        """The section from its nested mapping in a params file: missing keys take the
        defaults, unknown keys raise `ERROR`."""
        if mapping is None:
            return cls()
        where = cls.SECTION or "parameters"
        if not isinstance(mapping, Mapping):
            raise cls.ERROR(f"{where} must be a mapping of parameters, got {mapping!r}")
        known = {s.name.rsplit(".", 1)[-1] for s in cls.specs()}
        unknown = sorted(set(mapping) - known)
        if unknown:
            prefix = f"{cls.SECTION}." if cls.SECTION else ""
            raise cls.ERROR(f"unknown parameter(s) {', '.join(prefix + u for u in unknown)}"
                            f" (known: {', '.join(sorted(known))})")
        return cls(**dict(mapping))

    def as_dict(self) -> dict[str, Any]:
        """{field name: value} (arrays as lists)."""
        out = {}
        for spec in self.specs():
            key = spec.name.rsplit(".", 1)[-1]
            value = getattr(self, key)
            out[key] = list(value) if isinstance(value, tuple) else value
        return out


def section_specs(sections: Sequence[type[Section]]) -> dict[str, ParamSpec]:
    """Dotted name -> spec over several sections."""
    return {s.name: s for sec in sections for s in sec.specs()}
