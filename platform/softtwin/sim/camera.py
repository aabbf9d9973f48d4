"""Synthetic camera footage of the virtual actuator.

A pinhole camera with 2-coefficient radial distortion (OpenCV's model with k1, k2 and no
tangential terms) looks at the bending plane (z = 0 of the robot base frame). Behind the
actuator, `board_offset_mm` further away, is a checkerboard of `square_mm` squares. The
actuator is drawn as a dark strip from the inextensible layer toward the outer side
(`strip_width_mm`), with red disc markers centred on the layer at the marker positions.

The background (checkerboard seen through the lens, with vignetting, anti-aliased) is computed
once per camera; a frame copies it and fills the strip and marker polygons (anti-aliased,
1/16 px vertex precision), so rendering is fast. The marker centres are projected with the same
model and returned with the frame, as ground truth for marker extraction.

Defaults: intrinsics and distortion fitted with OpenCV (`calibrateCamera`, k3 and tangential fixed
at 0) on the 14 checkerboard images of `softgripper-2018/camera-calibration` (RMS 0.43 px).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np


@dataclass(frozen=True)
class CameraConfig:
    width: int = 640
    height: int = 480
    fx: float = 729.6
    fy: float = 728.3
    cx: float = 317.2
    cy: float = 242.2
    k1: float = 0.0738
    k2: float = -0.5047
    fps: float = 30.0
    # pose: looking at `target_mm` (base frame) from `distance_mm` on the +z side, then small turns
    target_mm: tuple[float, float, float] = (52.0, 30.0, 0.0)
    distance_mm: float = 200.0
    yaw_rad: float = 0.05
    pitch_rad: float = -0.04
    roll_rad: float = 0.03
    rvec: tuple[float, float, float] | None = None
    """Explicit pose (world -> camera, Rodrigues) instead of the look-at parameters."""
    tvec: tuple[float, float, float] | None = None
    # scene
    square_mm: float = 30.0
    board_offset_mm: float = 20.0
    board_origin_mm: tuple[float, float] = (-7.0, -13.0)
    strip_width_mm: float = 8.0
    marker_radius_mm: float = 2.5
    strip_bgr: tuple[int, int, int] = (48, 36, 52)
    marker_bgr: tuple[int, int, int] = (40, 45, 215)
    light_bgr: tuple[int, int, int] = (222, 226, 230)
    dark_bgr: tuple[int, int, int] = (34, 32, 30)
    vignette: float = 0.18
    noise_sigma: float = 2.0
    """Per-pixel Gaussian noise (grey levels), from precomputed textures: no per-frame cost."""
    blur_sigma_px: float = 0.0
    """Lens blur (Gaussian SD, px) before the noise; 0: a perfectly focused lens. A calibration session on the
    virtual rig uses the lab's 0.8 px (`camera.lab.LabConfig`)."""

    def pose(self) -> tuple[np.ndarray, np.ndarray]:
        """(R, t): X_cam = R @ X_world + t, in mm."""
        if self.rvec is not None and self.tvec is not None:
            r, _ = cv2.Rodrigues(np.asarray(self.rvec, dtype=np.float64))
            return r, np.asarray(self.tvec, dtype=np.float64)
        # base: camera z along -z_world, x along +x_world, y (image down) along -y_world
        r0 = np.diag([1.0, -1.0, -1.0])
        def rot(axis, a):
            c, s = math.cos(a), math.sin(a)
            if axis == 0:
                return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])
            if axis == 1:
                return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])
            return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
        r = rot(2, self.roll_rad) @ rot(0, self.pitch_rad) @ rot(1, self.yaw_rad) @ r0
        target = np.asarray(self.target_mm, dtype=np.float64)
        # the camera centre sits on the optical axis, distance_mm from the target
        centre = target - self.distance_mm * (r.T @ np.array([0.0, 0.0, 1.0]))
        return r, -r @ centre

    def camera_matrix(self) -> np.ndarray:
        return np.array([[self.fx, 0, self.cx], [0, self.fy, self.cy], [0, 0, 1.0]])

    def dist_coeffs(self) -> np.ndarray:
        """OpenCV order (k1, k2, p1, p2, k3)."""
        return np.array([self.k1, self.k2, 0.0, 0.0, 0.0])


@dataclass(frozen=True)
class Frame:
    image: np.ndarray
    """(height, width, 3) uint8, BGR."""
    markers_px: np.ndarray
    """(n_markers, 2) exact pixel positions (u right, v down; pixel centres at integers) of the
    marker centres, projected with the camera's distortion."""


class CameraRenderer:
    def __init__(self, config: CameraConfig | None = None, seed: int = 0) -> None:
        self.config = cfg = config or CameraConfig()
        self.R, self.t = cfg.pose()
        self._rng = np.random.default_rng(seed)
        self.background = self._render_background()
        self._noise: list[tuple[np.ndarray, np.ndarray]] = []
        if cfg.noise_sigma > 0:
            nrng = np.random.default_rng([seed, 0xCA3])
            for _ in range(4):
                n = nrng.normal(0.0, cfg.noise_sigma, (cfg.height, cfg.width, 3))
                self._noise.append((np.clip(n, 0, 255).astype(np.uint8), np.clip(-n, 0, 255).astype(np.uint8)))
        circle = np.linspace(0.0, 2 * np.pi, 40, endpoint=False)
        self._circle = cfg.marker_radius_mm * np.stack([np.cos(circle), np.sin(circle)], axis=1)

    # ------------------------------------------------------------------ geometry
    def project(self, points_mm: np.ndarray) -> np.ndarray:
        """Base-frame points (..., 2) on z = 0 or (..., 3) -> distorted pixels (..., 2)."""
        p = np.asarray(points_mm, dtype=np.float64)
        if p.shape[-1] == 2:
            p = np.concatenate([p, np.zeros(p.shape[:-1] + (1,))], axis=-1)
        c = p @ self.R.T + self.t
        x = c[..., 0] / c[..., 2]
        y = c[..., 1] / c[..., 2]
        r2 = x * x + y * y
        f = 1.0 + self.config.k1 * r2 + self.config.k2 * r2 * r2
        return np.stack([self.config.fx * x * f + self.config.cx, self.config.fy * y * f + self.config.cy], axis=-1)

    def undistort_normalized(self, pixels: np.ndarray) -> np.ndarray:
        """Distorted pixels (N, 2) -> ideal normalised image coordinates (N, 2) (Newton on the radius)."""
        cfg = self.config
        xd = (pixels[:, 0] - cfg.cx) / cfg.fx
        yd = (pixels[:, 1] - cfg.cy) / cfg.fy
        rd = np.hypot(xd, yd)
        r = rd.copy()
        for _ in range(8):
            r2 = r * r
            g = r * (1 + cfg.k1 * r2 + cfg.k2 * r2 * r2) - rd
            dg = 1 + 3 * cfg.k1 * r2 + 5 * cfg.k2 * r2 * r2
            r = r - g / dg
        scale = np.where(rd > 1e-12, r / np.maximum(rd, 1e-12), 1.0)
        return np.stack([xd * scale, yd * scale], axis=-1)

    def unproject_to_plane(self, pixels: np.ndarray, z_mm: float = 0.0) -> np.ndarray:
        """Distorted pixels (N, 2) -> base-frame points (N, 2) on the plane z = `z_mm` (the bending
        plane by default): the inverse of `project` for marker positions seen in a frame."""
        und = self.undistort_normalized(np.atleast_2d(np.asarray(pixels, dtype=np.float64)))
        rays = np.concatenate([und, np.ones((len(und), 1))], axis=1) @ self.R
        centre = -self.R.T @ self.t
        lam = (z_mm - centre[2]) / rays[:, 2]
        return centre[:2] + lam[:, None] * rays[:, :2]

    def _render_background(self) -> np.ndarray:
        """The checkerboard through the lens: every pixel's ray meets the board plane; the squares
        are anti-aliased analytically (box filter of each edge over the pixel footprint)."""
        cfg = self.config
        v, u = np.mgrid[0:cfg.height, 0:cfg.width].astype(np.float64)
        und = self.undistort_normalized(np.stack([u.ravel(), v.ravel()], axis=-1))
        rays = np.concatenate([und, np.ones((len(und), 1))], axis=1) @ self.R   # world directions
        cam_centre = -self.R.T @ self.t
        lam = (-cfg.board_offset_mm - cam_centre[2]) / rays[:, 2]
        hit = (cam_centre[:2] + lam[:, None] * rays[:, :2] - np.asarray(cfg.board_origin_mm)) / cfg.square_mm
        hit = hit.reshape(cfg.height, cfg.width, 2)
        a = []
        for axis in range(2):
            x = hit[..., axis]
            gv, gu = np.gradient(x)
            per_px = np.maximum(np.hypot(gu, gv), 1e-9)           # squares per pixel
            dist_px = np.abs(x - np.rint(x)) / per_px             # to the nearest edge
            sign = np.where(np.floor(x).astype(np.int64) % 2 == 0, 1.0, -1.0)
            a.append(sign * np.clip(2.0 * dist_px, 0.0, 1.0))
        dark = 0.5 - 0.5 * a[0] * a[1]
        light = np.asarray(cfg.light_bgr, dtype=np.float64)
        darkc = np.asarray(cfg.dark_bgr, dtype=np.float64)
        img = light * (1 - dark[..., None]) + darkc * dark[..., None]
        rr = ((u - cfg.cx) / cfg.width) ** 2 + ((v - cfg.cy) / cfg.width) ** 2
        img *= (1.0 - cfg.vignette * rr / 0.3125)[..., None]
        return np.clip(np.rint(img), 0, 255).astype(np.uint8)

    # ------------------------------------------------------------------ frames
    def render(self, layer_mm: np.ndarray, markers_mm: np.ndarray) -> Frame:
        """A frame of the actuator whose inextensible layer is the polyline `layer_mm` (P, 2)
        with markers at `markers_mm` (M, 2), both in the base frame."""
        cfg = self.config
        layer = np.asarray(layer_mm, dtype=np.float64)
        markers = np.asarray(markers_mm, dtype=np.float64)
        img = self.background.copy()
        # outward normal of the strip: away from the bending side (right of the heading)
        d = np.gradient(layer, axis=0)
        d /= np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-12)
        outer = layer + cfg.strip_width_mm * np.stack([d[:, 1], -d[:, 0]], axis=1)
        poly = np.concatenate([layer, outer[::-1]])
        s = 16.0
        cv2.fillPoly(img, [np.rint(self.project(poly) * s).astype(np.int32)], cfg.strip_bgr,
                     lineType=cv2.LINE_AA, shift=4)
        discs = self.project(markers[:, None, :] + self._circle[None])
        cv2.fillPoly(img, list(np.rint(discs * s).astype(np.int32)), cfg.marker_bgr, lineType=cv2.LINE_AA, shift=4)
        if cfg.blur_sigma_px > 0:
            img = cv2.GaussianBlur(img, (0, 0), cfg.blur_sigma_px)
        if self._noise:
            pos, neg = self._noise[int(self._rng.integers(len(self._noise)))]
            img = cv2.subtract(cv2.add(img, pos), neg)
        return Frame(image=img, markers_px=self.project(markers))

    def render_sample(self, sample) -> Frame:
        """Frame of a `SimSample` (or `Shape`-like object with layer_mm and markers_mm)."""
        return self.render(sample.layer_mm, sample.markers_mm)


class FrameClock:
    """Says when a camera frame is due at `fps` on the sample time line (no drift)."""

    def __init__(self, fps: float, t0_ns: int = 0) -> None:
        if not fps > 0:
            raise ValueError("fps must be positive")
        self.period_ns = 1e9 / fps
        self._t0 = int(t0_ns)
        self._k = 0

    def due(self, t_ns: int) -> bool:
        if t_ns < self._t0 + self._k * self.period_ns:
            return False
        self._k = int((t_ns - self._t0) // self.period_ns) + 1
        return True


def encode_jpeg(image: np.ndarray, quality: int = 90) -> bytes:
    """JPEG bytes of a BGR uint8 image (for sensor_msgs/CompressedImage, format "jpeg")."""
    if not 1 <= int(quality) <= 100:
        raise ValueError("JPEG quality must be 1..100")
    ok, buf = cv2.imencode(".jpg", image, [int(cv2.IMWRITE_JPEG_QUALITY), int(quality)])
    if not ok:
        raise ValueError("JPEG encoding failed")
    return buf.tobytes()
