"""A minimal protobuf wire-format scanner for the hot read paths (images and event packets).

``scan`` returns, per field number, the scalar value (varint, fixed32, fixed64) or the
(start, end) byte span of a length-delimited field, without copying; repeated fields keep
every occurrence. Anything unexpected raises ``DataError`` and callers fall back to protobuf.
"""

from __future__ import annotations

from ..errors import DataError

Field = int | tuple[int, int]


def varint(buf: memoryview, i: int) -> tuple[int, int]:
    """Decode the varint at ``i`` → (value, next index)."""
    shift = value = 0
    while True:
        if i >= len(buf) or shift > 63:
            raise DataError("truncated or overlong varint")
        b = buf[i]
        i += 1
        value |= (b & 0x7F) << shift
        if b < 0x80:
            return value, i
        shift += 7


def scan(buf: memoryview) -> dict[int, list[Field]]:
    """Fields of one serialized message (top level only)."""
    out: dict[int, list[Field]] = {}
    i, n = 0, len(buf)
    while i < n:
        tag, i = varint(buf, i)
        number, wire = tag >> 3, tag & 7
        value: Field
        if wire == 0:
            value, i = varint(buf, i)
        elif wire == 2:
            size, i = varint(buf, i)
            if i + size > n:
                raise DataError("length-delimited field runs past the message")
            value, i = (i, i + size), i + size
        elif wire == 5:
            value, i = int.from_bytes(buf[i : i + 4], "little"), i + 4
        elif wire == 1:
            value, i = int.from_bytes(buf[i : i + 8], "little"), i + 8
        else:
            raise DataError(f"unsupported wire type {wire}")
        out.setdefault(number, []).append(value)
    if i != n:
        raise DataError("message ends inside a field")
    return out


def stamp(buf: memoryview, span: tuple[int, int] | None) -> int:
    """A ``google.protobuf.Timestamp`` submessage at ``span`` → int ns (0 when absent)."""
    if span is None:
        return 0
    f = scan(buf[span[0] : span[1]])
    seconds = f.get(1, [0])[0]
    nanos = f.get(2, [0])[0]
    if not isinstance(seconds, int) or not isinstance(nanos, int):
        raise DataError("malformed timestamp")
    return seconds * 1_000_000_000 + nanos


def span_of(fields: dict[int, list[Field]], number: int) -> tuple[int, int] | None:
    """The (last) span of a length-delimited field, or None."""
    values = fields.get(number)
    if not values:
        return None
    v = values[-1]
    if not isinstance(v, tuple):
        raise DataError(f"field {number} is not length-delimited")
    return v


def scalar(fields: dict[int, list[Field]], number: int, default: int = 0) -> int:
    values = fields.get(number)
    if not values:
        return default
    v = values[-1]
    if isinstance(v, tuple):
        raise DataError(f"field {number} is not a scalar")
    return v
