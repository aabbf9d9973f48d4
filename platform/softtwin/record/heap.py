"""Give the heap memory freed after a split back to the operating system.

Finalizing a split frees the file's chunk indexes and summary (megabytes), and the queue that grew
while the file was finalized drains again. glibc keeps such freed memory in its arenas, so without a
trim the recorder's RSS stepped up at each of the first splits of a soak and stayed there (+7 % in
30 min). `malloc_trim(0)` returns the free pages of every arena; elsewhere (musl, macOS) it is absent
and nothing is done.
"""

from __future__ import annotations

import ctypes
import ctypes.util
from functools import cache


@cache
def _malloc_trim():
    name = ctypes.util.find_library("c")
    if name is None:
        return None
    try:
        fn = ctypes.CDLL(name).malloc_trim
    except (OSError, AttributeError):
        return None
    fn.argtypes = [ctypes.c_size_t]
    fn.restype = ctypes.c_int
    return fn


def release_free_heap() -> bool:
    """True if the C library gave memory back; False if there was none to give or no malloc_trim."""
    fn = _malloc_trim()
    return bool(fn(0)) if fn is not None else False
