"""The red mask is labelled crop by crop: every component whole, in exactly one crop."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from softtwin.footage.markers import _MAX_PIECES, _pieces


def _components(mask: np.ndarray, ox: int = 0, oy: int = 0) -> set[frozenset]:
    n, labels = cv2.connectedComponents(mask, connectivity=8)
    out = set()
    for i in range(1, n):
        ys, xs = np.nonzero(labels == i)
        out.add(frozenset(zip((xs + ox).tolist(), (ys + oy).tolist())))
    return out


@pytest.mark.parametrize("seed", range(6))
def test_the_crops_hold_the_frames_components(seed):
    rng = np.random.default_rng(seed)
    mask = np.zeros((120, 160), np.uint8)
    for _ in range(int(rng.integers(3, 25))):
        x, y = (int(v) for v in rng.integers(0, (160, 120)))
        if rng.random() < 0.3:        # rings with a blob inside: nested components
            cv2.circle(mask, (x, y), int(rng.integers(6, 15)), 255, 2)
            cv2.circle(mask, (x, y), 2, 255, -1)
        else:
            cv2.ellipse(mask, (x, y), tuple(int(v) for v in rng.integers(1, 12, 2)), float(rng.uniform(0, 180)),
                        0, 360, 255, -1)
    whole = _components(mask)
    pieces = _pieces(mask)
    found = [c for crop, ox, oy in pieces for c in _components(np.ascontiguousarray(crop), ox, oy)]
    assert len(found) == len(whole) and set(found) == whole


def test_a_noisy_mask_is_labelled_whole():
    mask = (np.random.default_rng(0).random((60, 80)) < 0.2).astype(np.uint8) * 255
    assert len(cv2.findContours(mask, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)[0]) > _MAX_PIECES
    (crop, ox, oy), = _pieces(mask)
    assert crop.shape == mask.shape and (ox, oy) == (0, 0)
