"""How the process's allocator treats the arrays each frame allocates and frees.

glibc serves blocks above a threshold straight from mmap and hands the free memory at the top of
its heap back to the system once it passes a second threshold; both adapt only to the largest
single block it has seen. A mapping pipeline allocates some tens of MB of arrays per stereo pair
and frees them all at once, so the heap is trimmed after every pair and the next pair touches
fresh pages: about 2,800 page faults per office pair, 4-6 ms of a 20-25 ms match.
keep_freed_memory() fixes both thresholds, so that memory stays mapped for the next pair.
"""

from __future__ import annotations

import ctypes
import os
import sys

M_TRIM_THRESHOLD = -1  # mallopt parameters, <malloc.h>
M_MMAP_THRESHOLD = -3
MMAP_THRESHOLD_BYTES = 32 << 20  # glibc's largest on 64-bit; bigger blocks are rare, and mmapped
TRIM_THRESHOLD_BYTES = 512 << 20  # free memory kept at the top of each heap before any goes back

_state: bool | None = None


def _user_set_malloc() -> bool:
    """The user tuned glibc's malloc through the environment: theirs wins."""
    if "glibc.malloc." in os.environ.get("GLIBC_TUNABLES", ""):
        return True
    return any(k in os.environ for k in ("MALLOC_TRIM_THRESHOLD_", "MALLOC_MMAP_THRESHOLD_"))


def keep_freed_memory() -> bool:
    """Keep freed memory in the process for the next frame (glibc only; once per process).

    True when the thresholds are set; False on other C libraries (musl, macOS), when the user set
    glibc's malloc through the environment, or when STEREOGRID_KEEP_FREED_MEMORY=0. The cost is a
    resident size that stays at its peak instead of shrinking between frames."""
    global _state
    if _state is not None:
        return _state
    _state = False
    if not sys.platform.startswith("linux") or _user_set_malloc():
        return False
    if os.environ.get("STEREOGRID_KEEP_FREED_MEMORY", "1") == "0":
        return False
    try:
        libc = ctypes.CDLL(None)
        libc.gnu_get_libc_version  # noqa: B018 - present in glibc only
        mallopt = libc.mallopt
    except (OSError, AttributeError):
        return False
    mallopt.argtypes = (ctypes.c_int, ctypes.c_int)
    mallopt.restype = ctypes.c_int
    _state = (
        mallopt(M_MMAP_THRESHOLD, MMAP_THRESHOLD_BYTES) == 1
        and mallopt(M_TRIM_THRESHOLD, TRIM_THRESHOLD_BYTES) == 1
    )
    return _state
