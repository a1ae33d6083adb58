"""glibc's allocator told to keep freed memory, so numpy's arrays stop costing page faults.

glibc serves an allocation above its mmap threshold (128 KiB at first, raised as large blocks
are freed) by a fresh ``mmap`` and returns it at ``free``, and it trims the heap's top back
to the OS beyond 128 KiB: the identification's arrays (a 10,001-sample record is 80 KiB real,
160 KiB complex, dozens a fit) came back as new pages each time, every page a fault on first
touch. ``bench/ident_speed.py``: refined fit 44.9 -> 26.5 ms, moments 4.1 -> 3.2 ms. The
process keeps up to ``TRIM_BYTES`` of freed memory instead.
"""

from __future__ import annotations

import ctypes
import os

M_TRIM_THRESHOLD = -1
M_MMAP_THRESHOLD = -3
MMAP_BYTES = 32 << 20
"""Blocks below this come from the heap (glibc's largest allowed threshold on 64 bits)."""
TRIM_BYTES = 128 << 20
"""Free memory at the heap's top kept for the next arrays, not given back."""
_OWN_SETTINGS = ("MALLOC_MMAP_THRESHOLD_", "MALLOC_TRIM_THRESHOLD_", "MALLOC_TOP_PAD_")


def keep_freed_memory() -> bool:
    """Whether the thresholds were set: on glibc, unless the environment sets its own."""
    if not _glibc() or any(v in os.environ for v in _OWN_SETTINGS):
        return False
    try:
        mallopt = ctypes.CDLL(None).mallopt
    except (OSError, AttributeError):
        return False
    return bool(mallopt(M_MMAP_THRESHOLD, MMAP_BYTES)) and bool(
        mallopt(M_TRIM_THRESHOLD, TRIM_BYTES)
    )


def _glibc() -> bool:
    try:
        return os.confstr("CS_GNU_LIBC_VERSION").startswith("glibc")
    except (ValueError, OSError, AttributeError):  # not glibc, or not even POSIX
        return False
