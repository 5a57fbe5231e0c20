"""Exact CDR bytes of ROS 2 messages: sizes, trimming, pre-serialized templates.

Design notes: docs/internals.md (twipr_msgs_py.cdr).
"""

from __future__ import annotations

import importlib
import operator
import struct
from collections.abc import Sequence
from functools import cache
from typing import Any

from twipr_msgs_py.errors import TwiprError

__all__ = [
    "CdrError",
    "CdrLayout",
    "CdrTemplate",
    "FieldReader",
    "JointStateReader",
    "encoded_size",
    "joint_state_layout",
    "layout_of",
    "serialize",
    "trim",
]


class CdrError(TwiprError, ValueError):
    """Bytes that are not a CDR encoding of the type (too short, bad lengths), or a type
    this module cannot size (wide strings)."""


# rosidl BasicType.typename -> size [bytes] (= its CDR alignment)
_PRIM_SIZE = {
    "boolean": 1, "octet": 1, "char": 1, "uint8": 1, "int8": 1,
    "int16": 2, "uint16": 2, "short": 2, "unsigned short": 2,
    "int32": 4, "uint32": 4, "long": 4, "unsigned long": 4, "float": 4,
    "int64": 8, "uint64": 8, "long long": 8, "unsigned long long": 8, "double": 8,
}
_U32 = {True: struct.Struct("<I"), False: struct.Struct(">I")}

# Plan of a message type: a tuple of fields (kind, name, arg, elem)
#   ("prim", name, size, None)      primitive
#   ("str", name, None, None)       string
#   ("msg", name, plan, None)       nested message
#   ("array", name, count, elem)    fixed array; elem = ("prim", size) | ("str",) | ("msg", plan)
#   ("seq", name, None, elem)       (bounded or unbounded) sequence
Plan = tuple[tuple[str, str, Any, Any], ...]


def _msg_class(namespaces: Sequence[str], name: str) -> Any:
    return getattr(importlib.import_module(".".join(namespaces)), name)


def _elem(t: Any) -> tuple[Any, ...]:
    from rosidl_parser import definition as d

    if isinstance(t, d.BasicType):
        return ("prim", _PRIM_SIZE[t.typename])
    if isinstance(t, d.AbstractString):
        return ("str",)
    if isinstance(t, d.AbstractWString):
        raise CdrError("wstring fields are not supported")
    if isinstance(t, d.NamespacedType):
        return ("msg", plan_of(_msg_class(t.namespaces, t.name)))
    raise CdrError(f"unsupported field type {t!r}")


@cache
def plan_of(msg_class: type) -> Plan:
    """The CDR plan of a rosidl-generated message class (from its SLOT_TYPES)."""
    from rosidl_parser import definition as d

    names = list(msg_class.get_fields_and_field_types())
    types = list(msg_class.SLOT_TYPES)
    if not types:  # an empty .msg: rosidl adds one uint8 member
        return (("prim", "structure_needs_at_least_one_member", 1, None),)
    out = []
    for name, t in zip(names, types, strict=True):
        if isinstance(t, d.Array):
            out.append(("array", name, int(t.size), _elem(t.value_type)))
        elif isinstance(t, d.AbstractSequence):
            out.append(("seq", name, None, _elem(t.value_type)))
        else:
            e = _elem(t)
            out.append(("prim", name, e[1], None) if e[0] == "prim" else
                       ("str", name, None, None) if e[0] == "str" else ("msg", name, e[1], None))
    return tuple(out)


def _pad(off: int, n: int) -> int:
    """Offset `off` (counted from the end of the encapsulation header) aligned to n."""
    return off + (-off) % n


# -- sizes of message objects -------------------------------------------------------------
def _size_elem(elem: tuple[Any, ...], value: Any, off: int) -> int:
    kind = elem[0]
    if kind == "prim":
        return _pad(off, elem[1]) + elem[1]
    if kind == "str":
        return _pad(off, 4) + 4 + len(value.encode("utf-8")) + 1
    return _size_plan(elem[1], value, off)


def _size_plan(plan: Plan, msg: Any, off: int) -> int:
    for kind, name, arg, elem in plan:
        if kind == "prim":
            off = _pad(off, arg) + arg
        elif kind == "str":
            off = _pad(off, 4) + 4 + len(getattr(msg, name).encode("utf-8")) + 1
        elif kind == "msg":
            off = _size_plan(arg, getattr(msg, name), off)
        else:
            values = getattr(msg, name)
            n = len(values)
            if kind == "seq":
                off = _pad(off, 4) + 4
            if n and elem[0] == "prim":
                off = _pad(off, elem[1]) + n * elem[1]
            else:
                for v in values:
                    off = _size_elem(elem, v, off)
    return off


def encoded_size(msg: Any) -> int:
    """Exact CDR size of a message object [bytes], the 4-byte encapsulation header included."""
    return 4 + _size_plan(plan_of(type(msg)), msg, 0)


def serialize(msg: Any) -> bytes:
    """The exact CDR encoding of `msg` (rclpy's serialize_message without its tail)."""
    from rclpy.serialization import serialize_message

    data = serialize_message(msg)
    n = encoded_size(msg)
    out = CdrLayout(type(msg)).canonical(data)
    if len(out) != n:  # never seen; would mean a size walk is wrong
        raise CdrError(f"{type(msg).__name__}: encoded size {n} bytes from the message, "
                       f"{len(out)} from its bytes")
    return out


# -- lengths of raw bytes -----------------------------------------------------------------
class _Walk:
    """One walk over raw bytes: reads length fields, records their offsets and the
    padding."""

    __slots__ = ("data", "lengths", "pads", "size", "u32")

    def __init__(self, data: bytes, little: bool) -> None:
        self.data = data
        self.size = len(data) - 4  # bytes after the header
        self.u32 = _U32[little]
        self.lengths: list[int] = []  # absolute offsets of the length fields read
        self.pads: list[tuple[int, int]] = []  # absolute [start, end) of padding bytes

    def align(self, off: int, n: int) -> int:
        new = off + (-off) % n
        if new != off:
            self.pads.append((off + 4, new + 4))
        return new

    def count(self, off: int) -> tuple[int, int]:
        off = self.align(off, 4)
        if off + 4 > self.size:
            raise CdrError("CDR bytes end inside a length field")
        self.lengths.append(off + 4)
        return self.u32.unpack_from(self.data, off + 4)[0], off + 4

    def elem(self, elem: tuple[Any, ...], off: int) -> int:
        kind = elem[0]
        if kind == "prim":
            return self.align(off, elem[1]) + elem[1]
        if kind == "str":
            n, off = self.count(off)
            return off + n
        return self.plan(elem[1], off)

    def plan(self, plan: Plan, off: int) -> int:
        for kind, _name, arg, elem in plan:
            if kind == "prim":
                off = self.align(off, arg) + arg
            elif kind == "str":
                n, off = self.count(off)
                off += n
            elif kind == "msg":
                off = self.plan(arg, off)
            else:
                if kind == "seq":
                    n, off = self.count(off)
                else:
                    n = arg
                if n and elem[0] == "prim":
                    off = self.align(off, elem[1]) + n * elem[1]
                else:
                    if n > self.size:  # each element takes at least one byte
                        raise CdrError(f"CDR sequence count {n} exceeds the message")
                    for _ in range(n):
                        off = self.elem(elem, off)
            if off > self.size:
                raise CdrError("CDR bytes end inside the message")
        return off


class CdrLayout:
    """Exact encoded length of raw CDR bytes of one message type.

    ``CdrLayout(msg_class)``; `length(data)` walks the bytes (lengths of strings and
    sequences) and returns the length of the encoding, header included; `trim(data)`
    returns the bytes without any tail. Raises `CdrError` for bytes that cannot be a
    message of this type. The last walk's layout is cached: bytes whose length fields
    (offsets and values) match it have the same encoded length, found by a few compares.
    """

    def __init__(self, msg_class: type) -> None:
        self.msg_class = msg_class
        self.plan = plan_of(msg_class)
        self._head = b""
        self._checks: tuple[tuple[int, bytes], ...] = ()
        self._pads: tuple[tuple[int, int], ...] = ()
        self._length = -1
        self.walks = 0  # full walks (cache misses), for tests and benchmarks

    def length(self, data: bytes) -> int:
        n = self._length
        if n >= 0 and len(data) >= n and data[:2] == self._head:
            for off, value in self._checks:
                if data[off:off + 4] != value:
                    break
            else:
                return n
        if len(data) < 4:
            raise CdrError(f"{len(data)} bytes: no CDR encapsulation header")
        head = bytes(data[:2])
        if head not in (b"\x00\x01", b"\x00\x00"):
            raise CdrError(f"unknown CDR encapsulation {head.hex()} (plain CDR only)")
        w = _Walk(data, head == b"\x00\x01")
        self.walks += 1
        n = 4 + w.plan(self.plan, 0)
        self._head = head
        self._checks = tuple((o, bytes(data[o:o + 4])) for o in w.lengths)
        self._pads = tuple(w.pads)
        self._length = n
        return n

    def trim(self, data: bytes) -> bytes:
        """`data` without the bytes after its encoding (unchanged if exact)."""
        n = self.length(data)
        return data if len(data) == n else data[:n]

    def canonical(self, data: bytes) -> bytes:
        """`trim(data)` with every padding byte zero (serialize_message leaves them
        uninitialised, so the same message gave different bytes from run to run)."""
        n = self.length(data)
        buf = bytearray(data[:n])
        for a, b in self._pads:
            buf[a:b] = bytes(b - a)
        return bytes(buf)


@cache
def layout_of(msg_class: type) -> CdrLayout:
    """A shared `CdrLayout` per message class (not thread-safe: one per thread if needed)."""
    return CdrLayout(msg_class)


def trim(data: bytes, msg_class: type) -> bytes:
    """Raw CDR bytes of `msg_class` without a trailing tail."""
    return CdrLayout(msg_class).trim(data)


# -- fast messages: templates and the JointState reader ------------------------------------
_STAMP_LE = struct.Struct("<iI")
_STAMP_BE = struct.Struct(">iI")


def leading_stamp_ns(data: bytes) -> int:
    """The first field of a raw CDR message as a time [ns]: the header stamp of any
    stamped message, or `clock` of rosgraph_msgs/Clock (byte order from the 4-byte
    encapsulation header)."""
    sec, nsec = (_STAMP_LE if data[1] & 1 else _STAMP_BE).unpack_from(data, 4)
    return sec * 1_000_000_000 + nsec


def _resolve(msg: Any, path: str) -> tuple[Any, str | int]:
    """('effort[1]' | 'header.stamp.sec') -> (container object, attribute or index)."""
    obj = msg
    parts = path.split(".")
    for part in parts[:-1]:
        obj = getattr(obj, part)
    last = parts[-1]
    if last.endswith("]"):
        attr, idx = last[:-1].split("[")
        return getattr(obj, attr), int(idx)
    return obj, last


def _set(msg: Any, path: str, value: Any) -> None:
    obj, key = _resolve(msg, path)
    if isinstance(key, int):
        obj[key] = value
    else:
        setattr(obj, key, value)


class CdrTemplate:
    """A serialized message whose stamp and float64 fields are patched in place.

    `msg` is a fully built message (names, frame ids, array lengths fixed). `fields` are
    paths of float64 fields ('effort[0]', 'pose.pose.position.x'). Their byte offsets are
    found by serializing the message with sentinel values. `pack(stamp_ns, v0, v1, ...)`
    returns the bytes to hand to `Publisher.publish`: exactly the CDR encoding of the same
    message (`serialize`), no tail.
    """

    def __init__(self, msg: Any, fields: Sequence[str], stamp: str | None = "header.stamp"
                 ) -> None:
        self.msg_type = type(msg)
        self.fields = tuple(fields)
        base = serialize(msg)
        self._float_offsets = [self._locate(msg, f, base, 8) for f in self.fields]
        self._stamp_offset = None
        if stamp is not None:
            sec = self._locate(msg, stamp + ".sec", base, 4)
            nsec = self._locate(msg, stamp + ".nanosec", base, 4)
            if nsec != sec + 4:
                raise RuntimeError("unexpected CDR layout of builtin_interfaces/Time")
            self._stamp_offset = sec
        self._buf = bytearray(base)
        self._ts = struct.Struct("<iI")
        # runs of adjacent fields (in the order given), one pack_into per run:
        # (index of the first value, number of values, Struct, offset)
        runs: list[list[int]] = []
        for i, off in enumerate(self._float_offsets):
            if runs and off == runs[-1][2] + 8 * runs[-1][1]:
                runs[-1][1] += 1
            else:
                runs.append([i, 1, off])
        self._runs = tuple((i, n, struct.Struct("<" + "d" * n), off) for i, n, off in runs)
        self._n_values = len(self._float_offsets)

    @property
    def size(self) -> int:
        """Length of the packed bytes [bytes] (the exact encoded size)."""
        return len(self._buf)

    @staticmethod
    def _locate(msg: Any, path: str, base: bytes, size: int) -> int:
        obj, key = _resolve(msg, path)
        old = obj[key] if isinstance(key, int) else getattr(obj, key)
        found = []
        try:
            for trial in range(2):
                if size == 8:
                    value: Any = -1234567.8912345 - trial
                    pattern = struct.pack("<d", value)
                else:
                    value = 1987654321 - trial
                    pattern = struct.pack("<i", value)
                _set(msg, path, value)
                data = serialize(msg)
                if len(data) != len(base) or data.count(pattern) != 1:
                    raise RuntimeError(f"cannot locate field {path} in the CDR bytes")
                found.append(data.index(pattern))
        finally:
            _set(msg, path, old)
        if found[0] != found[1]:
            raise RuntimeError(f"cannot locate field {path} in the CDR bytes")
        return found[0]

    def pack(self, stamp_ns: int | None, *values: float) -> bytes:
        """Serialized message with the stamp [ns] and the float fields set."""
        buf = self._buf
        if len(values) != self._n_values:
            raise ValueError(f"{self.msg_type.__name__}: {len(values)} values for "
                             f"{self._n_values} fields")
        if self._stamp_offset is not None and stamp_ns is not None:
            sec, nsec = divmod(stamp_ns, 1_000_000_000)
            self._ts.pack_into(buf, self._stamp_offset, sec, nsec)
        for i, n, st, off in self._runs:
            st.pack_into(buf, off, *values[i:i + n])
        return bytes(buf)

    def stamp_offset(self) -> int | None:
        return self._stamp_offset


class FieldReader:
    """Read (stamp [ns], float64 fields) from the raw CDR bytes of one message type.

    `template` is a message of the shape expected (frame ids, sequence lengths); `fields`
    are paths of float64 fields as for `CdrTemplate` ('angular_velocity.x',
    'pose.pose.position.x'). Fast path: little-endian bytes whose length fields (strings,
    sequences) are the template's, so every field sits at the template's offset, and at
    least its encoded length (a longer message of that layout only has a tail): one
    unpack at fixed offsets, a few µs instead of tens for `deserialize_message` of a
    nested message. Anything else is deserialized and read by path (`slow_reads` counts
    those), so a message from any ROS tool is understood and bytes that are no message
    of the type raise (the node's door counts them). The values are the same floats
    either way.
    """

    def __init__(self, template: Any, fields: Sequence[str],
                 stamp: str = "header.stamp") -> None:
        tpl = CdrTemplate(template, fields, stamp)
        base = bytes(tpl._buf)
        walk = _Walk(base, True)
        walk.plan(plan_of(type(template)), 0)
        self._type = type(template)
        self._fields = tuple(fields)
        self._stamp_path = stamp
        self._len = len(base)
        self._checks = tuple((off, base[off:off + 4]) for off in walk.lengths)
        stamp_off = tpl.stamp_offset()
        assert stamp_off is not None
        self._stamp_off = stamp_off
        offsets = tpl._float_offsets
        order = sorted(range(len(offsets)), key=offsets.__getitem__)
        fmt, pos = "<", offsets[order[0]]
        self._first = pos
        for i in order:
            gap = offsets[i] - pos
            fmt += (f"{gap}x" if gap else "") + "d"
            pos = offsets[i] + 8
        self._vals = struct.Struct(fmt)
        inverse = [order.index(i) for i in range(len(order))]
        self._reorder = (None if inverse == list(range(len(order)))
                         else operator.itemgetter(*inverse))
        self.slow_reads = 0  # messages that took the deserialize path

    def read(self, data: bytes) -> tuple[int, tuple[float, ...]]:
        """Raw CDR -> (stamp [ns], the float fields in the order given)."""
        if len(data) >= self._len and data[1] == 1:
            for off, seg in self._checks:
                if data[off:off + 4] != seg:
                    break
            else:
                sec, nsec = _STAMP_LE.unpack_from(data, self._stamp_off)
                vals = self._vals.unpack_from(data, self._first)
                if self._reorder is not None:
                    vals = self._reorder(vals)
                return sec * 1_000_000_000 + nsec, vals
        from rclpy.serialization import deserialize_message

        self.slow_reads += 1
        msg = deserialize_message(data, self._type)
        t, _ = _resolve(msg, self._stamp_path + ".sec")  # the builtin_interfaces/Time
        stamp = int(t.sec) * 1_000_000_000 + int(t.nanosec)
        values = []
        for path in self._fields:
            obj, key = _resolve(msg, path)
            values.append(float(obj[key] if isinstance(key, int) else getattr(obj, key)))
        return stamp, tuple(values)


def _align(off: int, n: int) -> int:
    """CDR alignment; the origin is after the 4-byte encapsulation header."""
    rel = off - 4
    return off + (-rel) % n


def joint_state_layout(data: bytes) -> tuple[list[tuple[int, bytes]], dict[str, int]]:
    """Walk the CDR bytes of a JointState.

    Returns the byte segments that fix the layout (string/sequence lengths, frame id and
    joint names; padding excluded) and the offsets of stamp and of the first element of
    position, velocity, effort, and "end" (the exact encoded length).
    """
    u32 = struct.Struct("<I")
    segs: list[tuple[int, bytes]] = []
    offs: dict[str, int] = {"stamp": 4}
    off = 12
    # frame_id
    off = _align(off, 4)
    n = u32.unpack_from(data, off)[0]
    segs.append((off, bytes(data[off:off + 4 + n])))
    off += 4 + n
    # name[]
    off = _align(off, 4)
    count = u32.unpack_from(data, off)[0]
    segs.append((off, bytes(data[off:off + 4])))
    off += 4
    for _ in range(count):
        off = _align(off, 4)
        n = u32.unpack_from(data, off)[0]
        segs.append((off, bytes(data[off:off + 4 + n])))
        off += 4 + n
    for field in ("position", "velocity", "effort"):
        off = _align(off, 4)
        count = u32.unpack_from(data, off)[0]
        segs.append((off, bytes(data[off:off + 4])))
        off += 4
        if count:
            off = _align(off, 8)
        offs[field] = off
        off += 8 * count
    offs["end"] = off
    return segs, offs


class JointEffortReader:
    """(stamp [ns], names, efforts) from the raw CDR bytes of any sensor_msgs/JointState,
    without rclpy (for offline readers such as the review). The layout of the last message
    shape is kept, so a stream of one shape costs a few µs a message; any other shape is
    walked again. Little-endian CDR only (what rclpy writes); raises ValueError otherwise.
    """

    def __init__(self) -> None:
        self._shape: tuple[int, list[tuple[int, int, bytes]]] | None = None
        self._names: tuple[str, ...] = ()
        self._effort: tuple[int, struct.Struct] = (0, struct.Struct("<"))

    def read(self, data: bytes) -> tuple[int, tuple[str, ...], tuple[float, ...]]:
        if not data[1] & 1:
            raise ValueError("big-endian CDR is not supported here")
        shape = self._shape
        if shape is None or len(data) != shape[0] or any(
                data[a:b] != seg for a, b, seg in shape[1]):
            self._learn(data)
        off, vals = self._effort
        return leading_stamp_ns(data), self._names, vals.unpack_from(data, off)

    def _learn(self, data: bytes) -> None:
        segs, offs = joint_state_layout(data)
        n_names = struct.unpack_from("<I", segs[1][1])[0]
        names = tuple(bytes(seg[4:]).rstrip(b"\0").decode() for _, seg in segs[2:2 + n_names])
        n_effort = struct.unpack_from("<I", segs[-1][1])[0]
        self._names = names
        self._effort = (offs["effort"], struct.Struct("<" + "d" * n_effort))
        self._shape = (len(data), [(a, a + len(b), b) for a, b in segs])


class JointStateReader:
    """Read (stamp_ns, values) from the raw CDR bytes of a wheel/motor JointState.

    Fast path: the bytes have the layout of `template` (same frame id, joint names and
    array lengths; checked segment by segment) and at least its exact encoded length
    (what `CdrTemplate` publishes; a longer message with that layout only has a tail), so
    the values are read at fixed offsets (about 1 µs instead of about 10 µs for
    `deserialize_message`). Anything else (another publisher's joint order, extra joints)
    is deserialized and matched by joint name, so a message from any ROS tool is
    understood; `slow_reads` counts those.
    """

    def __init__(self, template: Any, field: str = "effort") -> None:
        from sensor_msgs.msg import JointState

        self._type = JointState
        self._field = field
        self._names = list(template.name)
        n = len(getattr(template, field))
        if n != len(self._names):
            raise ValueError(f"template needs one {field} value per joint")
        data = serialize(template)
        self._len = len(data)  # exact encoded length of the template's layout
        segs, offs = joint_state_layout(data)
        if offs["end"] != self._len:
            raise RuntimeError("JointState layout walk disagrees with the encoded size")
        self._segs = [(a, a + len(b), b) for a, b in segs]
        # when every segment lies before the values: the template's bytes from the frame
        # id to the values (padding zero, as `CdrTemplate` makes them), one compare for
        # the graph's own messages; other bytes (another serializer's padding) are
        # checked segment by segment
        covered = max(b for _, b, _ in self._segs) <= offs[field]
        self._prefix_end = offs[field] if covered else 12
        self._prefix = data[12:self._prefix_end] if covered else None
        self._off = offs[field]
        self._ts = struct.Struct("<iI")
        self._vals = struct.Struct("<" + "d" * n)
        self.slow_reads = 0  # messages that took the deserialize path

    @property
    def length(self) -> int:
        """Exact encoded length of the template's layout [bytes]."""
        return self._len

    def read(self, data: bytes) -> tuple[int, tuple[float, ...]]:
        """Raw CDR -> (stamp [ns], values of `field` in template joint order)."""
        if len(data) >= self._len and data[1] == 1:
            if data[12:self._prefix_end] == self._prefix:
                sec, nsec = self._ts.unpack_from(data, 4)
                return sec * 1_000_000_000 + nsec, self._vals.unpack_from(data, self._off)
            for a, b, seg in self._segs:
                if data[a:b] != seg:
                    break
            else:
                sec, nsec = self._ts.unpack_from(data, 4)
                return sec * 1_000_000_000 + nsec, self._vals.unpack_from(data, self._off)
        from rclpy.serialization import deserialize_message

        self.slow_reads += 1
        msg = deserialize_message(data, self._type)
        stamp = int(msg.header.stamp.sec) * 1_000_000_000 + int(msg.header.stamp.nanosec)
        values = dict(zip(msg.name, getattr(msg, self._field), strict=False))
        try:
            return stamp, tuple(float(values[n]) for n in self._names)
        except KeyError as exc:
            raise ValueError(
                f"JointState without joint {exc} in {self._field} (names {list(msg.name)})"
            ) from exc
