"""What a model's outputs mean, as its ONNX metadata says: markers in mm or in image pixels, or pose parameters.

A network trained on footage of one camera predicts that camera's pixels; published as mm they
would look plausible and be wrong. So every model says what it outputs, in these metadata keys:

- `softtwin.output.kind`: `markers` (marker coordinates) or `pose` (the end-to-end network:
  free pose parameters, see `softtwin.model.pose_stage`);
- `softtwin.output.units`: `mm` (robot base frame) or `px` (image pixels) for markers, `rad` for pose;
- `softtwin.output.marker_order`: `base_to_tip` or `tip_to_base` (the 2018 network: marker 1 at the tip);
- pixels only: `softtwin.output.image_y` (`down`: v grows downwards as in OpenCV, or `up`),
  `softtwin.output.pixels_from` (free text: which camera and images the pixels were measured in),
  optionally `softtwin.output.image_size_px` (`[width, height]`, checked against the camera model);
- pose only: `softtwin.output.pose_convention` (`bellow_bend_rad`: the bend of each bellow, as the
  virtual actuator's datasets give; `bone_angle_rad`: the shape stage's free parameters).

Models written before these keys existed are read from `softtwin.kind` and `output_units`: a
marker model in mm (what `softtwin calibrate` always wrote) stays usable; one in pixels is refused
because its convention is unknown.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from softtwin.model.runtime import ModelLoadError

KINDS = ("markers", "pose")
MARKER_UNITS = ("mm", "px")
MARKER_ORDERS = ("base_to_tip", "tip_to_base")
IMAGE_Y = ("down", "up")
POSE_CONVENTIONS = ("bellow_bend_rad", "bone_angle_rad")
PREFIX = "softtwin.output."


class ModelOutputsError(ModelLoadError):
    """Model metadata that does not say, or says something unusable, about what the outputs are."""


@dataclass(frozen=True)
class ModelOutputs:
    kind: str = "markers"
    units: str = "mm"
    marker_order: str = "base_to_tip"
    image_y: str = "down"
    pixels_from: str = ""
    image_size_px: tuple[int, int] | None = None
    pose_convention: str = ""

    def __post_init__(self) -> None:
        if self.kind not in KINDS:
            raise ModelOutputsError(f"output kind must be one of {', '.join(KINDS)}, got {self.kind!r}")
        if self.kind == "markers":
            if self.units not in MARKER_UNITS:
                raise ModelOutputsError(f"marker outputs must be in {' or '.join(MARKER_UNITS)}, got {self.units!r}")
            if self.marker_order not in MARKER_ORDERS:
                raise ModelOutputsError(f"marker order must be {' or '.join(MARKER_ORDERS)}, got {self.marker_order!r}")
            if self.units == "px" and self.image_y not in IMAGE_Y:
                raise ModelOutputsError(f"image y axis must be {' or '.join(IMAGE_Y)}, got {self.image_y!r}")
        elif self.pose_convention not in POSE_CONVENTIONS:
            raise ModelOutputsError(f"pose convention must be one of {', '.join(POSE_CONVENTIONS)}, "
                                    f"got {self.pose_convention!r}")
        if self.image_size_px is not None:
            w, h = self.image_size_px
            if not (isinstance(w, int) and isinstance(h, int) and w > 0 and h > 0):
                raise ModelOutputsError(f"image size must be two positive integers, got {self.image_size_px!r}")

    @property
    def in_pixels(self) -> bool:
        return self.kind == "markers" and self.units == "px"

    def describe(self) -> str:
        if self.kind == "pose":
            return f"pose parameters ({self.pose_convention})"
        if self.units == "mm":
            return f"markers in mm, base frame, {self.marker_order.replace('_', ' ')}"
        size = f" of {self.image_size_px[0]}x{self.image_size_px[1]} images" if self.image_size_px else ""
        return (f"markers in image pixels{size} (y {self.image_y}, {self.marker_order.replace('_', ' ')}), "
                f"from {self.pixels_from or 'an unnamed camera'}")

    def metadata(self) -> dict[str, str]:
        """The metadata keys of this description (strings, for `onnx.helper.set_model_props`)."""
        out = {PREFIX + "kind": self.kind, PREFIX + "units": self.units}
        if self.kind == "markers":
            out[PREFIX + "marker_order"] = self.marker_order
            if self.units == "mm":
                out[PREFIX + "frame"] = "base"
            else:
                out[PREFIX + "image_y"] = self.image_y
                out[PREFIX + "pixels_from"] = self.pixels_from
                if self.image_size_px is not None:
                    out[PREFIX + "image_size_px"] = json.dumps(list(self.image_size_px))
        else:
            out[PREFIX + "pose_convention"] = self.pose_convention
        return out

    @classmethod
    def from_metadata(cls, meta: dict[str, str], where: str = "model") -> "ModelOutputs":
        """Read (and check) the description; `ModelOutputsError` with one line naming `where`."""
        try:
            if PREFIX + "kind" not in meta:
                return cls._legacy(meta, where)
            kind = meta[PREFIX + "kind"]
            if kind == "pose":
                return cls(kind="pose", units=meta.get(PREFIX + "units", "rad"),
                           pose_convention=meta.get(PREFIX + "pose_convention", ""))
            units = meta.get(PREFIX + "units", "")
            if units == "px":
                for key in ("marker_order", "image_y", "pixels_from"):
                    if PREFIX + key not in meta:
                        raise ModelOutputsError(f"a pixel model must say {PREFIX + key} in its metadata")
            size = None
            if PREFIX + "image_size_px" in meta:
                try:
                    size = tuple(json.loads(meta[PREFIX + "image_size_px"]))
                except (TypeError, ValueError):
                    raise ModelOutputsError(f"{PREFIX}image_size_px is not a JSON [width, height]") from None
                if len(size) != 2:
                    raise ModelOutputsError(f"{PREFIX}image_size_px must be [width, height]")
            return cls(kind=kind, units=units, marker_order=meta.get(PREFIX + "marker_order", "base_to_tip"),
                       image_y=meta.get(PREFIX + "image_y", "down"), pixels_from=meta.get(PREFIX + "pixels_from", ""),
                       image_size_px=size)
        except ModelOutputsError as exc:
            raise ModelOutputsError(f"{where}: {exc}") from None

    @classmethod
    def _legacy(cls, meta: dict[str, str], where: str) -> "ModelOutputs":
        if meta.get("softtwin.kind") == "pose":
            return cls(kind="pose", units="rad", pose_convention="bellow_bend_rad")
        units = meta.get("output_units", "")
        if units in ("", "mm"):
            return cls()
        if units == "px":
            raise ModelOutputsError("the model gives pixels but its metadata does not say their convention "
                                    "(image y axis, marker order, camera): re-import it with `softtwin import-matlab`")
        raise ModelOutputsError(f"output units {units!r} are neither mm nor px")


class PixelMarkers:
    """Predicted marker pixels -> base-frame mm on the bending plane, ordered base to tip.

    The same `CameraModel.pixels_to_base_mm` as the footage stage: undistort, cast the ray, cut
    the plane z = 0. `dims` 2 keeps (x, y), 3 adds z = 0. A marker whose ray misses the plane
    comes out NaN (the caller drops the frame)."""

    def __init__(self, outputs: ModelOutputs, camera_model, markers: int, dims: int = 2) -> None:
        if not outputs.in_pixels:
            raise ValueError("PixelMarkers maps pixel models only")
        if dims not in (2, 3):
            raise ValueError("dims must be 2 or 3")
        size = tuple(int(v) for v in camera_model.calibration.image_size)
        if outputs.image_size_px is not None and tuple(outputs.image_size_px) != size:
            raise ModelOutputsError(f"the model's pixels are of {outputs.image_size_px[0]}x{outputs.image_size_px[1]} "
                                    f"images, the camera model is calibrated for {size[0]}x{size[1]}")
        self.camera_model = camera_model
        self.markers = markers
        self.dims = dims
        self._flip_height = size[1] if outputs.image_y == "up" else None
        self._reverse = outputs.marker_order == "tip_to_base"

    def __call__(self, flat_px) -> np.ndarray:
        px = np.asarray(flat_px, dtype=np.float64).reshape(self.markers, 2)
        if self._flip_height is not None:
            px = np.column_stack([px[:, 0], (self._flip_height - 1) - px[:, 1]])
        if self._reverse:
            px = px[::-1]
        mm = self.camera_model.pixels_to_base_mm(px)
        return mm[:, :self.dims].ravel()


def model_outputs_of_file(path: str | Path) -> ModelOutputs | None:
    """What the ONNX model at `path` outputs, read from its metadata alone; None if it cannot be read
    (the stage that loads it reports why)."""
    # lazy: pulls in onnx
    import onnx

    try:
        model = onnx.load(str(path), load_external_data=False)
        return ModelOutputs.from_metadata({p.key: p.value for p in model.metadata_props}, str(path))
    except Exception:   # missing, not ONNX, or metadata refused: the loading stage gives the one-line reason
        return None
