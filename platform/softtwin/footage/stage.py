"""The `footage` stage core: camera frames (JPEG CompressedImage) -> markers in pixels, and in mm.

Ground truth from footage: the red markers of each frame, ordered along the strip and tracked
between frames (stable ids), published on `footage/markers` in pixels with the frame's stamp.
When the camera model is known (`softtwin.camera.model.CameraModel`) the same markers are also
published on `footage/markers_mm`: cut with the bending plane (base frame, z = 0, dims 3) and
given the profile's marker ids, base to tip, so they compare one to one with `markers` and
`truth/markers`.

Ids in mm: a frame with exactly the profile's marker count is ordered along the strip from the
end nearest the base marker's rest position and numbered 0..n-1; a frame with missing or extra
blobs is matched to the last ids' positions (gated optimal assignment), and what does not match
is left out. Before the first complete frame nothing is published in mm.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import cv2
import numpy as np

from softtwin.errors import ConfigError
from softtwin.footage.markers import MarkerConfig, MarkerTracker, extract_markers, order_along_strip

OUTPUTS = ("footage/markers", "footage/markers_mm")


@dataclass
class FootageCounters:
    frames: int = 0
    out: int = 0
    undecodable: int = 0
    no_markers: int = 0
    out_mm: int = 0
    incomplete_mm: int = 0
    """Frames with markers but not published in mm (no complete frame yet, or nothing matched)."""
    size_mismatch: int = 0
    """Frames whose size differs from the camera model's calibration: not converted to mm."""
    extra: dict = field(default_factory=dict)


@dataclass(frozen=True)
class MmConfig:
    """How markers in mm get the profile's ids."""

    marker_count: int
    base_hint_mm: tuple[float, float] = (0.0, 0.0)
    """A point nearer the base marker than the tip marker (the base marker's rest position)."""
    gate_mm: float = 8.0
    """Largest move of a marker between frames for an incomplete frame to keep its id."""

    def __post_init__(self) -> None:
        if self.marker_count < 1:
            raise ConfigError("marker_count must be at least 1")
        if not self.gate_mm > 0:
            raise ConfigError("gate_mm must be positive")

    @classmethod
    def from_profile(cls, profile) -> "MmConfig":
        return cls(marker_count=profile.markers.count, base_hint_mm=(float(profile.markers.rest_s_mm[0]), 0.0))


class FootageCore:
    outputs = OUTPUTS

    def __init__(self, config: MarkerConfig | None = None, gate_px: float = 25.0, camera_model=None,
                 mm: MmConfig | None = None) -> None:
        if camera_model is not None and mm is None:
            raise ValueError("markers in mm need an MmConfig (the profile's marker count)")
        self.camera_model = camera_model
        self.mm = mm
        config = config or MarkerConfig()
        if camera_model is not None and config.start_hint_px is None:
            # order in pixels base to tip too: start at the end nearest the projected base marker
            hint = camera_model.base_mm_to_pixels(np.array([[*mm.base_hint_mm, 0.0]]))[0]
            if np.all(np.isfinite(hint)):
                config = replace(config, start_hint_px=(float(hint[0]), float(hint[1])))
        self.config = config
        self.tracker = MarkerTracker(gate_px=gate_px)
        self.counters = FootageCounters()
        self._last_mm: np.ndarray | None = None   # (marker_count, 2), NaN where unknown

    def step(self, message: dict) -> dict | None:
        c = self.counters
        c.frames += 1
        data = np.frombuffer(bytes(message.get("data", b"")), dtype=np.uint8)
        image = cv2.imdecode(data, cv2.IMREAD_COLOR) if data.size else None
        if image is None:
            c.undecodable += 1
            return None
        detection = self.tracker.update(extract_markers(image, self.config))
        if len(detection) == 0:
            c.no_markers += 1
            return None
        c.out += 1
        ids = detection.ids if detection.ids is not None else np.arange(len(detection))
        out = {"footage/markers": {
            "header": message["header"], "source": "footage", "units": "px", "dims": 2,
            "ids": np.asarray(ids, dtype=np.uint32), "positions": detection.markers_px.astype(np.float64).ravel(),
            "confidence": np.zeros(0, dtype=np.float32)}}
        if self.camera_model is not None:
            mm = self._markers_mm(image.shape[:2], detection.markers_px, message["header"])
            if mm is not None:
                out["footage/markers_mm"] = mm
        return out

    def _markers_mm(self, shape_hw, markers_px: np.ndarray, hdr: dict) -> dict | None:
        c = self.counters
        if tuple(self.camera_model.calibration.image_size) != (shape_hw[1], shape_hw[0]):
            c.size_mismatch += 1
            return None
        pts = self.camera_model.pixels_to_base_mm(markers_px)[:, :2]
        pts = pts[np.all(np.isfinite(pts), axis=1)]
        ids, pts = self._assign(pts)
        if len(ids) == 0:
            c.incomplete_mm += 1
            return None
        c.out_mm += 1
        positions = np.column_stack([pts, np.zeros(len(pts))])
        stamp = hdr.get("stamp", {"sec": 0, "nanosec": 0})
        return {"header": {"stamp": dict(stamp), "frame_id": "base"}, "source": "footage", "units": "mm", "dims": 3,
                "ids": ids.astype(np.uint32), "positions": positions.ravel(),
                "confidence": np.zeros(0, dtype=np.float32)}

    def _assign(self, pts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(ids, positions) with the profile's ids, in id order."""
        n = self.mm.marker_count
        if len(pts) == n:
            order = order_along_strip(pts, start_hint_px=self.mm.base_hint_mm)
            pts = pts[order]
            self._last_mm = pts.copy()
            return np.arange(n), pts
        if self._last_mm is None or len(pts) == 0:
            return np.zeros(0, dtype=np.int64), np.zeros((0, 2))
        # lazy: pulls in scipy
        from scipy.optimize import linear_sum_assignment

        known = np.flatnonzero(np.all(np.isfinite(self._last_mm), axis=1))
        cost = np.linalg.norm(pts[:, None] - self._last_mm[known][None], axis=-1)
        rows, cols = linear_sum_assignment(np.where(cost <= self.mm.gate_mm, cost, 1e9))
        keep = cost[rows, cols] <= self.mm.gate_mm
        rows, ids = rows[keep], known[cols[keep]]
        order = np.argsort(ids)
        ids, got = ids[order], pts[rows[order]]
        self._last_mm[ids] = got
        return ids, got
