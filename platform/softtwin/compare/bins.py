"""Errors by difficulty: free, load, contact, extreme bending, from the virtual actuator's `truth/state`.

One overall figure hides where a model fails; a frame is binned by the state the virtual actuator
was in at its truth instant (the nearest `truth/state` sample within the pairing gap): *contact*
(it touches the obstacle), *load* (an external force acts, no contact), *free* (neither) and,
overlapping those, *extreme* (total bend above ``EXTREME_BEND_FRACTION`` of the design's maximum) and
*other_unit* (a print other than the one the network was calibrated on: `truth/state`'s `unit` against the
model card's dataset, when both are known). Recordings of a real rig have no `truth/state` and get no bins.
"""

from __future__ import annotations

import json
from dataclasses import dataclass

import numpy as np

from softtwin.compare.metrics import error_stats

EXTREME_BEND_FRACTION = 0.75
BINS = ("free", "load", "contact", "extreme", "other_unit")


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


def difficulty_masks(state: StateTrack, t_ns: np.ndarray, max_gap_ns: int,
                     calibrated_unit: int | None = None) -> dict[str, np.ndarray]:
    """Name -> boolean mask over `t_ns`; a frame with no state sample within `max_gap_ns` is in no bin.
    `calibrated_unit`: the print the model was calibrated on (None: unknown, no `other_unit` bin)."""
    t_ns = np.asarray(t_ns, dtype=np.int64)
    if not len(state) or not len(t_ns):
        return {}
    idx = np.clip(np.searchsorted(state.t_ns, t_ns), 0, len(state) - 1)
    prev = np.clip(idx - 1, 0, len(state) - 1)
    idx = np.where(np.abs(state.t_ns[prev] - t_ns) < np.abs(state.t_ns[idx] - t_ns), prev, idx)
    known = np.abs(state.t_ns[idx] - t_ns) <= max_gap_ns
    contact = known & (state.column("contact")[idx] > 0.5)
    load = known & ~contact & (state.column("load_n")[idx] > 0.0)
    masks = {"free": known & ~contact & ~load, "load": load, "contact": contact,
             "extreme": known & (state.column("bend_fraction")[idx] > EXTREME_BEND_FRACTION)}
    if calibrated_unit is not None and "unit" in state.channels:
        masks["other_unit"] = known & (state.column("unit")[idx] != calibrated_unit)
    return masks


def calibrated_unit(attachments: dict[str, bytes]) -> int | None:
    """The print the recording's network was calibrated on: the unit seed in its model card's dataset (the
    virtual actuator's datasets, and datasets labelled from sessions of it, carry it); None if unknown."""
    for name, data in attachments.items():
        if not name.endswith(".card.json"):
            continue
        try:
            meta = json.loads(data).get("dataset", {}).get("meta", {})
            unit = meta.get("unit_seed")
        except (ValueError, AttributeError):
            return None          # a card that does not parse names no unit
        return int(unit) if isinstance(unit, (int, float)) and not isinstance(unit, bool) else None
    return None


def bin_scores(marker_error_mm: np.ndarray, masks: dict[str, np.ndarray]) -> dict[str, dict]:
    """Marker error statistics (over every marker of the frames; `n` counts marker errors) and the number of
    `frames`, per bin with at least one frame."""
    return {name: {**error_stats(marker_error_mm[mask]).as_dict(), "frames": int(mask.sum())}
            for name, mask in masks.items() if mask.any()}
