"""The bare-library floor of a frame stage: its OpenCV / scikit-image / scipy calls alone.

`record_calls` runs a core on each frame with the library functions it calls swapped for
recorders (the module attributes the core looks them up through), so every call is kept with
copies of its arguments; `replay_ms` then times those calls back to back on the same inputs,
nothing of ours around them (no checks, no numpy glue, no result objects). The ratio of the
stage's time to this is its overhead over the libraries doing the same work on the same frames.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterable
from contextlib import contextmanager
from types import ModuleType

import numpy as np

Call = tuple[Callable, tuple, dict]


def _frozen(value):
    """A copy of an argument as it was at the call (the core may reuse or change it afterwards)."""
    if isinstance(value, np.ndarray):
        return value.copy()
    if isinstance(value, (list, tuple)):
        return type(value)(_frozen(v) for v in value)
    return value


class _RecordingModule:
    """Stands in for a module (e.g. `cv2`): its functions record their calls, the rest passes through."""

    def __init__(self, module: ModuleType, calls: list[Call]) -> None:
        self._module = module
        self._calls = calls

    def __getattr__(self, name: str):
        attr = getattr(self._module, name)
        if isinstance(attr, type) or not callable(attr):
            return attr                  # constants, exception classes (cv2.error)
        return _recorder(attr, self._calls)


def _recorder(fn: Callable, calls: list[Call]) -> Callable:
    def call(*args, **kwargs):
        calls.append((fn, _frozen(args), _frozen(kwargs)))
        return fn(*args, **kwargs)
    return call


@contextmanager
def recording(calls: list[Call], modules: Iterable[tuple[ModuleType, str]] = (),
              functions: Iterable[tuple[ModuleType, str]] = ()):
    """Within the block, `owner.name` for each (owner, name) in `modules` (a module such as cv2) and
    `functions` (a library function imported by name) records its calls into `calls`."""
    saved = []
    try:
        for owner, name in modules:
            saved.append((owner, name, getattr(owner, name)))
            setattr(owner, name, _RecordingModule(getattr(owner, name), calls))
        for owner, name in functions:
            saved.append((owner, name, getattr(owner, name)))
            setattr(owner, name, _recorder(getattr(owner, name), calls))
        yield calls
    finally:
        for owner, name, value in reversed(saved):
            setattr(owner, name, value)


def record_calls(step: Callable, frames: list, modules=(), functions=()) -> list[list[Call]]:
    """The library calls `step(frame)` makes, one list per frame."""
    out = []
    for frame in frames:
        calls: list[Call] = []
        with recording(calls, modules, functions):
            step(frame)
        out.append(calls)
    return out


def replay_ms(per_frame: list[list[Call]], seconds: float) -> float:
    """CPU ms of the calling thread per frame for the recorded calls alone (at least `seconds` and
    two passes over the frames)."""
    for calls in per_frame:
        for fn, args, kwargs in calls:
            fn(*args, **kwargs)
    n = 0
    c0 = time.thread_time()
    while True:
        for fn, args, kwargs in per_frame[n % len(per_frame)]:
            fn(*args, **kwargs)
        n += 1
        el = time.thread_time() - c0
        if el >= seconds and n >= 2 * len(per_frame):
            return 1e3 * el / n
