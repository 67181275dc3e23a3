"""LZF compression (the codec of PCL's ``binary_compressed`` PCD files), as numba kernels.

The LZF stream is a sequence of runs, each introduced by a control byte ``c``:

* ``c < 32``: a literal run, the next ``c + 1`` bytes are copied as they are;
* ``c >= 32``: a back-reference of length ``(c >> 5) + 2`` (``c >> 5 == 7`` means "7 plus
  the next byte"), whose distance back from the output position is
  ``((c & 0x1f) << 8) + next_byte + 1``; the copy may overlap its own output.

`lzf_decompress` checks every bound and says which one a corrupt stream broke;
`lzf_compress` is a small greedy hash-chain compressor producing valid LZF (used for
writing ``binary_compressed`` PCD files and for tests).
"""

from __future__ import annotations

import numpy as np
from numba import njit

from mapqual.core.base.errors import FormatError

# Error codes returned by the kernels (negative lengths).
_TRUNCATED = -1  # the stream ends inside a run
_OVERFLOW = -2  # the output would exceed the announced size
_BAD_REFERENCE = -3  # a back-reference points before the start of the output

_MAX_OFFSET = 1 << 13  # 8192
_MAX_MATCH = 264  # (7 + 255) + 2
_HASH_LOG = 14


@njit(cache=True)
def _decompress_kernel(src, dst):
    ip = 0
    op = 0
    n_in = src.shape[0]
    n_out = dst.shape[0]
    while ip < n_in:
        ctrl = np.int64(src[ip])
        ip += 1
        if ctrl < 32:
            length = ctrl + 1
            if ip + length > n_in:
                return _TRUNCATED
            if op + length > n_out:
                return _OVERFLOW
            for i in range(length):
                dst[op + i] = src[ip + i]
            ip += length
            op += length
        else:
            length = ctrl >> 5
            if length == 7:
                if ip >= n_in:
                    return _TRUNCATED
                length += np.int64(src[ip])
                ip += 1
            if ip >= n_in:
                return _TRUNCATED
            ref = op - ((ctrl & 0x1F) << 8) - np.int64(src[ip]) - 1
            ip += 1
            length += 2
            if ref < 0:
                return _BAD_REFERENCE
            if op + length > n_out:
                return _OVERFLOW
            for i in range(length):  # byte by byte: the copy may overlap its source
                dst[op + i] = dst[ref + i]
            op += length
    return op


@njit(cache=True)
def _compress_kernel(src, dst):
    n = src.shape[0]
    mask = (1 << _HASH_LOG) - 1
    table = np.full(1 << _HASH_LOG, -1, dtype=np.int64)
    ip = 0
    op = 1  # dst[0] is the control byte of the first literal run
    lit_pos = 0
    lit = 0
    while ip < n:
        matched = False
        if ip + 2 < n:
            v = (np.int64(src[ip]) << 16) | (np.int64(src[ip + 1]) << 8) | np.int64(src[ip + 2])
            h = ((v * 2654435761) >> 10) & mask
            ref = table[h]
            table[h] = ip
            if ref >= 0:
                off = ip - ref - 1
                if (
                    off < _MAX_OFFSET
                    and src[ref] == src[ip]
                    and src[ref + 1] == src[ip + 1]
                    and src[ref + 2] == src[ip + 2]
                ):
                    max_len = min(_MAX_MATCH, n - ip)
                    length = 3
                    while length < max_len and src[ref + length] == src[ip + length]:
                        length += 1
                    if lit > 0:  # close the pending literal run
                        dst[lit_pos] = lit - 1
                    else:  # no literal pending: reuse its control byte slot
                        op -= 1
                    code = length - 2
                    if code < 7:
                        dst[op] = (code << 5) | (off >> 8)
                        op += 1
                    else:
                        dst[op] = (7 << 5) | (off >> 8)
                        dst[op + 1] = code - 7
                        op += 2
                    dst[op] = off & 0xFF
                    op += 1
                    ip += length
                    lit = 0
                    lit_pos = op
                    op += 1
                    matched = True
        if not matched:
            dst[op] = src[ip]
            op += 1
            ip += 1
            lit += 1
            if lit == 32:
                dst[lit_pos] = 31
                lit = 0
                lit_pos = op
                op += 1
    if lit > 0:
        dst[lit_pos] = lit - 1
    else:
        op -= 1
    return op


def lzf_decompress(data: bytes | np.ndarray, size: int, where: str = "LZF stream") -> bytes:
    """Decompress an LZF stream that must expand to exactly ``size`` bytes."""
    src = np.frombuffer(data, dtype=np.uint8) if not isinstance(data, np.ndarray) else data.view(np.uint8)
    dst = np.empty(int(size), dtype=np.uint8)
    n = int(_decompress_kernel(src, dst)) if src.size else 0
    if n == _TRUNCATED:
        raise FormatError(f"{where}: compressed data is truncated (a run is cut off)")
    if n == _OVERFLOW:
        raise FormatError(f"{where}: compressed data expands to more than the announced {size} bytes")
    if n == _BAD_REFERENCE:
        raise FormatError(f"{where}: compressed data is corrupt (a back-reference points before the start)")
    if n != size:
        raise FormatError(f"{where}: compressed data expands to {n} bytes; the header announces {size}")
    return dst.tobytes()


def lzf_compress(data: bytes | np.ndarray) -> bytes:
    """Compress bytes with LZF (never fails: incompressible data grows by 1 byte per 32)."""
    src = (
        np.frombuffer(data, dtype=np.uint8)
        if not isinstance(data, np.ndarray)
        else np.ascontiguousarray(data).view(np.uint8).ravel()
    )
    if src.size == 0:
        return b""
    dst = np.empty(src.size + src.size // 32 + 16, dtype=np.uint8)
    n = int(_compress_kernel(src, dst))
    return dst[:n].tobytes()
