"""Radius of curvature of the flex finger in one camera frame.

The steps of the original (C++) implementation, in this order per frame:

1. grey (BGR -> grey). Done first: grey conversion is per-pixel linear, so it commutes with the
   blur and with undistortion's interpolation, and every later step touches 1 channel, not 3.
2. undistort. `undistort="points"` (default): the skeleton points are undistorted exactly
   through the camera model when they are mapped to mm (lens distortion varies little across
   the finger's width, so the skeleton of the raw silhouette is the distorted skeleton); no
   full-frame remap. `undistort="image"`: the frame is remapped first (precomputed maps), as the
   original did, and points are mapped through the distortion-free model.
3. blur 7x7 (box).
4. binary threshold: Otsu's (`threshold=None`, from the histogram of every 4th pixel) or a fixed
   grey level; the finger is dark on a light background (`finger="light"` for the opposite).
   A frame whose two Otsu classes differ by less than `min_contrast` grey levels has no
   actuator in it (blank, uniform noise): DEGENERATE.
5. the largest outer contour, filled (holes closed, specks and other objects dropped); too
   small (no actuator) or too large a share of the frame (lighting, a cover): DEGENERATE.
6. erosion with a large kernel (the original: 31x31, which raised its rate from 4 to 18
   frames/s because thinning then has fewer layers to peel). `erode_px=None` (default) sizes the
   kernel to the finger: a disc that removes `erode_fraction` of the finger's half-width,
   applied in O(pixels) by thresholding the distance transform (a disc kernel of that size by
   `cv2.erode` would cost O(k^2) per pixel); an int gives the original's square k x k kernel.
7. Zhang-Suen thinning: scikit-image's `skeletonize(method="zhang")`, on the eroded band's own
   bounding box (every pass scans its whole input; the result is the whole frame's). Thinning at
   half resolution was tried and refused: 3 % radius error at 250 mm instead of 1 %.
8. skeleton pixels -> mm on the bending plane with the camera model (`CameraModel.pixels_to_base_mm`).
9. Levenberg-Marquardt circle fit (`softtwin.curvature.fit`).

The reported radius is the strain-limiting layer's (the profile's neutral axis, on the bending
side of the finger): the skeleton runs along the silhouette's mid-line, `layer_offset_mm` (half the
finger's thickness in the bending plane) further from the centre of curvature.

Too few skeleton points, or a skeleton much shorter than the finger is wide (a blob): DEGENERATE.
The sign of the curvature follows the finger's convention: positive when the centre lies to the
left of the base-to-tip direction (the base is the skeleton end nearest the base-frame origin).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field, replace

import cv2
import numpy as np
from skimage.morphology import skeletonize

from softtwin.camera.calibration import CameraCalibration
from softtwin.camera.model import CameraModel
from softtwin.curvature.fit import DEGENERATE, NO_FIT, OK, STATUS_NAMES, CircleFit, FitConfig, fit_circle
from softtwin.errors import ConfigError

STEPS = ("decode", "grey", "undistort", "blur", "threshold", "contour", "erode", "thin", "to_mm", "fit")
"""Names of the timed steps (`extract_radius(..., timings=...)`), for the benchmark's breakdown."""


@dataclass(frozen=True)
class ExtractConfig:
    undistort: str = "points"
    """"points" (exact, on the skeleton points) or "image" (remap the frame first, as the original)."""
    blur_px: int = 7
    threshold: int | None = None
    """Grey level below which a pixel is finger (above, for a light finger); None = Otsu's per frame."""
    finger: str = "dark"
    """"dark" (a dark finger on a light background, the virtual camera's) or "light"."""
    min_contrast: float = 40.0
    """Least difference (grey levels) between the mean finger and background grey."""
    erode_px: int | None = None
    """Square erosion kernel (the original's 31); None = a disc sized to the finger."""
    erode_fraction: float = 0.75
    """With erode_px None: share of the finger's half-width the erosion removes."""
    roi_px: tuple[int, int, int, int] | None = None
    """(x, y, width, height): only this part of the frame is searched (leave out a dark clamp, cables,
    clutter); pixels of the (undistorted, with undistort="image") frame. None = the whole frame."""
    min_area_fraction: float = 0.002
    max_area_fraction: float = 0.5
    layer_offset_mm: float = 8.0
    """Mid-line to strain-limiting layer, toward the bend (flex-finger: height 16 mm / 2); 0 reports
    the radius of the silhouette's mid-line."""
    min_elongation: float = 2.0
    """Skeleton extent over finger width below which the silhouette is a blob, not an arc."""
    fit: FitConfig = field(default_factory=FitConfig)

    def __post_init__(self) -> None:
        if self.undistort not in ("points", "image"):
            raise ConfigError('undistort must be "points" or "image"')
        if self.finger not in ("dark", "light"):
            raise ConfigError('finger must be "dark" or "light"')
        if self.blur_px < 1 or self.blur_px % 2 == 0:
            raise ConfigError("blur_px must be a positive odd number")
        if self.threshold is not None and not 0 <= int(self.threshold) <= 255:
            raise ConfigError("threshold must be 0..255 or None (Otsu)")
        if self.erode_px is not None and not 1 <= int(self.erode_px) <= 255:
            raise ConfigError("erode_px must be 1..255 or None (sized to the finger)")
        if not 0.0 <= self.erode_fraction < 1.0:
            raise ConfigError("erode_fraction must be in [0, 1)")
        if self.roi_px is not None:
            roi = tuple(self.roi_px)
            if len(roi) != 4 or not all(isinstance(v, int) for v in roi) or roi[0] < 0 or roi[1] < 0 \
                    or roi[2] < 8 or roi[3] < 8:
                raise ConfigError("roi_px must be (x >= 0, y >= 0, width >= 8, height >= 8) in whole pixels")
        if not 0.0 < self.min_area_fraction < self.max_area_fraction <= 1.0:
            raise ConfigError("need 0 < min_area_fraction < max_area_fraction <= 1")
        if not (math.isfinite(self.layer_offset_mm) and self.layer_offset_mm >= 0):
            raise ConfigError("layer_offset_mm must be >= 0")
        if not (self.min_contrast >= 0 and self.min_elongation > 0):
            raise ConfigError("min_contrast must be >= 0 and min_elongation > 0")
        if not isinstance(self.fit, FitConfig):
            raise TypeError("fit must be a FitConfig")

    @classmethod
    def for_profile(cls, profile, **kw) -> "ExtractConfig":
        """The layer offset of a single-chamber profile (half its `height_mm`)."""
        return cls(layer_offset_mm=0.5 * float(profile.actuator.height_mm), **kw)

    @classmethod
    def scaled_original(cls, width_px: int, **kw) -> "ExtractConfig":
        """The original's fixed 31x31 erosion, scaled from 1280 px wide frames to `width_px`."""
        k = max(1, int(round(31 * width_px / 1280)))
        return cls(erode_px=k | 1, **kw)


@dataclass(frozen=True)
class RadiusResult:
    status: int
    radius_mm: float = 0.0
    curvature_per_mm: float = 0.0
    residual_mm: float = 0.0
    point_count: int = 0
    centre_px: tuple[float, float] | None = None
    centre_mm: tuple[float, float] | None = None
    reason: str = ""
    skeleton_px: np.ndarray | None = field(default=None, repr=False)
    """(N, 2) skeleton pixels (u, v), when there is a skeleton (for overlays): of the raw frame, or of
    the undistorted frame with `undistort="image"`."""

    @property
    def status_name(self) -> str:
        return STATUS_NAMES[self.status]


class _Timer:
    """Per-step CPU time of the calling thread (not wall time: other processes on the core do not count)."""

    def __init__(self, timings: dict | None) -> None:
        self.timings = timings
        self.t = time.thread_time()

    def lap(self, name: str) -> None:
        if self.timings is not None:
            now = time.thread_time()
            self.timings[name] = self.timings.get(name, 0.0) + (now - self.t)
            self.t = now


class RadiusExtractor:
    """Frame -> `RadiusResult` for one camera model (maps precomputed once)."""

    def __init__(self, camera_model: CameraModel, config: ExtractConfig | None = None) -> None:
        if not isinstance(camera_model, CameraModel):
            raise TypeError("camera_model must be a softtwin.camera.model.CameraModel")
        self.config = cfg = config or ExtractConfig()
        self.camera_model = camera_model
        self.image_size = tuple(camera_model.calibration.image_size)
        self._maps = None
        self._point_model = camera_model
        if cfg.undistort == "image":
            cal = camera_model.calibration
            k = cal.camera_matrix
            self._maps = cv2.initUndistortRectifyMap(k, cal.dist_coeffs, None, k, self.image_size, cv2.CV_16SC2)
            ideal = replace(cal, dist_coeffs=np.zeros(5)) if isinstance(cal, CameraCalibration) else cal
            self._point_model = CameraModel(ideal, camera_model.rvec, camera_model.tvec_mm, origin=camera_model.origin)
        origin_px = camera_model.base_mm_to_pixels(np.zeros((1, 3)))[0]
        self._mm_per_px = self._scale_mm_per_px(origin_px)

    def _scale_mm_per_px(self, origin_px: np.ndarray) -> float:
        """Millimetres per pixel on the bending plane near the base (for width checks only)."""
        a = self.camera_model.pixels_to_base_mm(np.array([origin_px, origin_px + [10.0, 0.0]]))
        d = float(np.linalg.norm(a[1] - a[0])) / 10.0
        return d if math.isfinite(d) and d > 0 else 1.0

    def extract(self, image: np.ndarray | None, timings: dict | None = None) -> RadiusResult:
        cfg = self.config
        if image is None or not isinstance(image, np.ndarray) or image.ndim not in (2, 3) or image.size == 0:
            return RadiusResult(DEGENERATE, reason="no image")
        h, w = image.shape[:2]
        if (w, h) != self.image_size:
            return RadiusResult(DEGENERATE, reason=f"frame is {w}x{h}, the camera model is "
                                                   f"{self.image_size[0]}x{self.image_size[1]}")
        clock = _Timer(timings)
        grey = cv2.cvtColor(image, cv2.COLOR_BGR2GRAY) if image.ndim == 3 else image
        if grey.dtype != np.uint8:
            return RadiusResult(DEGENERATE, reason=f"unsupported pixel type {grey.dtype}")
        clock.lap("grey")
        if self._maps is not None:
            grey = cv2.remap(grey, self._maps[0], self._maps[1], cv2.INTER_LINEAR)
        x0 = y0 = 0
        if cfg.roi_px is not None:
            x0, y0, rw, rh = cfg.roi_px
            if x0 + rw > w or y0 + rh > h:
                return RadiusResult(DEGENERATE, reason=f"roi_px {cfg.roi_px} is outside the {w}x{h} frame")
            grey = grey[y0:y0 + rh, x0:x0 + rw]
            h, w = rh, rw
        clock.lap("undistort")
        grey = cv2.blur(grey, (cfg.blur_px, cfg.blur_px))
        clock.lap("blur")
        mask, reason = self._threshold(grey)
        clock.lap("threshold")
        if mask is None:
            return RadiusResult(DEGENERATE, reason=reason)
        filled, box, reason = self._largest(mask, h * w)
        clock.lap("contour")
        if filled is None:
            return RadiusResult(DEGENERATE, reason=reason)
        eroded, half_width_px = self._erode(filled)
        clock.lap("erode")
        skel_px = _thin(eroded)
        clock.lap("thin")
        if len(skel_px) < cfg.fit.min_points:
            return RadiusResult(DEGENERATE, point_count=len(skel_px),
                                reason=f"{len(skel_px)} skeleton points: no arc")
        px = skel_px + (box[0] + x0, box[1] + y0)
        pts = self._point_model.pixels_to_base_mm(px)[:, :2]
        good = np.all(np.isfinite(pts), axis=1)
        pts, px = pts[good], px[good]
        clock.lap("to_mm")
        if len(pts) < cfg.fit.min_points:
            return RadiusResult(DEGENERATE, point_count=len(pts), reason="skeleton off the bending plane")
        extent = float(np.ptp(pts, axis=0).max())
        width_mm = 2.0 * half_width_px * self._mm_per_px
        if extent < cfg.min_elongation * width_mm:
            return RadiusResult(DEGENERATE, point_count=len(pts), skeleton_px=px,
                                reason=f"blob: skeleton {extent:.1f} mm long, silhouette {width_mm:.1f} mm wide")
        fit = fit_circle(pts, cfg.fit)
        clock.lap("fit")
        return self._result(fit, pts, px)

    def _threshold(self, grey: np.ndarray) -> tuple[np.ndarray | None, str]:
        cfg = self.config
        # every 4th pixel (2 x 2): Otsu's level lies in the wide valley between finger and background,
        # the same level on every rendered frame tried, at a quarter of a frame-wide histogram's cost
        hist = cv2.calcHist([grey[::2, ::2]], [0], None, [256], [0, 256]).ravel().astype(np.float64)
        t = otsu_level(hist) if cfg.threshold is None else int(cfg.threshold)
        dark, light = hist[:t + 1], hist[t + 1:]
        if dark.sum() == 0 or light.sum() == 0:
            return None, "uniform frame: nothing below or above the threshold"
        contrast = _LEVELS[t + 1:] @ light / light.sum() - _LEVELS[:t + 1] @ dark / dark.sum()
        if contrast < cfg.min_contrast:
            return None, f"no actuator: contrast {contrast:.0f} grey levels (< {cfg.min_contrast:.0f})"
        _, mask = cv2.threshold(grey, t, 255, cv2.THRESH_BINARY_INV if cfg.finger == "dark" else cv2.THRESH_BINARY)
        return mask, ""

    def _largest(self, mask: np.ndarray, area_px: int):
        cfg = self.config
        contours, _ = cv2.findContours(mask, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
        if not contours:
            return None, None, "no actuator: nothing below the threshold"
        areas = [cv2.contourArea(c) for c in contours]
        i = int(np.argmax(areas))
        share = areas[i] / area_px
        if share < cfg.min_area_fraction:
            return None, None, f"no actuator: largest dark region {100 * share:.2f} % of the frame"
        if share > cfg.max_area_fraction:
            return None, None, f"dark region covers {100 * share:.0f} % of the frame"
        x, y, bw, bh = cv2.boundingRect(contours[i])
        pad = 2
        box = (max(x - pad, 0), max(y - pad, 0))
        x1, y1 = min(x + bw + pad, mask.shape[1]), min(y + bh + pad, mask.shape[0])
        filled = np.zeros((y1 - box[1], x1 - box[0]), np.uint8)
        cv2.drawContours(filled, contours, i, 255, thickness=cv2.FILLED, offset=(-box[0], -box[1]))
        return filled, box, ""

    def _erode(self, filled: np.ndarray) -> tuple[np.ndarray, float]:
        """(eroded mask, 0 or 255, the silhouette's half-width in px)."""
        cfg = self.config
        dist = cv2.distanceTransform(filled, cv2.DIST_L2, cv2.DIST_MASK_5)
        half = float(dist.max())
        if cfg.erode_px is not None:
            k = int(cfg.erode_px)
            return cv2.erode(filled, np.ones((k, k), np.uint8)), half
        return cv2.compare(dist, cfg.erode_fraction * half, cv2.CMP_GT), half

    def _result(self, fit: CircleFit, pts: np.ndarray, px: np.ndarray) -> RadiusResult:
        if fit.status != OK:
            return RadiusResult(fit.status, residual_mm=fit.residual_mm,
                                point_count=fit.point_count, reason=fit.reason, skeleton_px=px)
        centre = np.asarray(fit.centre_mm)
        base = pts[int(np.argmin(np.hypot(pts[:, 0], pts[:, 1])))]
        tip = pts[int(np.argmax(np.hypot(*(pts - base).T)))]
        d, c = tip - base, centre - base
        sign = 1.0 if d[0] * c[1] - d[1] * c[0] >= 0 else -1.0
        radius = fit.radius_mm - sign * self.config.layer_offset_mm
        if radius <= 0:
            return RadiusResult(NO_FIT, residual_mm=fit.residual_mm, point_count=fit.point_count, skeleton_px=px,
                                reason=f"mid-line radius {fit.radius_mm:.1f} mm is inside the layer offset")
        centre_px = self.camera_model.base_mm_to_pixels(np.array([[centre[0], centre[1], 0.0]]))[0]
        return RadiusResult(OK, radius_mm=radius, curvature_per_mm=sign / radius,
                            residual_mm=fit.residual_mm, point_count=fit.point_count,
                            centre_px=(float(centre_px[0]), float(centre_px[1])),
                            centre_mm=(float(centre[0]), float(centre[1])), skeleton_px=px)


_LEVELS = np.arange(256, dtype=np.float64)


def _thin(mask: np.ndarray) -> np.ndarray:
    """(N, 2) float64 pixels (u, v) of the Zhang-Suen skeleton of `mask`, in row order.

    Thinned on the mask's own bounding box: every pass of the thinning scans its whole input, and
    the eroded band of a bent finger fills a fraction of the silhouette's box; the skeleton is the
    same (the thinning pads its input with background anyway)."""
    x, y, w, h = cv2.boundingRect(mask)
    if w == 0 or h == 0:
        return np.zeros((0, 2))
    skel = skeletonize(mask[y:y + h, x:x + w], method="zhang")
    found = cv2.findNonZero(skel.view(np.uint8))
    if found is None:
        return np.zeros((0, 2))
    return found.reshape(-1, 2).astype(np.float64) + (x, y)


def otsu_level(hist: np.ndarray) -> int:
    """Otsu's threshold of a 256-bin histogram: the level (dark = at or below it) that maximises
    the between-class variance; the same level as `cv2.THRESH_OTSU`, from the histogram the
    contrast check needs anyway (one pass over the frame instead of two)."""
    p = hist / max(hist.sum(), 1.0)
    w0 = np.cumsum(p)
    m = np.cumsum(p * _LEVELS)
    with np.errstate(divide="ignore", invalid="ignore"):
        between = (m[-1] * w0 - m) ** 2 / (w0 * (1.0 - w0))
    between[~np.isfinite(between)] = -1.0
    return int(np.argmax(between))


def decode_jpeg(data, grey: bool = False) -> np.ndarray | None:
    """BGR (or grey) image of JPEG (or PNG) bytes, None when they do not decode. Decoding
    straight to grey skips the JPEG's colour conversion and the extraction's."""
    try:
        buf = np.frombuffer(bytes(data), dtype=np.uint8)
    except (TypeError, ValueError):
        return None
    if buf.size == 0:
        return None
    try:
        return cv2.imdecode(buf, cv2.IMREAD_GRAYSCALE if grey else cv2.IMREAD_COLOR)
    except cv2.error:
        return None
