"""Thinning on the mask's own box gives the skeleton of the whole frame, in row order."""

from __future__ import annotations

import cv2
import numpy as np
from skimage.morphology import skeletonize

from softtwin.curvature.extract import _thin


def test_the_box_skeleton_is_the_frame_skeleton():
    mask = np.zeros((300, 400), np.uint8)
    cv2.ellipse(mask, (180, 260), (150, 150), 0, 200, 320, 255, 24)
    cv2.circle(mask, (330, 60), 9, 255, -1)
    v, u = np.nonzero(skeletonize(mask > 0, method="zhang"))
    assert len(u) > 100
    assert np.array_equal(_thin(mask), np.column_stack([u, v]).astype(np.float64))


def test_an_empty_mask_has_no_skeleton():
    assert _thin(np.zeros((20, 30), np.uint8)).shape == (0, 2)
