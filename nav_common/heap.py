"""Keep freed memory in the process's heap (glibc), so an update does not map and fault in fresh pages.

Why: PyTorch's CPU allocator has no cache: every activation, gradient and RNN buffer of a PPO update is a
malloc/free. glibc serves blocks above its mmap threshold (128 KiB, raised dynamically up to 32 MiB) with a fresh
mmap and gives memory at the heap's top back to the OS above its trim threshold, so each minibatch maps new pages
and the kernel zero-fills them on first touch: ~36,000 minor page faults and ~0.12 s of system time per update at
the benchmark's settings (32x32 depth, GRU-128, 1,024 samples, 4 epochs x 2 minibatches, one thread). With both
thresholds at 1 GiB the freed blocks are reused from the heap: 0-500 faults an update, and the update's thread CPU
time went from 690-780 to 470-490 us a sample on this 2-core AMD box (load ~6; bench/e2e.py measures it against
the reference in one run: docs/benchmarks.md). The price: the heap keeps the update's peak working set (a few
hundred MB at these settings) instead of returning it between minibatches.

A no-op off glibc (macOS, musl): there the allocator is another one and this setting does not exist.
"""
from __future__ import annotations

import ctypes
import ctypes.util
import sys

M_TRIM_THRESHOLD, M_MMAP_THRESHOLD = -1, -3  # glibc's <malloc.h>
KEEP_BYTES = 1 << 30  # both thresholds: freed blocks under 1 GiB stay in the heap; larger ones are mmapped as before


def _libc():
    if not sys.platform.startswith("linux"):
        return None
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
    except OSError:
        return None
    return libc if hasattr(libc, "mallopt") and hasattr(libc, "gnu_get_libc_version") else None


def retain_freed_memory() -> bool:
    """Set glibc's trim and mmap thresholds to KEEP_BYTES for this process (from now on: it cannot be undone to
    glibc's dynamic default, so bench/e2e.py times the reference in a process of its own). True if applied."""
    libc = _libc()
    if libc is None:
        return False
    return bool(libc.mallopt(M_TRIM_THRESHOLD, KEEP_BYTES)) and bool(libc.mallopt(M_MMAP_THRESHOLD, KEEP_BYTES))
