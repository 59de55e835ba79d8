"""Read and write TFRecord files (RLDS / TFDS shards) without TensorFlow.

Three layers, each usable alone:

* framing -- `iter_records` / `write_tfrecord`. A TFRecord file is a sequence of records::

      uint64 length            (little endian)
      uint32 masked_crc32c(length bytes)
      byte   data[length]
      uint32 masked_crc32c(data)

  with ``masked(crc) = ((crc >> 15) | (crc << 17)) + 0xa282ead8 (mod 2**32)`` and CRC32C the
  Castagnoli CRC. Both CRCs are checked by default; a mismatch or a truncated file raises
  `TFRecordError` naming the file, the record number (0-based), its byte offset and the problem.

* tf.train.Example -- `parse_example` / `encode_example`, a small hand-written protobuf
  wire-format codec (no .proto, no protobuf package)::

      Example  { Features features = 1; }
      Features { map<string, Feature> feature = 1; }
      Feature  { oneof kind { BytesList bytes_list = 1; FloatList float_list = 2;
                              Int64List int64_list = 3; } }
      BytesList { repeated bytes value = 1; }
      FloatList { repeated float value = 1 [packed]; }
      Int64List { repeated int64 value = 1 [packed]; }

  Parsed values: float_list -> np.float32 array, int64_list -> np.int64 array,
  bytes_list -> list[bytes]. Packed and unpacked encodings are both accepted.

* RLDS -- `rlds_episode` turns one parsed episode Example (TFDS flattens the nested episode
  into keys such as ``steps/observation/state`` holding all T steps back to back) into per-step
  arrays shaped (T, *shape) from TFDS ``features.json``.

CRC32C runs on numpy: the data is cut into equal lanes whose CRCs are computed side by side
(one vectorised table step per byte column), then combined with the "shift by L zero bytes"
operator (CRC is linear over GF(2)). A pure-Python table loop (`crc32c_py`) is the reference
and handles short inputs.
"""

from __future__ import annotations

import json
import os
import struct
import zlib
from collections.abc import Iterable, Iterator, Mapping
from functools import lru_cache
from pathlib import Path
from typing import Any

import numpy as np

from rhinovla_data.errors import EpisodeError, RhinoVLAError

__all__ = [
    "TFRecordError",
    "crc32c",
    "crc32c_py",
    "masked_crc32c",
    "iter_records",
    "write_tfrecord",
    "parse_example",
    "encode_example",
    "read_examples",
    "load_features_json",
    "flatten_features_json",
    "rlds_episode",
    "read_rlds_episodes",
]


class TFRecordError(RhinoVLAError):
    """A TFRecord file or a tf.train.Example in it is damaged or malformed.

    The message names the file, the record number (0-based), the byte offset of the record's
    header and the problem, e.g. ``x.tfrecord: record 3 at byte offset 41234: data CRC
    mismatch: expected 0x1a2b3c4d (stored), actual 0x55667788 (computed)``.
    """

    def __init__(
        self,
        message: str,
        *,
        path: str | os.PathLike | None = None,
        record: int | None = None,
        offset: int | None = None,
    ):
        self.path = None if path is None else str(path)
        self.record = record
        self.offset = offset
        self.detail = message
        where = []
        if self.path is not None:
            where.append(self.path)
        if record is not None:
            loc = f"record {record}"
            if offset is not None:
                loc += f" at byte offset {offset}"
            where.append(loc)
        super().__init__(": ".join([*where, message]))


# --------------------------------------------------------------------------------------------
# CRC32C (Castagnoli), reflected polynomial 0x82F63B78, init and final xor 0xFFFFFFFF.
# --------------------------------------------------------------------------------------------

_POLY = 0x82F63B78
_MASK_DELTA = 0xA282EAD8


def _make_table() -> list[int]:
    table = []
    for i in range(256):
        c = i
        for _ in range(8):
            c = (c >> 1) ^ _POLY if c & 1 else c >> 1
        table.append(c)
    return table


_T0 = _make_table()
# Slicing-by-8 tables: _TS[k][b] = CRC register after byte b followed by k zero bytes.
_TS = [_T0]
for _k in range(1, 8):
    _prev = _TS[-1]
    _TS.append([(_prev[i] >> 8) ^ _T0[_prev[i] & 0xFF] for i in range(256)])
del _k, _prev
_T0_NP = np.array(_T0, dtype=np.uint32)
_U8 = struct.Struct("<II")


def crc32c_py(data: bytes | bytearray | memoryview, crc: int = 0) -> int:
    """CRC32C of `data` (continuing from a previous `crc`), pure Python, slicing-by-8 tables."""
    mv = memoryview(data).cast("B")
    reg = crc ^ 0xFFFFFFFF
    n8 = len(mv) - len(mv) % 8
    if n8:
        t0, t1, t2, t3, t4, t5, t6, t7 = _TS
        for lo, hi in _U8.iter_unpack(mv[:n8]):
            reg ^= lo
            reg = (
                t7[reg & 0xFF] ^ t6[(reg >> 8) & 0xFF] ^ t5[(reg >> 16) & 0xFF] ^ t4[reg >> 24]
                ^ t3[hi & 0xFF] ^ t2[(hi >> 8) & 0xFF] ^ t1[(hi >> 16) & 0xFF] ^ t0[hi >> 24]
            )
    t0 = _T0
    for b in mv[n8:]:
        reg = t0[(reg ^ b) & 0xFF] ^ (reg >> 8)
    return reg ^ 0xFFFFFFFF


def _zero_byte_op() -> list[int]:
    """Columns of the GF(2) matrix that advances the raw CRC register over one zero byte."""
    return [(_T0[(1 << j) & 0xFF] ^ ((1 << j) >> 8)) for j in range(32)]


def _mat_apply(cols: list[int], v: int) -> int:
    out = 0
    j = 0
    while v:
        if v & 1:
            out ^= cols[j]
        v >>= 1
        j += 1
    return out


def _mat_mul(a: list[int], b: list[int]) -> list[int]:
    """Columns of A @ B (apply B first, then A)."""
    return [_mat_apply(a, col) for col in b]


@lru_cache(maxsize=32)
def _shift_tables(nbytes: int) -> tuple[list[int], list[int], list[int], list[int]]:
    """Byte tables for the operator "advance the raw register over `nbytes` zero bytes"."""
    result: list[int] | None = None
    power = _zero_byte_op()
    n = nbytes
    while n:
        if n & 1:
            result = power if result is None else _mat_mul(power, result)
        n >>= 1
        if n:
            power = _mat_mul(power, power)
    assert result is not None
    tables = []
    for k in range(4):
        cols = result[8 * k : 8 * k + 8]
        t = [0] * 256
        for v in range(1, 256):
            low = v & -v
            t[v] = t[v ^ low] ^ cols[low.bit_length() - 1]
        tables.append(t)
    return tables[0], tables[1], tables[2], tables[3]


_NUMPY_MIN = 8192  # below this the pure-Python loop is as fast
_NUMPY_BLOCK = 1 << 24  # 16 MiB per vectorised pass


def crc32c(data: bytes | bytearray | memoryview, crc: int = 0) -> int:
    """CRC32C (Castagnoli) of `data`, continuing from `crc` (0 for a fresh CRC).

    Long inputs are cut into ``lanes`` equal lanes of ``width`` bytes (front-padded with zeros,
    which leave a zero register unchanged); the lanes' raw CRCs are computed together, one numpy
    table step per byte column, then folded with the "advance over `width` zero bytes" operator.
    """
    buf = np.frombuffer(data, dtype=np.uint8)
    n = buf.size
    if n < _NUMPY_MIN:
        return crc32c_py(data, crc)
    if n > _NUMPY_BLOCK:  # bound the temporary copies: CRC continues block by block
        for start in range(0, n, _NUMPY_BLOCK):
            crc = _crc32c_lanes(buf[start : start + _NUMPY_BLOCK], crc)
        return crc
    return _crc32c_lanes(buf, crc)


def _crc32c_lanes(buf: np.ndarray, crc: int) -> int:
    n = buf.size
    if n < _NUMPY_MIN:
        return crc32c_py(buf, crc)
    # Lane width: a power of two near sqrt(n), so columns and fold cost about the same.
    width = 1 << max(8, (int(n**0.5) - 1).bit_length() - 1)
    lanes = -(-n // width)
    pad = lanes * width - n
    grid = np.zeros(lanes * width, dtype=np.uint8)
    grid[pad:] = buf
    # The initial register (crc ^ 0xFFFFFFFF) folds into the first 4 data bytes (reflected CRC).
    init = (crc ^ 0xFFFFFFFF).to_bytes(4, "little")
    grid[pad : pad + 4] ^= np.frombuffer(init, dtype=np.uint8)
    cols = np.ascontiguousarray(grid.reshape(lanes, width).T)  # (width, lanes)
    reg = np.zeros(lanes, dtype=np.uint32)
    table = _T0_NP
    idx = np.empty(lanes, dtype=np.uint32)
    for col in cols:
        np.bitwise_xor(reg, col, out=idx)
        np.bitwise_and(idx, 0xFF, out=idx)
        np.right_shift(reg, 8, out=reg)
        np.bitwise_xor(reg, table[idx], out=reg)
    s0, s1, s2, s3 = _shift_tables(width)
    acc = 0
    for r in reg.tolist():
        acc = s0[acc & 0xFF] ^ s1[(acc >> 8) & 0xFF] ^ s2[(acc >> 16) & 0xFF] ^ s3[acc >> 24] ^ r
    return acc ^ 0xFFFFFFFF


def masked_crc32c(data: bytes | bytearray | memoryview) -> int:
    """The masked CRC32C stored in TFRecord framing."""
    c = crc32c(data)
    return ((((c >> 15) | (c << 17)) & 0xFFFFFFFF) + _MASK_DELTA) & 0xFFFFFFFF


# --------------------------------------------------------------------------------------------
# TFRecord framing
# --------------------------------------------------------------------------------------------

_HEADER = struct.Struct("<QI")
_FOOTER = struct.Struct("<I")


def iter_records(path: str | os.PathLike, verify: bool = True) -> Iterator[bytes]:
    """Yield the records of the TFRecord file at `path`, in order.

    With `verify` (default) both the length CRC and the data CRC of every record are checked.
    Raises `TFRecordError` on a CRC mismatch or a truncated file (naming file, record, offset).
    """
    path = Path(path)
    with open(path, "rb") as f:
        record = 0
        offset = 0
        while True:
            header = f.read(_HEADER.size)
            if not header:
                return
            if len(header) < _HEADER.size:
                raise TFRecordError(
                    f"truncated file: record header needs {_HEADER.size} bytes, "
                    f"only {len(header)} left",
                    path=path, record=record, offset=offset,
                )
            length, stored_len_crc = _HEADER.unpack(header)
            if verify:
                actual = masked_crc32c(header[:8])
                if actual != stored_len_crc:
                    raise TFRecordError(
                        f"length CRC mismatch: expected 0x{stored_len_crc:08x} (stored), "
                        f"actual 0x{actual:08x} (computed over length field {length})",
                        path=path, record=record, offset=offset,
                    )
            body = f.read(length + _FOOTER.size)
            if len(body) < length + _FOOTER.size:
                raise TFRecordError(
                    f"truncated file: record of {length} data bytes needs {length + 4} bytes "
                    f"after its header, only {len(body)} left",
                    path=path, record=record, offset=offset,
                )
            data = body[:length]
            if verify:
                (stored_data_crc,) = _FOOTER.unpack_from(body, length)
                actual = masked_crc32c(data)
                if actual != stored_data_crc:
                    raise TFRecordError(
                        f"data CRC mismatch: expected 0x{stored_data_crc:08x} (stored), "
                        f"actual 0x{actual:08x} (computed over {length} data bytes)",
                        path=path, record=record, offset=offset,
                    )
            yield data
            record += 1
            offset += _HEADER.size + length + _FOOTER.size


def write_tfrecord(path: str | os.PathLike, records: Iterable[bytes]) -> int:
    """Write `records` to a TFRecord file at `path` (overwritten). Returns the record count."""
    count = 0
    with open(path, "wb") as f:
        for rec in records:
            rec = bytes(rec)
            length = struct.pack("<Q", len(rec))
            f.write(length)
            f.write(_FOOTER.pack(masked_crc32c(length)))
            f.write(rec)
            f.write(_FOOTER.pack(masked_crc32c(rec)))
            count += 1
    return count


# --------------------------------------------------------------------------------------------
# Protobuf wire format: tf.train.Example
# --------------------------------------------------------------------------------------------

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


# --------------------------------------------------------------------------------------------
# RLDS episodes (TFDS features.json)
# --------------------------------------------------------------------------------------------

_IMAGE_MAGIC = (b"\xff\xd8\xff", b"\x89PNG")


def load_features_json(path: str | os.PathLike) -> dict:
    """Load a TFDS ``features.json`` (a file, or a dataset version folder holding one)."""
    p = Path(path)
    if p.is_dir():
        p = p / "features.json"
    with open(p, encoding="utf-8") as f:
        return json.load(f)


def _dims(tensor: Mapping) -> tuple[int, ...]:
    return tuple(int(d) for d in tensor.get("shape", {}).get("dimensions", []))


def flatten_features_json(features_json: Mapping) -> dict[str, dict]:
    """{flat key (as stored in the Example, e.g. 'steps/observation/state'): spec}.

    spec: {'kind': 'tensor'|'image'|'text'|'label'|'other', 'shape': tuple (per step),
    'dtype': str, 'encoding': str, 'sequence': bool (inside a Dataset/Sequence)}.
    """
    out: dict[str, dict] = {}

    def walk(node: Mapping, prefix: str, in_seq: bool) -> None:
        if "featuresDict" in node:
            for k, v in node["featuresDict"].get("features", {}).items():
                walk(v, f"{prefix}{k}/", in_seq)
            return
        if "sequence" in node:
            walk(node["sequence"]["feature"], prefix, True)
            return
        key = prefix.rstrip("/")
        spec: dict[str, Any] = {"sequence": in_seq, "encoding": "none"}
        if "tensor" in node:
            t = node["tensor"]
            spec.update(kind="tensor", shape=_dims(t), dtype=t.get("dtype", "float32"),
                        encoding=t.get("encoding", "none") or "none")
        elif "image" in node:
            t = node["image"]
            spec.update(kind="image", shape=_dims(t), dtype=t.get("dtype", "uint8"),
                        format=t.get("encodingFormat", ""))
        elif "text" in node:
            spec.update(kind="text", shape=(), dtype="string")
        elif "classLabel" in node:
            spec.update(kind="label", shape=(), dtype="int64")
        else:
            spec.update(kind="other", shape=None, dtype=None)
        out[key] = spec

    walk(features_json, "", False)
    return out


def _np_dtype(name: str | None) -> np.dtype | None:
    if not name or name in ("string", "str"):
        return None
    try:
        return np.dtype("bool" if name == "bool" else name)
    except TypeError:
        return None


def _looks_text(key: str, vals: list[bytes]) -> bool:
    leaf = key.rsplit("/", 1)[-1]
    if leaf.startswith(("image", "depth", "rgb", "wrist")) or any(v.startswith(_IMAGE_MAGIC) for v in vals):
        return False
    try:
        for v in vals:
            v.decode("utf-8")
    except UnicodeDecodeError:
        return False
    return True


def _convert(key: str, value: np.ndarray | list[bytes], count: int | None,
             spec: dict | None, problems: list[str]) -> Any:
    """Shape one flat feature: count=T for per-step keys (leading axis T), None for episode keys."""
    lead = () if count is None else (count,)
    if (isinstance(value, list) and not value and spec and spec["kind"] in ("tensor", "label")
            and spec["encoding"] == "none" and spec["dtype"] not in ("string", "str")):
        value = np.empty(0, dtype=np.float32)  # an empty Feature (no kind set) for a numeric key
    if isinstance(value, list):  # bytes_list
        kind = spec["kind"] if spec else None
        if spec and kind == "tensor" and spec["encoding"] in ("bytes", "zlib"):
            dt = _np_dtype(spec["dtype"])
            shape = spec["shape"]
            arrs = []
            for v in value:
                raw = zlib.decompress(v) if spec["encoding"] == "zlib" else v
                arrs.append(np.frombuffer(raw, dtype=dt).reshape(shape))
            if count is not None and len(arrs) != count:
                problems.append(f"{key}: {len(arrs)} encoded tensors for {count} steps")
                return value
            if count is None:
                return arrs[0] if len(arrs) == 1 else arrs
            return np.stack(arrs) if arrs else np.empty((0, *shape), dtype=dt)
        text = kind == "text" if spec else _looks_text(key, value)
        vals: list = [v.decode("utf-8", errors="replace") for v in value] if text else list(value)
        if count is None:
            return vals[0] if len(vals) == 1 else vals
        if len(vals) == count:
            return vals
        if count and len(vals) % count == 0:
            k = len(vals) // count
            return [vals[i * k : (i + 1) * k] for i in range(count)]
        problems.append(f"{key}: {len(vals)} byte strings do not split into {count} steps")
        return vals
    # numeric
    arr = value
    shape = spec["shape"] if spec and spec.get("shape") is not None else None
    dt = _np_dtype(spec["dtype"]) if spec else None
    if shape is not None and shape.count(-1) <= 1:
        per = int(np.prod([d for d in shape if d != -1], dtype=np.int64)) if shape else 1
        n_lead = count if count is not None else 1
        if -1 in shape:
            ok = per > 0 and arr.size % (n_lead * per) == 0 if n_lead else arr.size == 0
        else:
            ok = arr.size == n_lead * per
        if not ok:
            problems.append(f"{key}: {arr.size} values do not fit {lead + shape}"
                            f" ({'per-step shape ' + str(shape) if count is not None else 'shape'})")
            return arr
        out = arr.reshape(lead + shape) if arr.size or -1 not in shape else arr.reshape(
            lead + tuple(0 if d == -1 else d for d in shape))
    elif count is not None:
        if count == 0:
            if arr.size:
                problems.append(f"{key}: {arr.size} values for 0 steps")
            out = arr.reshape(0)
        elif arr.size % count:
            problems.append(f"{key}: {arr.size} values do not split into {count} steps")
            return arr
        else:
            per = arr.size // count
            out = arr.reshape(count) if per == 1 and shape is None else arr.reshape(count, per)
    else:
        out = arr
        if shape is None and arr.size == 1:
            out = arr.reshape(())
    if dt is not None and out.dtype != dt:
        out = out.astype(dt)
    if out.ndim == 0:
        return out[()]  # numpy scalar
    return out


def _step_count(example: Mapping[str, Any], step_keys: list[str], specs: dict[str, dict]) -> int:
    """T = len(steps/is_first); else inferred from a key whose per-step size is known."""
    if "steps/is_first" in example:
        return len(example["steps/is_first"])
    for k in step_keys:
        spec = specs.get(k)
        if spec and spec.get("shape") is not None and -1 not in spec["shape"]:
            per = 1 if spec["kind"] in ("image", "text") or spec["encoding"] != "none" else int(
                np.prod(spec["shape"], dtype=np.int64))
            if per > 0:
                return len(example[k]) // per
    lists = [len(example[k]) for k in step_keys if isinstance(example[k], list)]
    if lists:
        return lists[0]
    return min((len(example[k]) for k in step_keys), default=0)


def rlds_episode(example: Mapping[str, Any], features_json: Mapping | str | os.PathLike | None = None) -> dict:
    """Split one parsed RLDS episode Example into per-step arrays.

    Returns::

        {"num_steps": T,
         "steps": {"action": (T, 7) float32, "observation/state": (T, 7) float32,
                   "observation/image_0": [T JPEG bytes], "language_instruction": [T str],
                   "is_first": (T,) bool, ...},
         "episode_metadata": {"file_path": str, "episode_id": np.int32, ...}}

    T is ``len(steps/is_first)`` (else inferred from another steps/ key). With
    `features_json` (TFDS features.json as a dict, or its path) per-step values are reshaped to
    (T, *shape) and cast to the declared dtype (TFDS stores bool/int32 as int64); Text features
    become str, Image features stay encoded bytes (blank cameras included, as stored). Without
    it, numeric keys become (T,) or (T, k) and UTF-8 bytes that are not images become str.
    Keys of ``episode_metadata/`` lose the prefix; other non-step keys keep their full name.
    Raises `EpisodeError` when a steps/ key does not split into T steps.
    """
    if features_json is not None and not isinstance(features_json, Mapping):
        features_json = load_features_json(features_json)
    specs = flatten_features_json(features_json) if features_json is not None else {}

    step_keys = [k for k in example if k.startswith("steps/")]
    count = _step_count(example, step_keys, specs)

    problems: list[str] = []
    meta: dict[str, Any] = {}
    for key, value in example.items():
        if key.startswith("steps/"):
            continue
        name = key[len("episode_metadata/"):] if key.startswith("episode_metadata/") else key
        meta[name] = _convert(key, value, None, specs.get(key), problems)
    steps: dict[str, Any] = {}
    for key in step_keys:
        steps[key[len("steps/"):]] = _convert(key, example[key], count, specs.get(key), problems)
    if problems:
        ep = meta.get("episode_id", meta.get("file_path", "?"))
        raise EpisodeError(str(ep), problems)
    return {"num_steps": count, "steps": steps, "episode_metadata": meta}


def read_rlds_episodes(path: str | os.PathLike, features_json: Mapping | str | os.PathLike | None = None,
                       verify: bool = True) -> Iterator[dict]:
    """Yield `rlds_episode` of every Example in one RLDS TFRecord shard.

    If `features_json` is None, ``features.json`` next to the shard is used when present.
    """
    path = Path(path)
    if features_json is None and (path.parent / "features.json").is_file():
        features_json = path.parent / "features.json"
    if features_json is not None and not isinstance(features_json, Mapping):
        features_json = load_features_json(features_json)
    for example in read_examples(path, verify=verify):
        yield rlds_episode(example, features_json)
