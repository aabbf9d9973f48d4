"""What to run for one robot (`PipelineConfig`), the typed form of `softtwin run`'s flags.

Below the runner and the rig plug-ins, which both read it; `camera_model_of` resolves its camera
model the same way for every rig.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from softtwin.errors import ConfigError


@dataclass(frozen=True)
class PipelineConfig:
    """What to run for one robot."""

    source: str = "sim"
    model_path: Path | None = None
    mesh_vertices: int = 100_000
    mesh_rate_hz: float = 30.0
    camera_fps: float = 30.0
    seed: int = 0
    rate_hz: float | None = None
    stages: tuple[str, ...] = ("ffnn", "shape", "skin")
    camera_model: object = None
    """For the footage stage: "sim" (the virtual camera), a camera model JSON file, a CameraModel
    (e.g. the one recorded with a replayed session), or None: the
    virtual camera's model with the sim source (and no --camera), else markers in pixels only."""
    camera: str | None = None
    """A real camera instead of the virtual one: "device:N" or "video:FILE" (see CameraSource)."""
    curvature_input: str | None = None
    """Single-chamber robots: the stream the `arc` stage reads, "radius" (the state model's) or
    "camera/radius"; None: "radius" when a model is given, else "camera/radius"."""
    viz_rate_hz: float = 30.0
    """The viz stage's rate (MarkerArray and TF for Foxglove and RViz), in sensor time."""
    unit: int | None = None
    """The virtual actuator's print (`SimConfig.for_unit`; None: the profile's own unit): run a network calibrated
    on one unit against another."""
    camera_blur_px: float = 0.8
    """The virtual camera's lens blur (Gaussian SD, px), as a calibration session's
    (`CalibrationSessionConfig.render_blur_px`): footage markers are found in frames a real lens could give."""

    def __post_init__(self) -> None:
        if not (self.source in ("sim", "none") or self.source.startswith(("serial:", "replay:"))):
            raise ConfigError(f"--source must be sim, serial:PORT or replay:FILE, got {self.source!r}")
        # lazy: softtwin.rigs imports this module
        from softtwin.rigs import ALL_STAGE_NAMES
        from softtwin.rigs.flex import CURVATURE_INPUTS

        unknown = set(self.stages) - set(ALL_STAGE_NAMES)
        if unknown:
            raise ConfigError(f"unknown stage(s) {', '.join(sorted(unknown))}; stages: {', '.join(ALL_STAGE_NAMES)}")
        if self.curvature_input not in (None, *CURVATURE_INPUTS):
            raise ConfigError(f"the arc stage reads {' or '.join(CURVATURE_INPUTS)}, got {self.curvature_input!r}")
        if self.rate_hz is not None and self.rate_hz <= 0:
            raise ConfigError("rate must be positive")
        if self.camera is not None and not self.camera.startswith(("device:", "video:")):
            raise ConfigError(f"--camera must be device:N or video:FILE, got {self.camera!r}")
        if not self.viz_rate_hz > 0:
            raise ConfigError("the viz rate must be positive")
        if not self.camera_blur_px >= 0:
            raise ConfigError("the camera blur must be >= 0 px")


def camera_model_of(config: PipelineConfig):
    """The camera model the footage stage maps pixels to mm with (None: pixels only)."""
    # lazy: pulls in cv2
    from softtwin.camera.model import CameraModel

    if isinstance(config.camera_model, CameraModel):
        return config.camera_model
    if config.camera_model == "sim" or (config.camera_model is None and config.source == "sim"
                                        and config.camera is None):
        return CameraModel.for_sim()
    if config.camera_model is None:
        return None
    return CameraModel.load(config.camera_model)


def given_camera_model(config: PipelineConfig):
    """The camera model given explicitly (a file, "sim" or a CameraModel), None if none was given: a pixel
    model's pixels come from the camera it was trained with, never from a default."""
    # lazy: pulls in cv2
    from softtwin.camera.model import CameraModel

    if config.camera_model is None or isinstance(config.camera_model, CameraModel):
        return config.camera_model
    if config.camera_model == "sim":
        return CameraModel.for_sim()
    return CameraModel.load(config.camera_model)
