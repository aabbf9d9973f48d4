"""Virtual camera frames of the flex finger: a constant-curvature arc of known radius.

The finger lies in its bending plane (z = 0 of the base frame), as in the `flex-finger` profile:
its strain-limiting layer (the neutral axis) starts at (`arc_start_mm`, 0), the end of the rigid
base, which the clamp hides, heading +x, and bends with a constant signed curvature
`curvature_per_mm` (1/mm, positive toward +y, 0 = straight) over `length_mm` of arc (the chamber).
The body is the band `thickness_mm` thick (the profile's `height_mm`) on the outer side of the
layer (-y at rest). `curvature_per_mm` is the layer's curvature, the profile's and the plant's;
the silhouette's mid-line, which the skeleton measures, is `thickness_mm / 2` further out.

The camera reuses `softtwin.sim.camera.CameraConfig` for its intrinsics, distortion and pose, and
`softtwin.camera.model.CameraModel.for_sim` for the exact plane mapping (`FlexCamera.camera_model`),
so extraction maps pixels back with the same model that drew them. The default camera is the
calibrated lens of the sim camera on a 1280x720 sensor (focal length x2, 16:9 crop).

A frame: a light, unevenly lit background with vignetting, a light-grey clamp at the base, a
soft shadow of the finger, the dark finger (anti-aliased, 1/16 px vertex precision) and
per-pixel sensor noise from precomputed textures.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import cv2
import numpy as np

from softtwin.camera.model import CameraModel
from softtwin.errors import ConfigError
from softtwin.sim.camera import CameraConfig

HD_CAMERA = CameraConfig(width=1280, height=720, fx=1459.2, fy=1456.6, cx=634.4, cy=364.4,
                         target_mm=(55.0, 30.0, 0.0), distance_mm=250.0,
                         yaw_rad=0.04, pitch_rad=-0.03, roll_rad=0.02, noise_sigma=0.0)
"""The sim camera's calibrated lens on a 1280x720 sensor, looking at the flex finger's plane."""


def _bgr(value, name: str) -> tuple[int, int, int]:
    v = tuple(int(c) for c in value)
    if len(v) != 3 or not all(0 <= c <= 255 for c in v):
        raise ValueError(f"{name} must be three values 0..255")
    return v


@dataclass(frozen=True)
class FlexCameraConfig:
    camera: CameraConfig = field(default_factory=lambda: HD_CAMERA)
    thickness_mm: float = 16.0
    """The finger's thickness in the bending plane, layer to outer skin (flex-finger: height_mm)."""
    arc_start_mm: float = 10.0
    """Where the chamber (the arc) starts along x: the rigid base's length, inside the clamp."""
    background_bgr: tuple[int, int, int] = (214, 216, 218)
    finger_bgr: tuple[int, int, int] = (50, 46, 42)
    clamp_bgr: tuple[int, int, int] = (168, 166, 160)
    clamp_mm: tuple[float, float] = (24.0, 36.0)
    """Clamp (length along -x from `arc_start_mm`, height across) holding the finger's base."""
    shadow_offset_mm: tuple[float, float] = (2.5, -3.5)
    shadow_strength: float = 0.25
    """Fraction of the light the shadow takes away (0 = no shadow)."""
    shadow_blur_px: int = 21
    light_gradient: float = 0.12
    """Left-to-right fall-off of the illumination (fraction)."""
    vignette: float = 0.15
    noise_sigma: float = 3.0
    """Per-pixel Gaussian noise (grey levels), from precomputed textures: no per-frame cost."""
    arc_samples: int = 240

    def __post_init__(self) -> None:
        if not isinstance(self.camera, CameraConfig):
            raise TypeError("camera must be a softtwin.sim.camera.CameraConfig")
        if not (math.isfinite(self.thickness_mm) and self.thickness_mm > 0):
            raise ConfigError("thickness_mm must be positive")
        if not (math.isfinite(self.arc_start_mm) and self.arc_start_mm >= 0):
            raise ConfigError("arc_start_mm must be >= 0")
        for name in ("background_bgr", "finger_bgr", "clamp_bgr"):
            _bgr(getattr(self, name), name)
        if not all(math.isfinite(v) and v >= 0 for v in self.clamp_mm):
            raise ConfigError("clamp_mm must be two non-negative sizes")
        if not 0.0 <= self.shadow_strength < 1.0:
            raise ConfigError("shadow_strength must be in [0, 1)")
        if self.shadow_blur_px < 1 or self.shadow_blur_px % 2 == 0:
            raise ConfigError("shadow_blur_px must be a positive odd number")
        if not (0.0 <= self.light_gradient < 1.0 and 0.0 <= self.vignette < 1.0):
            raise ConfigError("light_gradient and vignette must be in [0, 1)")
        if not self.noise_sigma >= 0:
            raise ConfigError("noise_sigma must be >= 0")
        if self.arc_samples < 16:
            raise ConfigError("arc_samples must be at least 16")


def camera_config_for_profile(profile, **kw) -> FlexCameraConfig:
    """A FlexCameraConfig whose finger has the profile's thickness (`height_mm`) and rigid base."""
    act = profile.actuator
    return FlexCameraConfig(thickness_mm=float(act.height_mm), arc_start_mm=float(act.arc_start_mm), **kw)


def neutral_axis_mm(curvature_per_mm: float, length_mm: float, n: int = 240, start_mm: float = 0.0) -> np.ndarray:
    """(n, 2) points of the constant-curvature layer (neutral axis) from (start_mm, 0), heading +x."""
    s = np.linspace(0.0, float(length_mm), int(n))
    k = float(curvature_per_mm)
    if abs(k) * max(float(length_mm), 1e-9) < 1e-9:
        return np.stack([s + start_mm, np.zeros_like(s)], axis=1)
    return np.stack([start_mm + np.sin(k * s) / k, (1.0 - np.cos(k * s)) / k], axis=1)


def finger_outline_mm(curvature_per_mm: float, length_mm: float, thickness_mm: float, n: int = 240,
                      start_mm: float = 0.0, offset_mm: float = 0.0) -> np.ndarray:
    """Closed polygon (2n, 2) of the band from `offset_mm` to `offset_mm + thickness_mm` outward
    of the layer (toward -normal; the normal points to the +y / bending side)."""
    c = neutral_axis_mm(curvature_per_mm, length_mm, n, start_mm)
    phi = float(curvature_per_mm) * np.linspace(0.0, float(length_mm), int(n))
    normal = np.stack([-np.sin(phi), np.cos(phi)], axis=1)
    inner, outer = c - offset_mm * normal, c - (offset_mm + float(thickness_mm)) * normal
    return np.concatenate([inner, outer[::-1]])


class FlexCamera:
    """Renders BGR frames of the flex finger at a given curvature and length."""

    def __init__(self, config: FlexCameraConfig | None = None, seed: int = 0) -> None:
        self.config = cfg = config or FlexCameraConfig()
        cam = cfg.camera
        self.camera_model = CameraModel.for_sim(cam)
        self._rng = np.random.default_rng(seed)
        self.background = self._render_background()
        self._noise: list[tuple[np.ndarray, np.ndarray]] = []
        if cfg.noise_sigma > 0:
            nrng = np.random.default_rng([seed, 0xF1E])
            for _ in range(4):
                n = nrng.normal(0.0, cfg.noise_sigma, (cam.height, cam.width, 3))
                self._noise.append((np.clip(n, 0, 255).astype(np.uint8), np.clip(-n, 0, 255).astype(np.uint8)))

    @property
    def image_size(self) -> tuple[int, int]:
        """(width, height) in pixels."""
        return self.config.camera.width, self.config.camera.height

    def project(self, points_mm: np.ndarray) -> np.ndarray:
        """Bending-plane points (N, 2) -> distorted pixels (N, 2)."""
        return self.camera_model.base_mm_to_pixels(np.asarray(points_mm, dtype=np.float64).reshape(-1, 2))

    def _render_background(self) -> np.ndarray:
        cfg, cam = self.config, self.config.camera
        v, u = np.mgrid[0:cam.height, 0:cam.width].astype(np.float64)
        light = 1.0 - cfg.light_gradient * (u / cam.width)
        rr = ((u - cam.cx) / cam.width) ** 2 + ((v - cam.cy) / cam.width) ** 2
        light *= 1.0 - cfg.vignette * rr / 0.3125
        img = np.asarray(cfg.background_bgr, dtype=np.float64) * light[..., None]
        img = np.clip(np.rint(img), 0, 255).astype(np.uint8)
        clamp_len, clamp_h = cfg.clamp_mm
        if clamp_len > 0 and clamp_h > 0:
            x0, yc = cfg.arc_start_mm, -cfg.thickness_mm / 2
            rect = np.array([[x0, yc - clamp_h / 2], [x0 - clamp_len, yc - clamp_h / 2],
                             [x0 - clamp_len, yc + clamp_h / 2],
                             [x0, yc + clamp_h / 2]])
            edge = np.linspace(0.0, 1.0, 16)[:, None]
            poly = np.concatenate([a + edge * (b - a) for a, b in zip(rect, np.roll(rect, -1, axis=0))])
            cv2.fillPoly(img, [np.rint(self.project(poly) * 16).astype(np.int32)], cfg.clamp_bgr,
                         lineType=cv2.LINE_AA, shift=4)
        return img

    def render(self, curvature_per_mm: float, length_mm: float, thickness_mm: float | None = None) -> np.ndarray:
        """A (height, width, 3) uint8 BGR frame of the finger whose layer bends to `curvature_per_mm` (1/mm)."""
        cfg = self.config
        k, length = float(curvature_per_mm), float(length_mm)
        thick = cfg.thickness_mm if thickness_mm is None else float(thickness_mm)
        if not (math.isfinite(k) and math.isfinite(length) and length > 0):
            raise ValueError("curvature_per_mm must be finite and length_mm positive")
        if not (math.isfinite(thick) and thick > 0):
            raise ValueError("thickness_mm must be positive")
        outline = finger_outline_mm(k, length, thick, cfg.arc_samples, cfg.arc_start_mm)
        img = self.background.copy()
        if cfg.shadow_strength > 0:
            self._shadow(img, outline + np.asarray(cfg.shadow_offset_mm))
        cv2.fillPoly(img, [np.rint(self.project(outline) * 16).astype(np.int32)], cfg.finger_bgr,
                     lineType=cv2.LINE_AA, shift=4)
        return self._noisy(img)

    def render_empty(self) -> np.ndarray:
        """The scene without the finger (a frame in which no actuator can be found)."""
        return self._noisy(self.background.copy())

    def _noisy(self, img: np.ndarray) -> np.ndarray:
        if not self._noise:
            return img
        pos, neg = self._noise[int(self._rng.integers(len(self._noise)))]
        return cv2.subtract(cv2.add(img, pos), neg)

    def _shadow(self, img: np.ndarray, outline_mm: np.ndarray) -> None:
        """Darken `img` in place under a blurred copy of the outline (only its bounding box is blurred)."""
        cfg = self.config
        h, w = img.shape[:2]
        px = self.project(outline_mm)
        pad = cfg.shadow_blur_px
        x0, y0 = (np.floor(px.min(axis=0)) - pad).astype(int)
        x1, y1 = (np.ceil(px.max(axis=0)) + pad).astype(int)
        x0, y0, x1, y1 = max(x0, 0), max(y0, 0), min(x1, w), min(y1, h)
        if x1 <= x0 or y1 <= y0:
            return
        mask = np.zeros((y1 - y0, x1 - x0), np.uint8)
        cv2.fillPoly(mask, [np.rint((px - [x0, y0]) * 16).astype(np.int32)], 255, lineType=cv2.LINE_AA, shift=4)
        mask = cv2.GaussianBlur(mask, (cfg.shadow_blur_px, cfg.shadow_blur_px), 0)
        gain = 1.0 - cfg.shadow_strength * (mask.astype(np.float32) / 255.0)
        roi = img[y0:y1, x0:x1]
        roi[:] = np.clip(roi.astype(np.float32) * gain[..., None] + 0.5, 0, 255).astype(np.uint8)
