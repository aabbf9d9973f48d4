"""The bare-library floor: a core's library calls recorded with their arguments and replayed alone."""

from __future__ import annotations

import types

import numpy as np

from softtwin_bench.libcalls import record_calls, recording, replay_ms


def test_calls_are_recorded_with_the_arguments_they_had_and_replayed():
    lib = types.SimpleNamespace(total=lambda a: float(a.sum()), SCALE=3)
    owner = types.ModuleType("core")
    owner.lib = lib

    def step(frame):
        buf = frame.copy()
        s = owner.lib.total(buf) * owner.lib.SCALE
        buf[:] = 0                     # changed after the call: the recording keeps the copy
        return s

    frames = [np.arange(4.0), np.ones(3)]
    per_frame = record_calls(step, frames, modules=[(owner, "lib")])
    assert owner.lib is lib            # restored
    assert [len(c) for c in per_frame] == [1, 1]
    fn, args, _ = per_frame[0][0]
    assert fn(*args) == 6.0
    assert replay_ms(per_frame, 0.001) > 0


def test_functions_imported_by_name_are_recorded_too():
    owner = types.ModuleType("core")
    owner.f = lambda x: x + 1
    calls = []
    with recording(calls, functions=[(owner, "f")]):
        assert owner.f(1) == 2
    assert owner.f(1) == 2 and len(calls) == 1
