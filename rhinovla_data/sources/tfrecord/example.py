"""tf.train.Example codec: `parse_example` / `encode_example` / `read_examples`.

A small hand-written protobuf wire-format codec (no .proto, no protobuf package)::

    Example  { Features features = 1; }
    Features { map<string, Feature> feature = 1; }
    Feature  { oneof kind { BytesList bytes_list = 1; FloatList float_list = 2;
                            Int64List int64_list = 3; } }
    BytesList { repeated bytes value = 1; }
    FloatList { repeated float value = 1 [packed]; }
    Int64List { repeated int64 value = 1 [packed]; }

Parsed values: float_list -> np.float32 array, int64_list -> np.int64 array,
bytes_list -> list[bytes]. Packed and unpacked encodings are both accepted. A malformed
Example raises `TFRecordError`.
"""

from __future__ import annotations

import os
from collections.abc import Iterator, Mapping
from typing import Any

import numpy as np

from rhinovla_data.sources.tfrecord.records import TFRecordError, iter_records

__all__ = ["parse_example", "encode_example", "read_examples"]

_VARINT, _I64, _LEN, _I32 = 0, 1, 2, 5


class _ParseError(Exception):
    pass


def _read_varint(buf: bytes, pos: int, end: int) -> tuple[int, int]:
    result = 0
    shift = 0
    while True:
        if pos >= end:
            raise _ParseError(f"truncated varint at byte {pos}")
        b = buf[pos]
        pos += 1
        result |= (b & 0x7F) << shift
        if b < 0x80:
            return result, pos
        shift += 7
        if shift >= 70:
            raise _ParseError(f"varint longer than 10 bytes at byte {pos}")


def _fields(buf: bytes, start: int, end: int) -> Iterator[tuple[int, int, Any, int]]:
    """Yield (field_number, wire_type, value, value_end) over buf[start:end].

    value is an int for VARINT/I32/I64 and the start offset of the payload for LEN
    (payload is buf[value:value_end]).
    """
    pos = start
    while pos < end:
        key, pos = _read_varint(buf, pos, end)
        field, wt = key >> 3, key & 7
        if field == 0:
            raise _ParseError(f"field number 0 at byte {pos}")
        if wt == _VARINT:
            v, pos = _read_varint(buf, pos, end)
            yield field, wt, v, pos
        elif wt == _LEN:
            n, pos = _read_varint(buf, pos, end)
            if pos + n > end:
                raise _ParseError(f"length-delimited field {field} of {n} bytes runs past end at byte {pos}")
            yield field, wt, pos, pos + n
            pos += n
        elif wt == _I32:
            if pos + 4 > end:
                raise _ParseError(f"truncated fixed32 at byte {pos}")
            yield field, wt, int.from_bytes(buf[pos : pos + 4], "little"), pos + 4
            pos += 4
        elif wt == _I64:
            if pos + 8 > end:
                raise _ParseError(f"truncated fixed64 at byte {pos}")
            yield field, wt, int.from_bytes(buf[pos : pos + 8], "little"), pos + 8
            pos += 8
        else:
            raise _ParseError(f"unsupported wire type {wt} (field {field}) at byte {pos}")
    if pos != end:
        raise _ParseError(f"message overruns its length at byte {pos}")


def _decode_packed_varints(buf: bytes, start: int, end: int) -> np.ndarray:
    """Packed varints -> int64 array (two's complement 64-bit), vectorised."""
    if start == end:
        return np.empty(0, dtype=np.int64)
    b = np.frombuffer(buf, dtype=np.uint8, count=end - start, offset=start)
    last = b < 0x80
    if not last[-1]:
        raise _ParseError(f"truncated packed varint ending at byte {end}")
    ends = np.flatnonzero(last)
    starts = np.empty_like(ends)
    starts[0] = 0
    starts[1:] = ends[:-1] + 1
    if int((ends - starts).max()) >= 10:
        raise _ParseError(f"varint longer than 10 bytes in packed field at byte {start}")
    group_start = np.repeat(starts, ends - starts + 1)
    shifts = ((np.arange(b.size) - group_start) * 7).astype(np.uint64)
    parts = (b & 0x7F).astype(np.uint64) << shifts
    return np.bitwise_or.reduceat(parts, starts).view(np.int64)


def _parse_feature(buf: bytes, start: int, end: int) -> np.ndarray | list[bytes]:
    value: np.ndarray | list[bytes] = []
    for field, wt, v, vend in _fields(buf, start, end):
        if wt != _LEN or field not in (1, 2, 3):
            continue  # unknown field: skip (protobuf semantics)
        if field == 1:  # BytesList
            items = []
            for f2, wt2, v2, vend2 in _fields(buf, v, vend):
                if f2 == 1:
                    if wt2 != _LEN:
                        raise _ParseError(f"BytesList.value with wire type {wt2}")
                    items.append(buf[v2:vend2])
            value = items
        elif field == 2:  # FloatList
            pieces = []
            for f2, wt2, v2, vend2 in _fields(buf, v, vend):
                if f2 != 1:
                    continue
                if wt2 == _LEN:  # packed
                    if (vend2 - v2) % 4:
                        raise _ParseError(f"packed FloatList of {vend2 - v2} bytes (not a multiple of 4)")
                    pieces.append(np.frombuffer(buf, dtype="<f4", count=(vend2 - v2) // 4, offset=v2))
                elif wt2 == _I32:
                    pieces.append(np.array([v2], dtype="<u4").view("<f4"))
                else:
                    raise _ParseError(f"FloatList.value with wire type {wt2}")
            value = (np.concatenate(pieces) if pieces else np.empty(0)).astype(np.float32)
        else:  # Int64List
            pieces = []
            for f2, wt2, v2, vend2 in _fields(buf, v, vend):
                if f2 != 1:
                    continue
                if wt2 == _LEN:  # packed
                    pieces.append(_decode_packed_varints(buf, v2, vend2))
                elif wt2 == _VARINT:
                    pieces.append(np.array([v2 & 0xFFFFFFFFFFFFFFFF], dtype=np.uint64).view(np.int64))
                else:
                    raise _ParseError(f"Int64List.value with wire type {wt2}")
            value = np.concatenate(pieces).astype(np.int64) if pieces else np.empty(0, dtype=np.int64)
    return value


def parse_example(data: bytes) -> dict[str, np.ndarray | list[bytes]]:
    """Parse a serialized tf.train.Example.

    Returns {key: value} with float_list -> np.float32 array, int64_list -> np.int64 array,
    bytes_list -> list[bytes] (a Feature with no kind set gives an empty list).
    Raises `TFRecordError` if the bytes are not a well-formed Example.
    """
    buf = bytes(data)
    out: dict[str, np.ndarray | list[bytes]] = {}
    try:
        for field, wt, v, vend in _fields(buf, 0, len(buf)):
            if field != 1 or wt != _LEN:
                continue
            for f2, wt2, v2, vend2 in _fields(buf, v, vend):  # Features
                if f2 != 1 or wt2 != _LEN:
                    continue
                key = b""
                value: np.ndarray | list[bytes] = []
                for f3, wt3, v3, vend3 in _fields(buf, v2, vend2):  # map entry
                    if f3 == 1 and wt3 == _LEN:
                        key = buf[v3:vend3]
                    elif f3 == 2 and wt3 == _LEN:
                        value = _parse_feature(buf, v3, vend3)
                try:
                    name = key.decode("utf-8")
                except UnicodeDecodeError as e:
                    raise _ParseError(f"feature key {key!r} is not UTF-8") from e
                out[name] = value  # later entries win, like protobuf maps
    except _ParseError as e:
        raise TFRecordError(f"malformed tf.train.Example: {e}") from None
    return out


def _varint(v: int) -> bytes:
    v &= 0xFFFFFFFFFFFFFFFF  # negatives: 10-byte two's complement
    out = bytearray()
    while v >= 0x80:
        out.append((v & 0x7F) | 0x80)
        v >>= 7
    out.append(v)
    return bytes(out)


def _len_field(field: int, payload: bytes) -> bytes:
    return _varint((field << 3) | _LEN) + _varint(len(payload)) + payload


def _feature_kind(key: str, value: Any) -> tuple[str, Any]:
    """('bytes'|'float'|'int64', values) for one feature value given to `encode_example`."""
    if isinstance(value, (bytes, bytearray, memoryview, str)):
        value = [value]
    elif isinstance(value, (bool, int, float, np.generic)):
        value = np.asarray([value])
    if isinstance(value, np.ndarray):
        if value.dtype.kind in "SUO":
            value = list(value.ravel())
        elif value.dtype.kind == "f":
            return "float", value.ravel().astype("<f4")
        elif value.dtype.kind in "iub":
            return "int64", value.ravel().astype(np.int64)
        else:
            raise TypeError(f"feature {key!r}: cannot encode numpy dtype {value.dtype}")
    if isinstance(value, (list, tuple)):
        vals = list(value)
        if not vals or all(isinstance(x, (bytes, bytearray, memoryview, str, np.bytes_, np.str_)) for x in vals):
            return "bytes", [x.encode("utf-8") if isinstance(x, str) else bytes(x) for x in vals]
        if all(isinstance(x, (bool, int, np.integer, np.bool_)) for x in vals):
            return "int64", np.array([int(x) for x in vals], dtype=np.int64)
        if all(isinstance(x, (bool, int, float, np.integer, np.floating, np.bool_)) for x in vals):
            return "float", np.array(vals, dtype="<f4")
        raise TypeError(f"feature {key!r}: list mixes bytes/str and numbers or holds other types")
    raise TypeError(f"feature {key!r}: cannot encode value of type {type(value).__name__}")


def encode_example(features: Mapping[str, Any]) -> bytes:
    """Serialize {key: value} as a tf.train.Example (the inverse of `parse_example`).

    Values: float numpy arrays / lists of floats / floats -> float_list (packed float32);
    integer or bool arrays / lists of ints / ints -> int64_list (packed varints);
    bytes / str / lists of them -> bytes_list (str as UTF-8). An empty list -> empty bytes_list;
    give an empty np.float32 / np.int64 array for an empty float_list / int64_list.
    """
    entries = []
    for key, value in features.items():
        kind, vals = _feature_kind(key, value)
        if kind == "bytes":
            inner = b"".join(_len_field(1, v) for v in vals)
            feature = _len_field(1, inner)
        elif kind == "float":
            inner = _len_field(1, vals.tobytes()) if vals.size else b""
            feature = _len_field(2, inner)
        else:
            inner = _len_field(1, b"".join(_varint(int(v)) for v in vals.tolist())) if vals.size else b""
            feature = _len_field(3, inner)
        entry = _len_field(1, str(key).encode("utf-8")) + _len_field(2, feature)
        entries.append(_len_field(1, entry))
    return _len_field(1, b"".join(entries))


def read_examples(path: str | os.PathLike, verify: bool = True) -> Iterator[dict[str, np.ndarray | list[bytes]]]:
    """Yield the parsed tf.train.Example of every record of the TFRecord file at `path`."""
    offset = 0
    for i, rec in enumerate(iter_records(path, verify=verify)):
        try:
            yield parse_example(rec)
        except TFRecordError as e:
            raise TFRecordError(e.detail, path=path, record=i, offset=offset) from None
        offset += len(rec) + 16
