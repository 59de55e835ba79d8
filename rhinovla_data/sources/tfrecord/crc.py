"""CRC32C (Castagnoli) checksums for TFRecord framing, pure Python and numpy.

Reflected polynomial 0x82F63B78, init and final xor 0xFFFFFFFF. TFRecord stores the *masked*
CRC, ``masked(crc) = ((crc >> 15) | (crc << 17)) + 0xa282ead8 (mod 2**32)`` (`masked_crc32c`).

`crc32c` runs on numpy: the data is cut into equal lanes whose CRCs are computed side by side
(one vectorised table step per byte column), then combined with the "shift by L zero bytes"
operator (CRC is linear over GF(2)). A pure-Python table loop (`crc32c_py`) is the reference
and handles short inputs.
"""

from __future__ import annotations

import struct
from functools import lru_cache

import numpy as np

__all__ = ["crc32c", "crc32c_py", "masked_crc32c"]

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
