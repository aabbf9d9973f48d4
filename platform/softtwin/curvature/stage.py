"""The camera radius stage core: `sensor_msgs/CompressedImage` -> `softtwin_msgs/Curvature`.

Every frame gives one Curvature message on `camera/radius` with the frame's stamp: the fitted
radius when the status is OK, and otherwise the status alone (NO_FIT, STRAIGHT, DEGENERATE) with
radius_mm 0, so a consumer never mistakes a failed frame for a number. An undecodable payload is
DEGENERATE too (counted as `undecodable`). Pure: no Zenoh, no clock.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from softtwin.camera.model import CameraModel
from softtwin.curvature.extract import ExtractConfig, RadiusExtractor, RadiusResult, decode_jpeg
from softtwin.curvature.fit import DEGENERATE, NO_FIT, OK, STRAIGHT
from softtwin.curvature.render import HD_CAMERA

OUTPUTS = ("camera/radius",)
SOURCE = "camera"


@dataclass
class RadiusCounters:
    frames: int = 0
    ok: int = 0
    straight: int = 0
    no_fit: int = 0
    degenerate: int = 0
    undecodable: int = 0
    size_mismatch: int = 0
    """Frames of another size than the camera model's calibration (DEGENERATE: calibrate at the
    resolution you stream)."""
    last_reason: str = ""


def curvature_message(header: dict, result: RadiusResult, source: str = SOURCE) -> dict:
    """The Curvature message dict of a result (radius and centre only when OK)."""
    ok = result.status == OK
    return {"header": header, "source": source, "status": int(result.status),
            "radius_mm": float(result.radius_mm) if ok else 0.0,
            "curvature_per_mm": float(result.curvature_per_mm) if ok else 0.0,
            "residual_mm": float(result.residual_mm),
            "point_count": int(result.point_count),
            "centre_px": np.asarray(result.centre_px if ok and result.centre_px is not None else (), dtype=np.float64)}


class CurvatureCore:
    """Camera frames -> radius of curvature, for one calibrated camera.

    `camera_model` defaults to the flex finger's virtual camera (`FlexCamera().camera_model`)."""

    outputs = OUTPUTS

    def __init__(self, config: ExtractConfig | None = None, camera_model: CameraModel | None = None) -> None:
        if camera_model is None:
            camera_model = CameraModel.for_sim(HD_CAMERA)
        self.extractor = RadiusExtractor(camera_model, config)
        self.counters = RadiusCounters()

    @property
    def camera_model(self) -> CameraModel:
        return self.extractor.camera_model

    def step(self, message: dict) -> dict | None:
        c = self.counters
        c.frames += 1
        hdr = message.get("header") or {"stamp": {"sec": 0, "nanosec": 0}, "frame_id": ""}
        fmt = str(message.get("format", "jpeg")).lower()
        image = (decode_jpeg(message.get("data", b""), grey=True)
                 if ("jpeg" in fmt or "jpg" in fmt or "png" in fmt or not fmt) else None)
        if image is None:
            c.undecodable += 1
            result = RadiusResult(DEGENERATE, reason=f"undecodable frame (format {fmt!r})")
        else:
            if (image.shape[1], image.shape[0]) != self.extractor.image_size:
                c.size_mismatch += 1
            result = self.extractor.extract(image)
        name = {OK: "ok", STRAIGHT: "straight", NO_FIT: "no_fit", DEGENERATE: "degenerate"}[result.status]
        setattr(c, name, getattr(c, name) + 1)
        if result.reason:
            c.last_reason = result.reason
        return curvature_message({"stamp": dict(hdr.get("stamp", {"sec": 0, "nanosec": 0})),
                                  "frame_id": str(hdr.get("frame_id", ""))}, result)
