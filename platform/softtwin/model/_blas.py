"""Best-effort limit on the OpenBLAS thread count of numpy's and scipy's bundled libraries.

Training factorises a ~300 x 300 matrix a few times per epoch. Multi-threaded OpenBLAS is 5-7x
slower there than one thread when the other core is busy (measured: Cholesky 7.5 ms vs 1 ms per
call, a 325-epoch training 11.5 s vs 3.0 s), so `trainbr` runs with one BLAS thread. This does what
threadpoolctl does for OpenBLAS (which is not a dependency): find the loaded libraries in
/proc/self/maps and call their `*_set_num_threads`. On other platforms or BLAS builds it is a no-op.
"""

from __future__ import annotations

import ctypes
import threading
from contextlib import contextmanager

import numpy  # noqa: F401  (load both BLAS libraries before looking)

_SETTERS = ("scipy_openblas_set_num_threads64_", "scipy_openblas_set_num_threads",
            "openblas_set_num_threads64_", "openblas_set_num_threads")
_GETTERS = ("scipy_openblas_get_num_threads64_", "scipy_openblas_get_num_threads",
            "openblas_get_num_threads64_", "openblas_get_num_threads")
_lock = threading.Lock()
_cache: list[tuple] | None = None


def _libraries() -> list[tuple]:
    global _cache
    if _cache is not None:
        return _cache
    # lazy: pulls in scipy
    import scipy.linalg  # noqa: F401
    found = []
    try:
        with open("/proc/self/maps") as f:
            paths = sorted({line.split()[-1] for line in f if "openblas" in line.lower() and "/" in line})
    except OSError:
        paths = []
    for path in paths:
        try:
            lib = ctypes.CDLL(path)
        except OSError:
            continue
        setter = next((getattr(lib, s) for s in _SETTERS if hasattr(lib, s)), None)
        getter = next((getattr(lib, g) for g in _GETTERS if hasattr(lib, g)), None)
        if setter is not None and getter is not None:
            getter.restype = ctypes.c_int
            found.append((setter, getter))
    _cache = found
    return found


@contextmanager
def limit_blas_threads(n: int = 1):
    """Within the block, numpy's and scipy's OpenBLAS use at most `n` threads (restored after)."""
    with _lock:
        libs = _libraries()
        previous = []
        for setter, getter in libs:
            try:
                previous.append((setter, int(getter())))
                setter(ctypes.c_int(n))
            except Exception:  # pragma: no cover - a BLAS without the entry points
                pass
    try:
        yield
    finally:
        with _lock:
            for setter, old in previous:
                try:
                    setter(ctypes.c_int(old))
                except Exception:  # pragma: no cover
                    pass
