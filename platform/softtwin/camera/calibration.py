"""Camera intrinsics and distortion from checkerboard images (OpenCV), as pure functions.

Conventions follow `softtwin.sim.camera`: pixels (u right, v down, pixel centres at integers),
OpenCV's distortion order (k1, k2, p1, p2, k3); by default only k1 and k2 are estimated
(tangential and k3 fixed at 0), as the 2018 project did.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterable, Sequence

import cv2
import numpy as np

from softtwin.errors import SofttwinError

FORMAT = "softtwin.camera-calibration"
VERSION = 1

DEFAULT_FLAGS = cv2.CALIB_FIX_K3 | cv2.CALIB_ZERO_TANGENT_DIST
_SUBPIX_CRITERIA = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 50, 1e-4)


class CalibrationError(SofttwinError, ValueError):
    """A one-line, user-facing reason why calibration (or loading one) failed."""


@dataclass(frozen=True)
class BoardSpec:
    cols: int = 8
    """Inner corners along a row."""
    rows: int = 6
    """Inner corners along a column."""
    square_mm: float = 30.0

    def __post_init__(self) -> None:
        if self.cols < 2 or self.rows < 2:
            raise CalibrationError(f"board must have at least 2x2 inner corners, got {self.cols}x{self.rows}")
        if not (math.isfinite(self.square_mm) and self.square_mm > 0):
            raise CalibrationError(f"square size must be a positive number of mm, got {self.square_mm}")

    @classmethod
    def parse(cls, text: str, square_mm: float = 30.0) -> "BoardSpec":
        """'8x6' -> BoardSpec(8, 6, square_mm)."""
        parts = str(text).lower().replace("*", "x").split("x")
        try:
            if len(parts) != 2:
                raise ValueError
            cols, rows = int(parts[0]), int(parts[1])
        except ValueError:
            raise CalibrationError(f"bad board size {text!r}: expected COLSxROWS inner corners, e.g. 8x6") from None
        return cls(cols, rows, float(square_mm))

    @property
    def pattern_size(self) -> tuple[int, int]:
        return (self.cols, self.rows)

    def object_points(self) -> np.ndarray:
        """(cols*rows, 3) float32 corner positions in mm on the board plane (z = 0), in OpenCV's
        corner order (row by row, x fastest)."""
        grid = np.mgrid[0:self.cols, 0:self.rows].T.reshape(-1, 2).astype(np.float64) * self.square_mm
        return np.concatenate([grid, np.zeros((len(grid), 1))], axis=1).astype(np.float32)


def load_image(path: str | Path) -> np.ndarray:
    """Grey-level image from a file; CalibrationError if missing or undecodable."""
    p = Path(path)
    if not p.exists():
        raise CalibrationError(f"{p}: no such file")
    if not p.is_file():
        raise CalibrationError(f"{p}: not a file")
    data = np.fromfile(str(p), dtype=np.uint8)
    img = cv2.imdecode(data, cv2.IMREAD_GRAYSCALE) if data.size else None
    if img is None:
        raise CalibrationError(f"{p}: not a readable image")
    return img


def _grey(image: np.ndarray) -> np.ndarray:
    img = np.asarray(image)
    if img.ndim == 3:
        img = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
    if img.dtype != np.uint8:
        img = np.clip(img, 0, 255).astype(np.uint8)
    return img


def find_corners(image: np.ndarray, board: BoardSpec) -> np.ndarray | None:
    """Inner corners (cols*rows, 2) float64 with sub-pixel refinement, or None if the board is not found."""
    grey = _grey(image)
    ok, corners = cv2.findChessboardCorners(
        grey, board.pattern_size, flags=cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE)
    if not ok or corners is None:
        ok, corners = cv2.findChessboardCornersSB(grey, board.pattern_size, flags=cv2.CALIB_CB_NORMALIZE_IMAGE)
        if not ok or corners is None:
            return None
        return corners.reshape(-1, 2).astype(np.float64)   # SB corners are already sub-pixel
    corners = cv2.cornerSubPix(grey, corners.astype(np.float32), (5, 5), (-1, -1), _SUBPIX_CRITERIA)
    return corners.reshape(-1, 2).astype(np.float64)


@dataclass(frozen=True)
class CameraCalibration:
    camera_matrix: np.ndarray
    """3x3 intrinsics [[fx, 0, cx], [0, fy, cy], [0, 0, 1]]."""
    dist_coeffs: np.ndarray
    """OpenCV order (k1, k2, p1, p2, k3[, ...]); 5 values unless a rational/thin-prism model was asked for."""
    image_size: tuple[int, int]
    """(width, height) in pixels."""
    rms_px: float
    """Overall RMS reprojection error over all corners of all used images."""
    per_image_rms_px: tuple[float, ...] = ()
    images: tuple[str, ...] = ()
    """Names of the images used, aligned with per_image_rms_px."""
    rvecs: tuple[tuple[float, float, float], ...] = ()
    """Board pose per used image (board -> camera, Rodrigues), aligned with images."""
    tvecs: tuple[tuple[float, float, float], ...] = ()
    board: BoardSpec | None = None
    flags: int = field(default=int(DEFAULT_FLAGS))

    def __post_init__(self) -> None:
        k = np.asarray(self.camera_matrix, dtype=np.float64)
        d = np.asarray(self.dist_coeffs, dtype=np.float64).ravel()
        if k.shape != (3, 3) or not np.all(np.isfinite(k)):
            raise CalibrationError("camera_matrix must be a finite 3x3 matrix")
        if d.size not in (4, 5, 8, 12, 14) or not np.all(np.isfinite(d)):
            raise CalibrationError("dist_coeffs must hold 4, 5, 8, 12 or 14 finite numbers")
        k.setflags(write=False)
        d.setflags(write=False)
        object.__setattr__(self, "camera_matrix", k)
        object.__setattr__(self, "dist_coeffs", d)
        object.__setattr__(self, "image_size", (int(self.image_size[0]), int(self.image_size[1])))

    @property
    def fx(self) -> float:
        return float(self.camera_matrix[0, 0])

    @property
    def fy(self) -> float:
        return float(self.camera_matrix[1, 1])

    @property
    def cx(self) -> float:
        return float(self.camera_matrix[0, 2])

    @property
    def cy(self) -> float:
        return float(self.camera_matrix[1, 2])

    def to_dict(self) -> dict:
        out = {
            "format": FORMAT, "version": VERSION,
            "image_size": list(self.image_size),
            "camera_matrix": self.camera_matrix.tolist(),
            "dist_coeffs": self.dist_coeffs.tolist(),
            "rms_px": float(self.rms_px),
            "per_image_rms_px": [float(e) for e in self.per_image_rms_px],
            "images": list(self.images),
            "rvecs": [list(map(float, r)) for r in self.rvecs],
            "tvecs": [list(map(float, t)) for t in self.tvecs],
            "flags": int(self.flags),
        }
        if self.board is not None:
            out["board"] = {"cols": self.board.cols, "rows": self.board.rows, "square_mm": self.board.square_mm}
        return out

    @classmethod
    def from_dict(cls, d: object, source: str = "calibration") -> "CameraCalibration":
        if not isinstance(d, dict):
            raise CalibrationError(f"{source}: expected a JSON object")
        if d.get("format") != FORMAT:
            raise CalibrationError(f"{source}: not a camera calibration (format is {d.get('format')!r}, "
                                   f"expected {FORMAT!r})")
        if d.get("version") != VERSION:
            raise CalibrationError(f"{source}: unsupported version {d.get('version')!r}")
        try:
            board = d.get("board")
            size = d["image_size"]
            if not (isinstance(size, list) and len(size) == 2):
                raise ValueError("image_size must be [width, height]")
            return cls(
                camera_matrix=np.asarray(d["camera_matrix"], dtype=np.float64),
                dist_coeffs=np.asarray(d["dist_coeffs"], dtype=np.float64),
                image_size=(int(size[0]), int(size[1])),
                rms_px=float(d["rms_px"]),
                per_image_rms_px=tuple(float(e) for e in d.get("per_image_rms_px", [])),
                images=tuple(str(n) for n in d.get("images", [])),
                rvecs=tuple(tuple(float(v) for v in r) for r in d.get("rvecs", [])),
                tvecs=tuple(tuple(float(v) for v in t) for t in d.get("tvecs", [])),
                board=BoardSpec(int(board["cols"]), int(board["rows"]), float(board["square_mm"])) if board else None,
                flags=int(d.get("flags", DEFAULT_FLAGS)),
            )
        except CalibrationError as e:
            raise CalibrationError(f"{source}: {e}") from None
        except KeyError as e:
            raise CalibrationError(f"{source}: missing field {e.args[0]!r}") from None
        except (TypeError, ValueError) as e:
            raise CalibrationError(f"{source}: malformed field ({e})") from None

    def save(self, path: str | Path) -> None:
        Path(path).write_text(json.dumps(self.to_dict(), indent=2) + "\n")

    @classmethod
    def load(cls, path: str | Path) -> "CameraCalibration":
        p = Path(path)
        try:
            text = p.read_text()
        except FileNotFoundError:
            raise CalibrationError(f"{p}: no such file") from None
        except (OSError, UnicodeDecodeError) as e:
            raise CalibrationError(f"{p}: cannot read ({e})") from None
        try:
            data = json.loads(text)
        except json.JSONDecodeError as e:
            raise CalibrationError(f"{p}: not valid JSON ({e.msg} at line {e.lineno})") from None
        return cls.from_dict(data, source=str(p))


def calibrate(corners: Sequence[np.ndarray], image_size: tuple[int, int], board: BoardSpec,
              flags: int = DEFAULT_FLAGS, names: Iterable[str] | None = None,
              camera_matrix_guess: np.ndarray | None = None) -> CameraCalibration:
    """`calibrateCamera` on detected corners (each (cols*rows, 2)) of images of `image_size`
    (width, height). Default flags: 2 radial coefficients (k3 and tangential fixed at 0)."""
    corners = [np.asarray(c, dtype=np.float32).reshape(-1, 1, 2) for c in corners]
    n_pts = board.cols * board.rows
    if not corners:
        raise CalibrationError("no usable images (the board was found in none)")
    for c in corners:
        if c.shape[0] != n_pts:
            raise CalibrationError(f"expected {n_pts} corners per image, got {c.shape[0]}")
    names = tuple(names) if names is not None else tuple(f"view{i}" for i in range(len(corners)))
    obj = board.object_points().reshape(-1, 1, 3)
    objs = [obj] * len(corners)
    k0 = None
    if camera_matrix_guess is not None:
        k0 = np.asarray(camera_matrix_guess, dtype=np.float64).copy()
        flags |= cv2.CALIB_USE_INTRINSIC_GUESS
    crit = (cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 100, 1e-12)
    try:
        rms, k, d, rvecs, tvecs = cv2.calibrateCamera(objs, corners, tuple(int(v) for v in image_size), k0,
                                                      None, flags=int(flags), criteria=crit)
    except cv2.error as e:
        raise CalibrationError(f"OpenCV calibration failed: {str(e).strip().splitlines()[-1]}") from None
    d = np.asarray(d, dtype=np.float64).ravel()
    if d.size < 5:
        d = np.concatenate([d, np.zeros(5 - d.size)])
    per_image = []
    for c, r, t in zip(corners, rvecs, tvecs):
        proj, _ = cv2.projectPoints(obj, r, t, k, d)
        per_image.append(float(np.sqrt(np.mean(np.sum((proj.reshape(-1, 2) - c.reshape(-1, 2)) ** 2, axis=1)))))
    return CameraCalibration(
        camera_matrix=k, dist_coeffs=d, image_size=tuple(image_size), rms_px=float(rms),
        per_image_rms_px=tuple(per_image), images=names,
        rvecs=tuple(tuple(float(v) for v in np.ravel(r)) for r in rvecs),
        tvecs=tuple(tuple(float(v) for v in np.ravel(t)) for t in tvecs),
        board=board, flags=int(flags))


@dataclass(frozen=True)
class ImagesResult:
    calibration: CameraCalibration | None
    not_found: tuple[str, ...]
    """Images that were read but in which the board was not found."""


def calibrate_images(paths: Sequence[str | Path], board: BoardSpec, flags: int = DEFAULT_FLAGS) -> ImagesResult:
    """Read, detect and calibrate. Unreadable files and mixed image sizes raise CalibrationError;
    images without a board are listed in `not_found`; no board anywhere raises."""
    if not paths:
        raise CalibrationError("no images given")
    found, names, not_found = [], [], []
    size = None
    for p in paths:
        img = load_image(p)
        s = (img.shape[1], img.shape[0])
        if size is None:
            size = s
        elif s != size:
            raise CalibrationError(f"{p}: size {s[0]}x{s[1]} differs from the first image's {size[0]}x{size[1]}")
        c = find_corners(img, board)
        if c is None:
            not_found.append(str(p))
        else:
            found.append(c)
            names.append(str(p))
    if not found:
        raise CalibrationError(f"no usable images: the {board.cols}x{board.rows} board was found in none "
                               f"of {len(paths)}")
    return ImagesResult(calibration=calibrate(found, size, board, flags=flags, names=names),
                        not_found=tuple(not_found))
