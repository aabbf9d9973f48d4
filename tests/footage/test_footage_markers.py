import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from softtwin.footage.markers import MarkerConfig, MarkerDetection, MarkerTracker, extract_markers, order_along_strip
from softtwin.profiles.profile import load_profile
from softtwin.sim.actuator import VirtualActuator
from softtwin.sim.camera import CameraRenderer

DATA = Path(__file__).resolve().parents[2].parent / "shared" / "data" / "softgripper-2018"
FOOTAGE = DATA / "footage"
needs_data = pytest.mark.skipif(not FOOTAGE.is_dir(), reason=f"real footage not available at {FOOTAGE}")


def _read(name: str) -> np.ndarray:
    img = cv2.imread(str(FOOTAGE / name))
    assert img is not None, name
    return img


def _check_chain(pts: np.ndarray) -> None:
    """Ordered along the strip: consecutive gaps alike (no jump across the strip), and each
    marker's nearest neighbours are its chain neighbours."""
    gaps = np.linalg.norm(np.diff(pts, axis=0), axis=1)
    assert gaps.max() < 2.0 * np.median(gaps), gaps
    assert gaps.min() > 0.4 * np.median(gaps), gaps
    d = np.linalg.norm(pts[:, None] - pts[None], axis=-1)
    np.fill_diagonal(d, np.inf)
    for k in range(len(pts)):
        nearest = int(np.argmin(d[k]))
        assert abs(nearest - k) == 1, (k, nearest)
    # the chain is the shortest of the orders: reversing any inner segment does not shorten it
    length = gaps.sum()
    for i in range(1, len(pts) - 1):
        for j in range(i + 1, len(pts)):
            alt = np.concatenate([pts[:i], pts[i:j + 1][::-1], pts[j + 1:]])
            assert np.linalg.norm(np.diff(alt, axis=0), axis=1).sum() >= length - 1e-9


@needs_data
def test_marker_demo_png_all_eight_in_order_within_3px():
    truth = np.asarray(json.loads((FOOTAGE / "marker_demo.markers.json").read_text())["markers_px"])
    det = extract_markers(_read("marker_demo.png"))
    assert len(det) == 8
    err = np.linalg.norm(det.markers_px - truth, axis=1)
    assert err.mean() < 3.0, err
    assert err.max() < 6.0, err
    # left to right, like the reference file
    assert np.all(np.diff(det.markers_px[:, 0]) > 0)
    _check_chain(det.markers_px)


@needs_data
@pytest.mark.parametrize("name", ["marker_demo_3.jpg", "marker_demo_4.jpg", "marker_demo_5.jpg"])
def test_real_jpegs_exactly_eight_in_order(name):
    det = extract_markers(_read(name))
    assert len(det) == 8, det.markers_px
    _check_chain(det.markers_px)
    # leftmost end first
    assert det.markers_px[0, 0] <= det.markers_px[-1, 0]
    # markers are about one size (no finger, date-stamp digit or shadow among them)
    assert det.areas_px.max() < 2.0 * det.areas_px.min()


@needs_data
def test_distractors_refused_in_frame_3():
    """Frame 3: fingers hold the strip and the date stamp is at the lower right; every marker
    is on the strip's chain and none sits in the date-stamp corner."""
    img = _read("marker_demo_3.jpg")
    det = extract_markers(img)
    h, w = img.shape[:2]
    assert not np.any((det.markers_px[:, 0] > 0.75 * w) & (det.markers_px[:, 1] > 0.8 * h))
    assert det.rejected > 0


@pytest.fixture(scope="module")
def virtual_frames():
    actuator = VirtualActuator(load_profile("bellows-finger"), seed=3)
    cam = CameraRenderer(seed=1)
    frames = []
    for k in range(400):
        s = actuator.step_auto(0.01)
        if k % 40 == 0:
            frames.append((cam.render_sample(s), cam.project(s.markers_mm[:1])[0]))
    return frames


def test_virtual_camera_subpixel(virtual_frames):
    errs = []
    for frame, base_px in virtual_frames:
        det = extract_markers(frame.image, MarkerConfig(start_hint_px=tuple(base_px)))
        assert len(det) == len(frame.markers_px) == 6
        # with the base as start hint the order is the actuator's (marker 0 at the base)
        e = np.linalg.norm(det.markers_px - frame.markers_px, axis=1)
        errs.append(e.mean())
        assert e.max() < 1.0
    assert np.mean(errs) < 0.5, errs


def test_tracker_keeps_ids(virtual_frames):
    tracker = MarkerTracker(gate_px=30.0)
    first = tracker.update(extract_markers(virtual_frames[0][0].image))
    assert list(first.ids) == list(range(len(first)))
    frame = virtual_frames[0][0]
    # same frame, detections shuffled: ids follow positions, not list order
    det = extract_markers(frame.image)
    perm = np.random.default_rng(0).permutation(len(det))
    shuffled = MarkerDetection(det.markers_px[perm] + 1.5, det.areas_px[perm])
    again = tracker.update(shuffled)
    assert list(again.ids) == list(first.ids[perm])
    # a marker far away gets a new id; a missing one keeps its track for a while
    moved = MarkerDetection(np.vstack([det.markers_px[:-1], [[5.0, 5.0]]]), np.ones(len(det)))
    third = tracker.update(moved)
    assert third.ids[-1] == len(det)
    assert list(third.ids[:-1]) == list(range(len(det) - 1))


def test_order_along_strip_from_shuffled_curve():
    t = np.linspace(0, np.pi, 9)
    pts = np.stack([100 + 80 * np.cos(t)[::-1], 200 + 60 * np.sin(2 * t)], axis=1)
    perm = np.random.default_rng(1).permutation(len(pts))
    order = order_along_strip(pts[perm])
    assert np.allclose(pts[perm][order], pts)
    order = order_along_strip(pts[perm], start_hint_px=pts[-1] + 3)
    assert np.allclose(pts[perm][order], pts[::-1])


@pytest.mark.parametrize("image", [
    np.zeros((480, 640, 3), np.uint8),
    np.random.default_rng(0).integers(0, 256, (480, 640, 3), dtype=np.uint8),
    np.zeros((1, 1, 3), np.uint8),
    np.zeros((0, 0, 3), np.uint8),
    np.full((4, 4, 3), (0, 0, 255), np.uint8),
    np.full((480, 640, 3), (0, 0, 255), np.uint8),
], ids=["black", "noise", "1x1", "empty", "tiny-red", "all-red"])
def test_garbage_gives_no_markers(image):
    det = extract_markers(image)
    assert len(det) == 0
    assert det.markers_px.shape == (len(det), 2)


def test_non_colour_input_is_a_clear_error():
    with pytest.raises(ValueError, match="colour image"):
        extract_markers(np.zeros((10, 10), np.uint8))


def test_float_image_accepted(virtual_frames):
    frame = virtual_frames[0][0]
    det = extract_markers(frame.image.astype(np.float32) / 255.0)
    assert len(det) == 6


def test_virtual_frame_with_distractors(virtual_frames):
    """Orange print (a date stamp, round digits), a skin-coloured finger touching the tip
    marker and a shadow over the base half: the six markers still found, in order, accurate."""
    frame, base_px = virtual_frames[3]
    img = frame.image.copy()
    gt = frame.markers_px
    cv2.putText(img, "27/02/2018", (420, 450), cv2.FONT_HERSHEY_SIMPLEX, 1.0, (30, 140, 240), 2, cv2.LINE_AA)
    cv2.putText(img, "0 8 0", (40, 60), cv2.FONT_HERSHEY_SIMPLEX, 1.2, (30, 140, 240), 3, cv2.LINE_AA)
    tip = gt[-1]
    direction = (gt[-1] - gt[-2]) / np.linalg.norm(gt[-1] - gt[-2])
    c = tip + 52 * direction
    cv2.ellipse(img, (int(c[0]), int(c[1])), (45, 22), float(np.degrees(np.arctan2(direction[1], direction[0]))),
                0, 360, (120, 150, 205), -1, cv2.LINE_AA)
    shade = img.copy()
    cv2.rectangle(shade, (0, 0), (int(gt[2][0]), img.shape[0]), (0, 0, 0), -1)
    img = cv2.addWeighted(img, 0.6, shade, 0.4, 0)
    det = extract_markers(img, MarkerConfig(start_hint_px=tuple(base_px)))
    assert len(det) == 6, det.markers_px
    e = np.linalg.norm(det.markers_px - gt, axis=1)
    assert e.mean() < 0.5 and e.max() < 1.5, e
