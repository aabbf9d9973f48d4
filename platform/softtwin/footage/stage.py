"""The `footage` stage core: camera frames (JPEG CompressedImage) -> markers in pixels.

Ground truth from footage: the red markers of each frame, ordered along the
strip and tracked between frames (stable ids), published on
`footage/markers` with the frame's stamp. Pixels, not mm: converting needs a
camera calibration and the board plane (softtwin.camera.plane), which a
later comparison step applies.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

from softtwin.footage.markers import MarkerConfig, MarkerTracker, extract_markers


@dataclass
class FootageCounters:
    frames: int = 0
    out: int = 0
    undecodable: int = 0
    no_markers: int = 0
    extra: dict = field(default_factory=dict)


class FootageCore:
    def __init__(self, config: MarkerConfig | None = None, gate_px: float = 25.0) -> None:
        self.config = config or MarkerConfig()
        self.tracker = MarkerTracker(gate_px=gate_px)
        self.counters = FootageCounters()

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
        return {"header": message["header"], "source": "footage", "units": "px", "dims": 2,
                "ids": np.asarray(ids, dtype=np.uint32), "positions": detection.markers_px.astype(np.float64).ravel(),
                "confidence": np.zeros(0, dtype=np.float32)}
