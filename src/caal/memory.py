"""The C heap of a process caal owns (its command, its worker processes): freed memory kept for reuse.

A frame's work allocates and frees arrays of a few hundred kB to a few MB. glibc's malloc returns the top of
the heap to the system whenever 128 kB of it are free, so in a long batch every frame grew the heap again,
page by zeroed page (measured: ``caal label`` on 10^4 frames spent 12 s of its 93 s CPU in the kernel, 50 000
``brk`` calls; 5 s with the heap kept). Only for processes caal runs itself: a library call leaves its caller's
allocator as it was.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import sys

#: glibc's mallopt parameters (malloc.h)
_M_TRIM_THRESHOLD, _M_TOP_PAD = -1, -2
#: free memory at the heap's top kept before any is returned, and the extra asked for whenever it grows, bytes
_TRIM_THRESHOLD_BYTES = 256 * 2**20
_TOP_PAD_BYTES = 64 * 2**20


def keep_freed_memory() -> bool:
    """Tell glibc's malloc to keep freed memory (:data:`_TRIM_THRESHOLD_BYTES`, :data:`_TOP_PAD_BYTES`);
    True when it did, False elsewhere (another C library or system: nothing changes)."""
    if not sys.platform.startswith("linux"):
        return False
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
        mallopt = libc.mallopt
    except (OSError, AttributeError):
        return False  # musl and others have no mallopt
    mallopt.argtypes, mallopt.restype = [ctypes.c_int, ctypes.c_int], ctypes.c_int
    return bool(mallopt(_M_TRIM_THRESHOLD, _TRIM_THRESHOLD_BYTES)) and bool(mallopt(_M_TOP_PAD, _TOP_PAD_BYTES))
