"""Heap memory a finished phase of a run freed, handed back to the system (glibc's `malloc_trim`).

glibc returns freed memory to the kernel only from the top of each arena; what a phase frees
below live blocks (the first episode loaded to pin view sizes, a shard's encoders, frames and
arrow buffers, the merge's row groups) stays resident and is reused only by allocations that
happen to fit it. Each phase of a multi-shard run then starts from the previous one's
high-water mark, so the run's peak climbs over its first phases though nothing it holds
grows. `trim()` between phases releases the free pages of every arena (a few ms).
bench/results/memory.md measures the effect (64 episodes, per phase: shards 884-898 -> 876-887
MiB, merge 908 -> 878, sidecar pass 925 -> 886).

Elsewhere than glibc (macOS, musl) it does nothing.
"""

from __future__ import annotations

import ctypes
import functools
import sys


@functools.cache
def _malloc_trim():
    if not sys.platform.startswith("linux"):
        return None
    try:
        fn = ctypes.CDLL(None).malloc_trim  # the process's C library; glibc only
    except (OSError, AttributeError):
        return None
    fn.argtypes, fn.restype = [ctypes.c_size_t], ctypes.c_int
    return fn


def trim() -> bool:
    """Release the free heap pages of every malloc arena; True if the C library could."""
    fn = _malloc_trim()
    return bool(fn is not None and fn(0))
