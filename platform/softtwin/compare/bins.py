"""Errors by difficulty: free, load, contact, extreme bending, from the virtual actuator's `truth/state`.

One overall figure hides where a model fails; a frame is binned by the state the virtual actuator
was in at its truth instant (the nearest `truth/state` sample within the pairing gap): *contact*
(it touches the obstacle), *load* (an external force acts, no contact), *free* (neither) and,
overlapping those, *extreme* (total bend above ``EXTREME_BEND_FRACTION`` of the design's maximum).
Recordings of a real rig have no `truth/state` and get no bins.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from softtwin.compare.metrics import error_stats

EXTREME_BEND_FRACTION = 0.75
BINS = ("free", "load", "contact", "extreme")


@dataclass
class StateTrack:
    """`truth/state` over time: t_ns (N,), the channel names, values (N, C)."""

    t_ns: np.ndarray
    channels: list[str]
    values: np.ndarray

    def __len__(self) -> int:
        return len(self.t_ns)

    def column(self, name: str) -> np.ndarray:
        return self.values[:, self.channels.index(name)]


def difficulty_masks(state: StateTrack, t_ns: np.ndarray, max_gap_ns: int) -> dict[str, np.ndarray]:
    """Name -> boolean mask over `t_ns`; a frame with no state sample within `max_gap_ns` is in no bin."""
    t_ns = np.asarray(t_ns, dtype=np.int64)
    if not len(state) or not len(t_ns):
        return {}
    idx = np.clip(np.searchsorted(state.t_ns, t_ns), 0, len(state) - 1)
    prev = np.clip(idx - 1, 0, len(state) - 1)
    idx = np.where(np.abs(state.t_ns[prev] - t_ns) < np.abs(state.t_ns[idx] - t_ns), prev, idx)
    known = np.abs(state.t_ns[idx] - t_ns) <= max_gap_ns
    contact = known & (state.column("contact")[idx] > 0.5)
    load = known & ~contact & (state.column("load_n")[idx] > 0.0)
    return {"free": known & ~contact & ~load, "load": load, "contact": contact,
            "extreme": known & (state.column("bend_fraction")[idx] > EXTREME_BEND_FRACTION)}


def bin_scores(marker_error_mm: np.ndarray, masks: dict[str, np.ndarray]) -> dict[str, dict]:
    """Marker error statistics (over every marker of the frames; `n` counts marker errors) and the number of
    `frames`, per bin with at least one frame."""
    return {name: {**error_stats(marker_error_mm[mask]).as_dict(), "frames": int(mask.sum())}
            for name, mask in masks.items() if mask.any()}
