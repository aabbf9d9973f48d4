"""A camera model obtained the way a lab gets one, for footage truth that is not read back exactly.

The virtual camera renders with its true intrinsics and pose (`camera.CameraConfig`). A lab does not
know them: it photographs a checkerboard in several poses (`calibration_views`), calibrates
(`softtwin camera calibrate`, `softtwin.camera.calibration.calibrate_images`), then photographs a
smaller board laid in the bending plane at a known place (`plane_view`) and solves for the pose
(`softtwin camera model --board-image --face-up`, `CameraModel.from_board(..., face_up=True)`).
Every image goes through lens blur
(`blur_sigma_px`), sensor noise, and JPEG at the stream's quality, as the real images would.

`lab_model(out_dir, LabConfig())` writes the images, runs both steps and returns the model with the
calibration; `footage_errors` scores how far markers read through that model land from the truth.
"""

from __future__ import annotations

import json
import sys
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from softtwin.camera.calibration import BoardSpec, calibrate_images
from softtwin.camera.model import CameraModel
from softtwin.profiles.profile import load_profile
from softtwin.sim.camera import CameraConfig, CameraRenderer
from softtwin.sim.dataset import make_calibration_dataset


@dataclass(frozen=True)
class LabConfig:
    board: BoardSpec = field(default_factory=lambda: BoardSpec(8, 6, 30.0))
    """The calibration board (inner corners, square size)."""
    plane_board: BoardSpec = field(default_factory=lambda: BoardSpec(8, 6, 12.0))
    """The board laid in the bending plane (it must fit the field of view at the working distance)."""
    plane_origin_mm: tuple[float, float] = (10.0, -5.0)
    """Where the plane board's first inner corner lies in the base frame (axes along the base's)."""
    views: int = 12
    distance_mm: float = 470.0
    tilt_rad: float = 0.4
    blur_sigma_px: float = 0.8
    """Lens blur (Gaussian SD): a cheap lens slightly out of focus."""
    noise_sigma: float = 2.0
    """Sensor noise per pixel (grey levels)."""
    jpeg_quality: int = 90
    """The camera stream's JPEG quality (`pipeline.sources`)."""
    seed: int = 0


def render_board(renderer: CameraRenderer, board: BoardSpec, margin_squares: float = 0.8) -> np.ndarray:
    """Grey image of a finite checkerboard on the plane z = 0 of the renderer's world frame (inner
    corner (0, 0) at the origin), seen through its lens, anti-aliased like its background."""
    cfg = renderer.config
    v, u = np.mgrid[0:cfg.height, 0:cfg.width].astype(np.float64)
    und = renderer.undistort_normalized(np.stack([u.ravel(), v.ravel()], axis=-1))
    rays = np.concatenate([und, np.ones((len(und), 1))], axis=1) @ renderer.R
    centre = -renderer.R.T @ renderer.t
    lam = -centre[2] / rays[:, 2]
    hit = ((centre[:2] + lam[:, None] * rays[:, :2]) / board.square_mm + 1.0).reshape(cfg.height, cfg.width, 2)
    a = []
    for axis in range(2):
        x = hit[..., axis]
        gv, gu = np.gradient(x)
        per_px = np.maximum(np.hypot(gu, gv), 1e-9)
        dist_px = np.abs(x - np.rint(x)) / per_px
        sign = np.where(np.floor(x).astype(np.int64) % 2 == 0, 1.0, -1.0)
        a.append(sign * np.clip(2.0 * dist_px, 0.0, 1.0))
    dark = 0.5 + 0.5 * a[0] * a[1]
    n = (board.cols + 1, board.rows + 1)
    inside = np.ones_like(dark, dtype=bool)
    on_card = np.ones_like(dark, dtype=bool)
    for axis in range(2):
        inside &= (hit[..., axis] >= 0) & (hit[..., axis] <= n[axis])
        on_card &= (hit[..., axis] >= -margin_squares) & (hit[..., axis] <= n[axis] + margin_squares)
    dark = np.where(inside, dark, 0.0)
    img = np.where(on_card, 225.0 - 190.0 * dark, 110.0)
    return np.clip(np.rint(img), 0, 255).astype(np.uint8)


def degrade(image: np.ndarray, config: LabConfig, rng: np.random.Generator) -> np.ndarray:
    """Lens blur, sensor noise and the stream's JPEG, in that order (what a real frame went through)."""
    img = image.astype(np.float64)
    if config.blur_sigma_px > 0:
        img = cv2.GaussianBlur(img, (0, 0), config.blur_sigma_px)
    if config.noise_sigma > 0:
        img = img + rng.normal(0.0, config.noise_sigma, img.shape)
    img = np.clip(np.rint(img), 0, 255).astype(np.uint8)
    ok, buf = cv2.imencode(".jpg", img, [int(cv2.IMWRITE_JPEG_QUALITY), int(config.jpeg_quality)])
    return cv2.imdecode(buf, cv2.IMREAD_UNCHANGED)


def _rodrigues(r: np.ndarray) -> tuple[float, float, float]:
    v, _ = cv2.Rodrigues(r)
    return tuple(float(x) for x in v.ravel())


def calibration_views(camera: CameraConfig, config: LabConfig) -> list[np.ndarray]:
    """The calibration board in `views` random poses in front of the camera (true intrinsics)."""
    rng = np.random.default_rng([config.seed, 0xCA1])
    b = config.board
    half = np.array([b.cols - 1, b.rows - 1, 0.0]) * b.square_mm / 2
    out = []
    for _ in range(config.views):
        ax, ay, az = rng.uniform(-config.tilt_rad, config.tilt_rad, 3) * (1.0, 1.0, 0.5)
        r, _ = cv2.Rodrigues(np.array([ax, ay, az]))
        shift = rng.uniform(-40.0, 40.0, 2)
        t = -r @ half + np.array([shift[0], shift[1], config.distance_mm * rng.uniform(0.9, 1.1)])
        cfg = CameraConfig(**{**camera.__dict__, "rvec": _rodrigues(r), "tvec": tuple(t), "noise_sigma": 0.0})
        out.append(degrade(render_board(CameraRenderer(cfg), b), config, rng))
    return out


def plane_view(camera: CameraConfig, config: LabConfig) -> np.ndarray:
    """The small board in the bending plane, its first inner corner at `plane_origin_mm` of the base frame."""
    r, t = camera.pose()
    bx, by = config.plane_origin_mm
    t_board = t + r @ np.array([bx, by, 0.0])
    cfg = CameraConfig(**{**camera.__dict__, "rvec": _rodrigues(r), "tvec": tuple(t_board), "noise_sigma": 0.0})
    return degrade(render_board(CameraRenderer(cfg), config.plane_board), config,
                   np.random.default_rng([config.seed, 7]))


def base_in_board(config: LabConfig) -> tuple[float, float, float]:
    """Where the base frame sits on the plane board, for `CameraModel.from_board(..., face_up=True)`.

    The camera looks at the bending plane from the base's +z side, so the board frame OpenCV detects
    (z away from the camera) is the base's turned by pi about x, its origin at the board's first inner
    corner, which lies at the corner of largest base y: the base origin is at board
    (-x0, y0 + (rows - 1) * square), x0, y0 the first corner's place in the base frame."""
    bx, by = config.plane_origin_mm
    b = config.plane_board
    return (-bx, by + (b.rows - 1) * b.square_mm, 0.0)


def write_views(out_dir: str | Path, config: LabConfig = LabConfig(),
                camera: CameraConfig | None = None) -> tuple[list[Path], Path]:
    """The lab's photographs as files: the calibration board views and the board in the bending plane."""
    camera = camera or CameraConfig()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = []
    for i, img in enumerate(calibration_views(camera, config)):
        p = out / f"board_{i:02d}.png"
        if not cv2.imwrite(str(p), img):
            raise OSError(f"{p}: cannot write")
        paths.append(p)
    plane = out / "plane.png"
    if not cv2.imwrite(str(plane), plane_view(camera, config)):
        raise OSError(f"{plane}: cannot write")
    return paths, plane


def lab_model(out_dir: str | Path, config: LabConfig = LabConfig(), camera: CameraConfig | None = None):
    """Write the lab's images to `out_dir`, calibrate, locate the plane board: (CameraModel, ImagesResult).
    The same two steps as `softtwin camera calibrate` and `softtwin camera model --face-up`."""
    paths, plane = write_views(out_dir, config, camera)
    result = calibrate_images(paths, config.board)
    model = CameraModel.from_board(result.calibration, str(plane), config.plane_board, base_in_board(config),
                                   face_up=True)
    return model, result


def footage_errors(model: CameraModel, markers_mm: np.ndarray, camera: CameraConfig | None = None) -> np.ndarray:
    """Distance (mm) between true markers (N, M, 2) and the same markers read through `model` from
    their exact pixels under the true camera: the error the camera model alone adds to footage truth."""
    renderer = CameraRenderer(camera or CameraConfig(), seed=0)
    px = renderer.project(markers_mm.reshape(-1, 2))
    back = np.asarray(model.pixels_to_base_mm(px))[:, :2]
    return np.hypot(*(back - markers_mm.reshape(-1, 2)).T).reshape(markers_mm.shape[:-1])


def main() -> int:
    """The lab's camera model against the truth, as JSON (python -m softtwin.camera.lab)."""
    profile = load_profile("bellows-finger")
    with tempfile.TemporaryDirectory() as d:
        model, res = lab_model(d)
    cal = res.calibration
    truth = CameraConfig()
    ds = make_calibration_dataset(profile, n=200, seed=1)
    markers = ds.targets.reshape(len(ds), -1, 2)[:, 1:]
    lab = footage_errors(model, markers)
    exact = footage_errors(CameraModel.for_sim(), markers)
    json.dump({"calibration_rms_px": cal.rms_px, "fx": float(cal.camera_matrix[0, 0]), "true_fx": truth.fx,
               "fy": float(cal.camera_matrix[1, 1]), "true_fy": truth.fy,
               "cx": float(cal.camera_matrix[0, 2]), "true_cx": truth.cx,
               "cy": float(cal.camera_matrix[1, 2]), "true_cy": truth.cy,
               "k1": float(cal.dist_coeffs.ravel()[0]), "true_k1": truth.k1,
               "k2": float(cal.dist_coeffs.ravel()[1]), "true_k2": truth.k2,
               "lab_model_marker_rms_mm": float(np.sqrt((lab ** 2).mean())),
               "lab_model_marker_max_mm": float(lab.max()),
               "exact_model_marker_rms_mm": float(np.sqrt((exact ** 2).mean()))}, sys.stdout, indent=1)
    print()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
