"""Models in pixels: the output convention in the ONNX metadata, the refusals, and pixels -> base-frame mm.

A synthetic camera gives the exact mapping (a network whose outputs are known pixels of known
base-frame points); the real 2018 data gives the imported network in mm through a camera model
calibrated from its 14 images, with the bending plane from one of them.
"""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import onnx
import pytest
from model_helpers import FIXTURE_JSON

from softtwin import msgs
from softtwin.bus.ports import free_port
from softtwin.camera.calibration import CameraCalibration
from softtwin.camera.model import CameraModel
from softtwin.cli.main import main
from softtwin.model.ffnn_stage import FfnnConfig, FfnnCore
from softtwin.model.matlab_import import load_matlab_json
from softtwin.model.network import MinMaxScaling, MlpNetwork
from softtwin.model.onnx_export import export_onnx, model_metadata
from softtwin.model.outputs import ModelOutputs, ModelOutputsError, PixelMarkers
from softtwin.model.runtime import ModelLoadError
from softtwin.profiles.profile import load_profile

PROFILE = load_profile("bellows-finger")
CHANNELS = tuple(PROFILE.sensors.channel_names)
PIXELS = ModelOutputs(units="px", marker_order="tip_to_base", image_y="down", pixels_from="the synthetic test camera")


def synthetic_camera(distortion=(0.0, 0.0, 0.0, 0.0, 0.0)) -> CameraModel:
    """A 640x480 camera 400 mm in front of the bending plane, looking at it obliquely."""
    k = np.array([[800.0, 0.0, 321.5], [0.0, 790.0, 238.25], [0.0, 0.0, 1.0]])
    cal = CameraCalibration(camera_matrix=k, dist_coeffs=np.asarray(distortion, dtype=np.float64),
                            image_size=(640, 480), rms_px=0.0)
    r = cv2.Rodrigues(np.array([0.25, -0.15, 0.05]))[0]
    return CameraModel(cal, cv2.Rodrigues(r)[0].ravel(), np.array([-50.0, 20.0, 400.0]))


def base_points() -> np.ndarray:
    """6 markers on the bending plane, base to tip (mm), a bent finger."""
    s = np.array(PROFILE.markers.rest_s_mm)
    theta = 0.012 * (s - s[0])
    return np.column_stack([s[0] + 60.0 * np.sin(theta), 60.0 * (1.0 - np.cos(theta))])


def constant_pixel_model(path: Path, pixels_tip_to_base: np.ndarray, outputs: ModelOutputs = PIXELS) -> Path:
    """A real ONNX network whose output is the given pixels for any input (zero output weights)."""
    r = np.asarray(PROFILE.sensors.range_counts, dtype=np.float64)
    px = np.asarray(pixels_tip_to_base, dtype=np.float64).ravel()
    rng = np.random.default_rng(1)
    net = MlpNetwork(MinMaxScaling(r[:, 0], 2.0 / (r[:, 1] - r[:, 0])), rng.normal(0, 0.3, (4, 16)),
                     rng.normal(0, 0.3, 4), np.zeros((12, 4)), np.zeros(12),
                     MinMaxScaling(px - 1.0, np.ones(12)),
                     input_names=CHANNELS, output_names=tuple(f"m{i + 1}.{a}" for i in range(6) for a in "xy"),
                     output_units=outputs.units)
    export_onnx(net, path, metadata=outputs.metadata())
    return path


def frame(values) -> dict:
    return {"header": msgs.header(1_700_000_000_000_000_000, "board0"), "source": "test", "sample_index": 0,
            "channel_names": list(CHANNELS), "units": ["count"] * 16, "values": np.asarray(values, dtype=np.float64)}


def mid_counts() -> np.ndarray:
    return np.asarray(PROFILE.sensors.range_counts, dtype=np.float64).mean(axis=1)


@pytest.mark.parametrize("distortion", [(0.0,) * 5, (-0.12, 0.03, 0.0, 0.0, 0.0)], ids=["pinhole", "distorted"])
def test_pixels_to_base_mm_is_exact_with_a_synthetic_camera(tmp_path, distortion):
    cam = synthetic_camera(distortion)
    truth = base_points()
    px = cam.base_mm_to_pixels(truth)[::-1]           # the network's order: tip first
    model = constant_pixel_model(tmp_path / "px.onnx", px)
    core = FfnnCore(PROFILE, model_path=model, camera_model=cam)
    out = core.step(frame(mid_counts()))
    assert out["units"] == "mm" and out["dims"] == 2 and list(out["ids"]) == list(range(6))
    tol = 1e-9 if not any(distortion) else 1e-6       # OpenCV undistorts iteratively
    np.testing.assert_allclose(out["positions"].reshape(6, 2), truth, rtol=0, atol=tol)


def test_image_y_up_and_base_to_tip_order(tmp_path):
    cam = synthetic_camera()
    truth = base_points()
    px = cam.base_mm_to_pixels(truth)
    flipped = np.column_stack([px[:, 0], 479.0 - px[:, 1]])
    outputs = ModelOutputs(units="px", marker_order="base_to_tip", image_y="up", pixels_from="test")
    core = FfnnCore(PROFILE, model_path=constant_pixel_model(tmp_path / "up.onnx", flipped, outputs), camera_model=cam)
    np.testing.assert_allclose(core.step(frame(mid_counts()))["positions"].reshape(6, 2), truth, atol=1e-9)
    mapper = PixelMarkers(outputs, cam, 6, dims=3)
    got = mapper(flipped.ravel()).reshape(6, 3)
    np.testing.assert_allclose(got[:, :2], truth, atol=1e-9)
    assert np.all(got[:, 2] == 0.0)


def test_a_pixel_off_the_plane_drops_the_frame(tmp_path):
    cam = synthetic_camera()
    c = cam.camera_centre_mm
    axis = cam.rotation.T @ np.array([0.0, 0.0, 1.0])             # the optical axis in the base frame
    away = axis + (abs(axis[2]) + 0.01) * np.array([0.0, 0.0, np.sign(c[2])])   # in front, rising off the plane
    px = cam.base_mm_to_pixels(base_points())[::-1].copy()
    px[0] = cam.base_mm_to_pixels((c + 100.0 * away)[None])[0]
    assert not np.isfinite(cam.pixels_to_base_mm(px[:1])).any()
    core = FfnnCore(PROFILE, model_path=constant_pixel_model(tmp_path / "off.onnx", px), camera_model=cam)
    assert core.step(frame(mid_counts())) is None and core.counters.off_plane == 1


def test_a_pixel_model_without_a_camera_model_is_refused_in_one_line(tmp_path):
    model = constant_pixel_model(tmp_path / "px.onnx", np.zeros((6, 2)) + 100.0)
    with pytest.raises(ModelLoadError) as err:
        FfnnCore(PROFILE, model_path=model)
    text = str(err.value)
    assert "\n" not in text and "--camera-model" in text and "pixels" in text and "synthetic test camera" in text


def _meta(**changes) -> dict:
    meta = PIXELS.metadata()
    for k, v in changes.items():
        key = "softtwin.output." + k
        if v is None:
            meta.pop(key)
        else:
            meta[key] = v
    return meta


@pytest.mark.parametrize("meta, message", [
    (_meta(marker_order=None), "marker_order"),
    (_meta(image_y=None), "image_y"),
    (_meta(pixels_from=None), "pixels_from"),
    (_meta(units="inch"), "mm or px"),
    (_meta(kind="banana"), "kind"),
    (_meta(marker_order="sideways"), "marker order"),
    (_meta(image_y="left"), "y axis"),
    (_meta(image_size_px="640 by 480"), "image_size_px"),
    (_meta(image_size_px="[640]"), "image_size_px"),
    ({"output_units": "px"}, "re-import"),
    ({"output_units": "furlong"}, "neither mm nor px"),
    ({"softtwin.output.kind": "pose"}, "pose convention"),
], ids=["no order", "no y", "no source", "units", "kind", "order", "y", "size text", "size short", "legacy px",
        "legacy units", "pose convention"])
def test_metadata_refusals(meta, message):
    with pytest.raises(ModelOutputsError, match=message) as err:
        ModelOutputs.from_metadata(meta, "m.onnx")
    assert str(err.value).startswith("m.onnx: ") and "\n" not in str(err.value)


def test_metadata_round_trip_and_legacy_mm():
    for o in (PIXELS, ModelOutputs(), ModelOutputs(kind="pose", units="rad", pose_convention="bellow_bend_rad"),
              ModelOutputs(units="px", marker_order="tip_to_base", pixels_from="x", image_size_px=(640, 480))):
        assert ModelOutputs.from_metadata(o.metadata()) == o
    assert ModelOutputs.from_metadata({"output_units": "mm"}) == ModelOutputs()
    assert ModelOutputs.from_metadata({}) == ModelOutputs()


def test_image_size_must_match_the_camera_model(tmp_path):
    outputs = ModelOutputs(units="px", marker_order="tip_to_base", pixels_from="t", image_size_px=(1600, 1200))
    model = constant_pixel_model(tmp_path / "big.onnx", np.zeros((6, 2)) + 50.0, outputs)
    with pytest.raises(ModelLoadError, match="1600x1200 images, the camera model is calibrated for 640x480"):
        FfnnCore(PROFILE, model_path=model, camera_model=synthetic_camera())


def test_import_matlab_writes_the_convention(tmp_path, capsys):
    out = tmp_path / "ref.onnx"
    assert main(["import-matlab", str(FIXTURE_JSON), "-o", str(out)]) == 0
    meta = model_metadata(onnx.load(out))
    assert meta["softtwin.output.units"] == "px" and meta["softtwin.output.image_y"] == "down"
    assert meta["softtwin.output.marker_order"] == "tip_to_base" and meta["softtwin.output.pixels_from"]
    card = json.loads((tmp_path / "ref.card.json").read_text())
    assert card["outputs"]["softtwin.output.units"] == "px"
    assert "--camera-model" in capsys.readouterr().out
    mm = tmp_path / "mm.onnx"
    assert main(["import-matlab", str(FIXTURE_JSON), "-o", str(mm), "--output-units", "mm",
                 "--marker-order", "base-to-tip"]) == 0
    meta = model_metadata(onnx.load(mm))
    assert meta["softtwin.output.units"] == "mm" and meta["softtwin.output.marker_order"] == "base_to_tip"
    assert "softtwin.output.pixels_from" not in meta


@pytest.mark.parametrize("args, message", [
    (["--image-size", "640by480"], "--image-size"),
    (["--image-size", "0x480"], "--image-size"),
    (["--output-units", "inch"], "invalid choice"),
], ids=["size text", "size zero", "units"])
def test_import_matlab_garbage_options(tmp_path, capsys, args, message):
    with pytest.raises(SystemExit) if "invalid choice" in message else _no_raise():
        code = main(["import-matlab", str(FIXTURE_JSON), "-o", str(tmp_path / "x.onnx"), *args])
        assert code == 2
    err = capsys.readouterr().err.strip()
    assert message in err and not (tmp_path / "x.onnx").exists()


class _no_raise:
    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return False


# ------------------------------------------------------------------ the real 2018 data
def _base_in_board(calibration: Path, board_image: Path, net) -> str:
    """Where the 2018 network puts its base (marker 6) on the board of `board_image`, and the strip's
    direction there: the base frame on the board for `softtwin camera model --base-in-board`."""
    from softtwin.camera.calibration import BoardSpec, find_corners, load_image

    cal = CameraCalibration.load(calibration)
    board = BoardSpec.parse("8x6", 30.0)
    corners = find_corners(load_image(board_image), board)
    _ok, rvec, tvec = cv2.solvePnP(board.object_points().reshape(-1, 1, 3).astype(np.float64),
                                   corners.reshape(-1, 1, 2), cal.camera_matrix, cal.dist_coeffs)
    rot = cv2.Rodrigues(rvec)[0]
    centre = -rot.T @ tvec.ravel()
    r = net.input_scaling.ranges()
    mean_px = net.forward(r.mean(axis=1)[None])[0].reshape(6, 2)[::-1][:2]      # base marker, its neighbour
    und = cv2.undistortPoints(mean_px.reshape(-1, 1, 2), cal.camera_matrix, cal.dist_coeffs).reshape(-1, 2)
    rays = np.column_stack([und, np.ones(2)]) @ rot
    on_board = centre + (-centre[2] / rays[:, 2])[:, None] * rays
    d = on_board[1, :2] - on_board[0, :2]
    d /= np.linalg.norm(d)
    origin = on_board[0, :2] - PROFILE.markers.rest_s_mm[0] * d                   # the base marker sits at s = 15 mm
    return f"{origin[0]:.4f},{origin[1]:.4f},{np.arctan2(d[1], d[0]):.6f}"


@pytest.fixture(scope="module")
def real_2018(shared_2018, tmp_path_factory):
    work = tmp_path_factory.mktemp("real2018")
    cal, cam, ref = work / "cal.json", work / "cam.json", work / "ref.onnx"
    assert main(["camera", "calibrate", str(shared_2018 / "camera-calibration"), "-o", str(cal)]) == 0
    board_image = shared_2018 / "camera-calibration" / "Image4.png"
    net = load_matlab_json(shared_2018 / "ffnn-16-10-12.json")
    assert main(["camera", "model", "--calibration", str(cal), "--board-image", str(board_image),
                 "--base-in-board", _base_in_board(cal, board_image, net), "-o", str(cam)]) == 0
    assert main(["import-matlab", str(shared_2018 / "ffnn-16-10-12.json"), "-o", str(ref)]) == 0
    return {"cal": cal, "cam": cam, "ref": ref, "net": net}


def test_the_2018_network_publishes_mm_base_to_tip_through_the_real_camera(real_2018):
    cam = CameraModel.load(real_2018["cam"])
    core = FfnnCore(PROFILE, model_path=real_2018["ref"], camera_model=cam)
    r = np.asarray(PROFILE.sensors.range_counts, dtype=np.float64)
    counts = np.random.default_rng(0).uniform(r[:, 0], r[:, 1], size=(400, 16))
    outs = [core.step(frame(x)) for x in counts]
    assert all(o is not None for o in outs), core.counters.as_dict()
    mm = np.stack([o["positions"].reshape(6, 2) for o in outs])
    assert all(o["units"] == "mm" and o["header"]["frame_id"] == "base" for o in outs)
    assert np.isfinite(mm).all()
    # the same CameraModel mapping as the footage stage, markers reversed to base -> tip
    px = real_2018["net"].forward(counts).reshape(-1, 6, 2)[:, ::-1]
    ref = np.stack([cam.pixels_to_base_mm(p)[:, :2] for p in px])
    np.testing.assert_allclose(mm, ref, rtol=0, atol=1e-6)
    # base to tip: marker 0 is the fixed base (it barely moves, at its rest place), the rest lie ever further out
    base = mm[:, 0]
    np.testing.assert_allclose(np.median(base, axis=0), [PROFILE.markers.rest_s_mm[0], 0.0], atol=3.0)
    assert np.percentile(np.linalg.norm(base - np.median(base, axis=0), axis=1), 90) < 5.0
    reach = np.linalg.norm(mm - base[:, None], axis=2).mean(axis=0)
    assert np.all(np.diff(reach) > 0), reach
    print(f"2018 network in mm over 400 inputs in range: x {mm[..., 0].min():.1f}..{mm[..., 0].max():.1f}, "
          f"y {mm[..., 1].min():.1f}..{mm[..., 1].max():.1f} mm; mean reach per marker {np.round(reach, 1)}")


def test_the_2018_model_says_where_its_pixels_came_from(real_2018):
    meta = model_metadata(onnx.load(real_2018["ref"]))
    assert "github.com/RensMD/SoftGripper" in meta["softtwin.output.pixels_from"]
    assert "072fbf8" in meta["softtwin.output.pixels_from"]
    with pytest.raises(ModelLoadError, match="--camera-model"):
        FfnnCore(PROFILE, model_path=real_2018["ref"])


def test_reprocess_and_cli_refusals_of_the_2018_pixel_model(real_2018, tmp_path, capsys):
    for cam in (None, tmp_path / "garbage.json"):
        args = ["stage", "ffnn", "--model", str(real_2018["ref"]), "--duration", "0.1", "--no-multicast",
                "--listen", f"tcp/127.0.0.1:{free_port()}"]
        if cam is not None:
            cam.write_text("{not json")
            args += ["--camera-model", str(cam)]
        assert main(args) == 2
        lines = capsys.readouterr().err.strip().splitlines()
        assert len(lines) == 1, lines
        assert ("--camera-model" in lines[0]) if cam is None else ("garbage.json" in lines[0])


def test_config_takes_the_camera_model(real_2018):
    cam = CameraModel.load(real_2018["cam"])
    cfg = FfnnConfig.from_profile(PROFILE, real_2018["ref"], camera_model=cam)
    assert FfnnCore(config=cfg).outputs.in_pixels


@pytest.mark.e2e  # `softtwin run` as its own process, its markers received over Zenoh on loopback
def test_softtwin_run_publishes_the_2018_network_in_mm(real_2018, tmp_path):
    import subprocess
    import threading

    from softtwin.bus.session import BusConfig, open_session
    from st_helpers import bus_flags, softtwin_cmd

    port = free_port()
    reg = msgs.SchemaRegistry.default()
    got: list[dict] = []
    lock = threading.Lock()
    session = open_session(BusConfig(listen=(f"tcp/127.0.0.1:{free_port()}",), connect=(f"tcp/127.0.0.1:{port}",),
                                     multicast=False))

    def on_markers(sample) -> None:
        with lock:
            got.append(reg.decode(msgs.MARKER_SET, sample.payload.to_bytes()))

    sub = session.declare_subscriber("softtwin/f1/markers", on_markers)
    proc = subprocess.Popen(softtwin_cmd("run", "--model", str(real_2018["ref"]), "--camera-model",
                                         str(real_2018["cam"]), "--stages", "ffnn", "--rate", "50", "--duration", "4",
                                         *bus_flags(listen=f"tcp/127.0.0.1:{port}")),
                            cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        out, err = proc.communicate(timeout=120)
    finally:
        sub.undeclare()
        session.close()
    assert proc.returncode == 0, err
    assert json.loads(out.strip().splitlines()[-1])["ffnn"]["out"] > 0
    with lock:
        messages = list(got)
    assert len(messages) > 10, err
    mm = np.stack([np.reshape(m["positions"], (6, 2)) for m in messages])
    assert all(m["units"] == "mm" and m["dims"] == 2 for m in messages) and np.isfinite(mm).all()
    np.testing.assert_allclose(np.median(mm[:, 0], axis=0), [PROFILE.markers.rest_s_mm[0], 0.0], atol=3.0)
    assert np.all(np.diff(np.linalg.norm(mm - mm[:, :1], axis=2).mean(axis=0)) > 0)     # base to tip
