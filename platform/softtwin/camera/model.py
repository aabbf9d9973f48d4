"""A camera model that maps footage pixels to the robot base frame in millimetres.

The markers of the actuator move in its bending plane, z = 0 of the base frame. A camera model
is its calibration (intrinsics and lens distortion) and the pose of the base frame relative to
the camera, so a marker pixel is undistorted, turned into a ray and cut with that plane.

Frames, as in `softtwin.sim.camera`: X_cam = R @ X_base + t (mm, OpenCV camera axes: x right,
y down, z forward), R from the Rodrigues vector `rvec`; pixels u right, v down, pixel centres at
integers, raw (distorted) image pixels.

File format (`to_json` / `from_json`, `save` / `load`), a JSON object::

    {
      "format": "softtwin.camera-model", "version": 1,
      "calibration": {...},              # a softtwin.camera-calibration object (see calibration.py)
      "base_in_camera": {"rvec": [rx, ry, rz], "tvec_mm": [tx, ty, tz]},
      "origin": "sim" | "board" | "pose"  # how the pose was found (informative)
    }
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
from mcap.reader import make_reader

from softtwin.camera.calibration import BoardSpec, CalibrationError, CameraCalibration, find_corners, load_image
from softtwin.camera.plane import undistort_points
from softtwin.record.layout import SESSION_METADATA
from softtwin.sim.camera import CameraConfig

FORMAT = "softtwin.camera-model"
VERSION = 1
ATTACHMENT_NAME = "camera_model.json"
"""Name of the model attached to a recording (and of the `camera_model` session metadata key)."""
MEDIA_TYPE = "application/json"


class CameraModelError(CalibrationError):
    """A one-line, user-facing reason why a camera model cannot be built or read."""


def _vec3(value, name: str) -> np.ndarray:
    v = np.asarray(value, dtype=np.float64).ravel()
    if v.shape != (3,) or not np.all(np.isfinite(v)):
        raise CameraModelError(f"{name} must be 3 finite numbers")
    v.setflags(write=False)
    return v


@dataclass(frozen=True, eq=False)
class CameraModel:
    calibration: CameraCalibration
    rvec: np.ndarray
    """Base frame -> camera rotation (Rodrigues, 3)."""
    tvec_mm: np.ndarray
    """Base frame origin in camera coordinates (mm, 3)."""
    origin: str = "pose"

    def __post_init__(self) -> None:
        if not isinstance(self.calibration, CameraCalibration):
            raise CameraModelError("calibration must be a CameraCalibration")
        object.__setattr__(self, "rvec", _vec3(self.rvec, "rvec"))
        object.__setattr__(self, "tvec_mm", _vec3(self.tvec_mm, "tvec_mm"))
        r, _ = cv2.Rodrigues(self.rvec)
        r.setflags(write=False)
        centre = -r.T @ self.tvec_mm
        if abs(centre[2]) < 1e-6:
            raise CameraModelError("degenerate pose: the camera lies in the bending plane (z = 0)")
        object.__setattr__(self, "_r", r)
        object.__setattr__(self, "_centre", centre)

    # ------------------------------------------------------------------ constructors
    @classmethod
    def for_sim(cls, config=None) -> "CameraModel":
        """The exact model of the virtual camera (`softtwin.sim.camera.CameraConfig`)."""
        cfg = config or CameraConfig()
        cal = CameraCalibration(camera_matrix=cfg.camera_matrix(), dist_coeffs=cfg.dist_coeffs(),
                                image_size=(cfg.width, cfg.height), rms_px=0.0)
        r, t = cfg.pose()
        rvec, _ = cv2.Rodrigues(np.asarray(r, dtype=np.float64))
        return cls(cal, rvec.ravel(), t, origin="sim")

    @classmethod
    def from_board(cls, calibration: CameraCalibration, board_image_or_corners, board_spec: BoardSpec,
                   base_in_board: tuple[float, float, float] = (0.0, 0.0, 0.0),
                   face_up: bool = False) -> "CameraModel":
        """For a real rig: a checkerboard laid in the actuator's bending plane and seen once.

        `board_image_or_corners` is an image (array or file path) of the board or its detected
        inner corners (cols*rows, 2). `base_in_board` = (x_mm, y_mm, angle_rad): the base frame's
        origin on the board (OpenCV's board frame: origin at the first inner corner, x along a row)
        and the angle of its x axis from the board's x axis, about the board's z axis; base y is
        board y turned by the same angle, base z = board z. `face_up`: the base's z axis points at the
        camera (OpenCV's board z points away from it), so base y and z are the turned board's -y and -z."""
        corners = _board_corners(board_image_or_corners, board_spec)
        obj = board_spec.object_points().astype(np.float64).reshape(-1, 1, 3)
        try:
            ok, rvec_b, tvec_b = cv2.solvePnP(obj, corners.reshape(-1, 1, 2), calibration.camera_matrix,
                                              calibration.dist_coeffs, flags=cv2.SOLVEPNP_ITERATIVE)
        except cv2.error as e:
            raise CameraModelError(f"board pose failed: {str(e).strip().splitlines()[-1]}") from None
        if not ok:
            raise CameraModelError("could not estimate the board pose from its corners")
        try:
            x_mm, y_mm, angle = (float(v) for v in base_in_board)
        except (TypeError, ValueError):
            raise CameraModelError("base_in_board must be (x_mm, y_mm, angle_rad)") from None
        if not all(math.isfinite(v) for v in (x_mm, y_mm, angle)):
            raise CameraModelError("base_in_board must be finite")
        r_b, _ = cv2.Rodrigues(rvec_b)
        c, s = math.cos(angle), math.sin(angle)
        r_base_in_board = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
        if face_up:
            r_base_in_board = r_base_in_board @ np.diag([1.0, -1.0, -1.0])
        r = r_b @ r_base_in_board
        t = r_b @ np.array([x_mm, y_mm, 0.0]) + tvec_b.ravel()
        rvec, _ = cv2.Rodrigues(r)
        return cls(calibration, rvec.ravel(), t, origin="board")

    # ------------------------------------------------------------------ mapping
    @property
    def rotation(self) -> np.ndarray:
        return self._r

    @property
    def camera_centre_mm(self) -> np.ndarray:
        """The camera's optical centre in the base frame."""
        return self._centre

    def pixels_to_base_mm(self, px) -> np.ndarray:
        """Distorted pixels (N, 2) -> points (N, 3) on the bending plane (z = 0) of the base frame.
        A pixel whose ray misses the plane in front of the camera gives NaN."""
        p = np.asarray(px, dtype=np.float64)
        if p.ndim != 2 or p.shape[1] != 2:
            raise ValueError(f"pixels must have shape (N, 2), got {p.shape}")
        if len(p) == 0:
            return np.zeros((0, 3))
        und = undistort_points(p, self.calibration, normalized=True)
        rays = np.concatenate([und, np.ones((len(und), 1))], axis=1) @ self._r   # base-frame directions
        with np.errstate(divide="ignore", invalid="ignore"):
            lam = -self._centre[2] / rays[:, 2]
        out = self._centre + lam[:, None] * rays
        out[:, 2] = 0.0
        out[~(np.isfinite(lam) & (lam > 0))] = np.nan
        return out

    def base_mm_to_pixels(self, p) -> np.ndarray:
        """Base-frame points (N, 3) (or (N, 2) on z = 0) -> distorted pixels (N, 2)."""
        q = np.asarray(p, dtype=np.float64)
        if q.ndim != 2 or q.shape[1] not in (2, 3):
            raise ValueError(f"points must have shape (N, 3) or (N, 2), got {q.shape}")
        if len(q) == 0:
            return np.zeros((0, 2))
        if q.shape[1] == 2:
            q = np.concatenate([q, np.zeros((len(q), 1))], axis=1)
        out, _ = cv2.projectPoints(q.reshape(-1, 1, 3), self.rvec, self.tvec_mm, self.calibration.camera_matrix,
                                   self.calibration.dist_coeffs)
        return out.reshape(-1, 2)

    # ------------------------------------------------------------------ file format
    def to_dict(self) -> dict:
        return {"format": FORMAT, "version": VERSION, "calibration": self.calibration.to_dict(),
                "base_in_camera": {"rvec": [float(v) for v in self.rvec], "tvec_mm": [float(v) for v in self.tvec_mm]},
                "origin": self.origin}

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), indent=2) + "\n"

    @classmethod
    def from_dict(cls, d: object, source: str = "camera model") -> "CameraModel":
        if not isinstance(d, dict):
            raise CameraModelError(f"{source}: expected a JSON object")
        if d.get("format") != FORMAT:
            raise CameraModelError(f"{source}: not a camera model (format is {d.get('format')!r}, expected {FORMAT!r})")
        if d.get("version") != VERSION:
            raise CameraModelError(f"{source}: unsupported version {d.get('version')!r}")
        try:
            cal = CameraCalibration.from_dict(d["calibration"], source=f"{source}: calibration")
            pose = d["base_in_camera"]
            if not isinstance(pose, dict):
                raise CameraModelError(f"{source}: base_in_camera must be an object")
            return cls(cal, pose["rvec"], pose["tvec_mm"], origin=str(d.get("origin", "pose")))
        except CameraModelError as e:
            raise CameraModelError(str(e) if str(e).startswith(source) else f"{source}: {e}") from None
        except CalibrationError as e:
            raise CameraModelError(str(e)) from None
        except KeyError as e:
            raise CameraModelError(f"{source}: missing field {e.args[0]!r}") from None
        except (TypeError, ValueError) as e:
            raise CameraModelError(f"{source}: malformed field ({e})") from None

    @classmethod
    def from_json(cls, text: str | bytes, source: str = "camera model") -> "CameraModel":
        try:
            data = json.loads(text)
        except (json.JSONDecodeError, UnicodeDecodeError) as e:
            raise CameraModelError(f"{source}: not valid JSON ({e})") from None
        return cls.from_dict(data, source=source)

    def save(self, path: str | Path) -> None:
        Path(path).write_text(self.to_json())

    @classmethod
    def load(cls, path: str | Path) -> "CameraModel":
        p = Path(path)
        try:
            data = p.read_bytes()
        except FileNotFoundError:
            raise CameraModelError(f"{p}: no such file") from None
        except IsADirectoryError:
            raise CameraModelError(f"{p}: is a directory") from None
        except OSError as e:
            raise CameraModelError(f"{p}: cannot read ({e.strerror or e})") from None
        return cls.from_json(data, source=str(p))


def model_from_session(attachments, metadata) -> CameraModel | None:
    """The camera model of a recorded session: its `camera_model.json` attachment (else any JSON
    attachment that is a camera model), else the
    `camera_model` session metadata, else the virtual camera's for a session whose pipeline source
    was `sim` (recordings made before the model was recorded), else None.

    `attachments`: (name, media type, data) tuples; `metadata`: the `softtwin.session` record."""
    attachments = list(attachments)
    for name, _media, data in attachments:
        if name == ATTACHMENT_NAME:
            return CameraModel.from_json(data, source=f"attachment {ATTACHMENT_NAME}")
    for name, _media, data in attachments:   # `softtwin record --attach cam.json` keeps the file's name
        if name.endswith(".json") and FORMAT.encode() in bytes(data[:4096]):
            try:
                return CameraModel.from_json(data, source=f"attachment {name}")
            except CameraModelError:
                continue
    text = metadata.get("camera_model")
    if text:
        return CameraModel.from_json(text, source="session metadata camera_model")
    try:
        pipeline = json.loads(metadata.get("pipeline", "{}"))
    except ValueError:
        return None
    if isinstance(pipeline, dict) and pipeline.get("source") == "sim":
        return CameraModel.for_sim()
    return None


def model_from_recording(path: str | Path) -> CameraModel | None:
    """`model_from_session` of an MCAP recording (its attachments and `softtwin.session` metadata);
    None if the file holds no camera model or cannot be read as MCAP."""
    try:
        with open(path, "rb") as f:
            reader = make_reader(f)
            attachments = [(a.name, a.media_type, bytes(a.data)) for a in reader.iter_attachments()]
            metadata = next((dict(m.metadata) for m in reader.iter_metadata() if m.name == SESSION_METADATA), {})
    except Exception:   # not MCAP, truncated, unreadable: the caller reports the recording's own error
        return None
    return model_from_session(attachments, metadata)


def _board_corners(image_or_corners, board: BoardSpec) -> np.ndarray:
    n = board.cols * board.rows
    if isinstance(image_or_corners, (str, Path)):
        try:
            image = load_image(image_or_corners)
        except CalibrationError as e:
            raise CameraModelError(str(e)) from None
    else:
        arr = np.asarray(image_or_corners)
        if arr.ndim == 2 and arr.shape == (n, 2) or arr.ndim == 3 and arr.shape == (n, 1, 2):
            c = arr.reshape(n, 2).astype(np.float64)
            if not np.all(np.isfinite(c)):
                raise CameraModelError("board corners must be finite")
            return c
        if arr.ndim not in (2, 3) or min(arr.shape[:2]) < 8:
            raise CameraModelError(f"expected a board image or {n} corners (N, 2), got an array of shape {arr.shape}")
        image = arr
    corners = find_corners(image, board)
    if corners is None:
        raise CameraModelError(f"the {board.cols}x{board.rows} board was not found in the image")
    return corners
