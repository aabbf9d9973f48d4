"""`softtwin camera ...`: `calibrate` (intrinsics), `model` (pixels -> base-frame mm), `stream`
(frames of a device or a video file on the bus) and `virtual-views` (the virtual rig's photographs
of the boards, for the first two as a lab would run them)."""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from softtwin import keys
from softtwin.bus.publisher import StreamPublisher
from softtwin.bus.session import BusConfigError, open_session
from softtwin.camera import capture
from softtwin.camera.calibration import BoardSpec, CalibrationError, CameraCalibration, calibrate_images
from softtwin.camera.model import CameraModel
from softtwin.cli.bus_args import add_bus_arguments, bus_config_from_args
from softtwin.cli.common import stop_event_on_signals
from softtwin.ids import InvalidRobotIdError, validate_robot_id
from softtwin.msgs import SchemaRegistry, header


def _positive_float(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not v > 0 or v != v or v == float("inf"):
        raise argparse.ArgumentTypeError(f"must be a positive number: {text!r}")
    return v


def add_arguments(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="camera_command", metavar="SUBCOMMAND")
    sub.required = True
    cal = sub.add_parser(
        "calibrate", help="intrinsics and distortion from checkerboard images (OpenCV), with reprojection error",
        description="Estimate camera intrinsics and distortion from checkerboard images (OpenCV calibrateCamera; "
                    "2 radial coefficients by default) and report the reprojection error per image and overall.")
    cal.add_argument("images", nargs="+", metavar="IMAGE",
                     help="checkerboard images (all the same size) or directories of them")
    cal.add_argument("--board", default="8x6", help="inner corners COLSxROWS (default 8x6)")
    cal.add_argument("--square-mm", type=_positive_float, default=30.0, help="square size in mm (default 30)")
    cal.add_argument("--radial", type=int, choices=(2, 3), default=2,
                     help="radial distortion coefficients to estimate (default 2: k3 fixed at 0)")
    cal.add_argument("--tangential", action="store_true", help="also estimate tangential distortion p1, p2")
    cal.add_argument("-o", "--output", metavar="CALIB.json", help="write the calibration as JSON")
    cal.add_argument("--json", action="store_true", help="print the calibration as JSON instead of a table")
    cal.set_defaults(camera_run=run_calibrate)
    _add_model_parser(sub)
    _add_stream_parser(sub)
    _add_views_parser(sub)


def _add_views_parser(sub) -> None:
    vv = sub.add_parser(
        "virtual-views", help="the virtual camera's photographs of the calibration board and the plane board",
        description="Render what a lab photographs to model its camera, with the virtual camera's true intrinsics "
                    "and pose, lens blur, sensor noise and JPEG: views of the 8x6 / 30 mm calibration board, and an "
                    "8x6 / 12 mm board laid in the bending plane. Prints the `camera calibrate` and `camera model` "
                    "commands that turn them into a camera model.")
    vv.add_argument("output", type=Path, metavar="DIR", help="folder for board_NN.png and plane.png")
    vv.add_argument("--views", type=int, default=12, help="calibration board views (default 12)")
    vv.add_argument("--seed", type=int, default=0, help="seed of the board poses and the noise (default 0)")
    vv.set_defaults(camera_run=run_views)


def _add_model_parser(sub) -> None:
    mod = sub.add_parser(
        "model", help="camera model (calibration + pose of the bending plane) for footage markers in mm",
        description="Write a camera model JSON (softtwin.camera.model) for `softtwin stage footage --camera-model`: "
                    "the virtual camera's (--sim), or a calibration plus one image of a checkerboard laid in the "
                    "actuator's bending plane, with the base frame's place on the board.")
    src = mod.add_mutually_exclusive_group(required=True)
    src.add_argument("--sim", action="store_true", help="the virtual actuator's camera (exact)")
    src.add_argument("--calibration", metavar="CALIB.json", help="from `softtwin camera calibrate -o`")
    mod.add_argument("--board-image", metavar="IMAGE", help="the board in the bending plane, seen by this camera")
    mod.add_argument("--board", default="8x6", help="inner corners COLSxROWS (default 8x6)")
    mod.add_argument("--square-mm", type=_positive_float, default=30.0, help="square size in mm (default 30)")
    mod.add_argument("--base-in-board", default="0,0,0", metavar="X_MM,Y_MM,ANGLE_RAD",
                     help="the base frame's origin on the board and its x axis angle (default 0,0,0)")
    mod.add_argument("--face-up", action="store_true",
                     help="the base's z axis points at the camera (the board is seen from the side the actuator "
                          "bends towards the viewer): base y and z are the board's -y and -z")
    mod.add_argument("-o", "--output", metavar="MODEL.json", required=True)
    mod.set_defaults(camera_run=run_model)


def _add_stream_parser(sub) -> None:
    st = sub.add_parser(
        "stream", help="frames of a camera device or a video file on camera/image (JPEG, capture times)",
        description="Publish camera frames as sensor_msgs/CompressedImage JPEG on softtwin/<robot>/camera/image, "
                    "stamped with their capture time: a device at grab (corrected by the driver's timestamp), a "
                    "video file at --start-ns plus the frame's time in the container. JPEG sources are passed "
                    "through, others re-encoded. Prints a JSON summary at the end.")
    src = st.add_mutually_exclusive_group(required=True)
    src.add_argument("--device", type=int, metavar="N", help="camera device index (/dev/videoN)")
    src.add_argument("--video", metavar="FILE", help="a video file (e.g. MJPG .avi, .mp4)")
    st.add_argument("--robot", default="f1", help="robot id (default f1, the bellows finger's)")
    st.add_argument("--fps", type=_positive_float, default=None, metavar="HZ",
                    help="device: rate asked of the driver; video: frame k at k/HZ instead of the container's times")
    st.add_argument("--width", type=int, default=None, help="device: frame width to ask for")
    st.add_argument("--height", type=int, default=None, help="device: frame height to ask for")
    st.add_argument("--realtime", action="store_true", help="video: publish at the video's pace (default: as fast "
                    "as possible)")
    st.add_argument("--start-ns", type=int, default=None, metavar="NS",
                    help="video: capture time of the first frame, CLOCK_REALTIME ns (default: now)")
    st.add_argument("--quality", type=int, default=90, help="JPEG quality when re-encoding (default 90)")
    st.add_argument("--duration", type=_positive_float, default=None, metavar="S", help="stop after S seconds")
    st.add_argument("--max-frames", type=int, default=None, metavar="N", help="stop after N frames")
    st.add_argument("--wait-subscriber", type=float, default=0.0, metavar="S",
                    help="wait up to S seconds for a subscriber of camera/image before the first frame (default 0)")
    add_bus_arguments(st)
    st.set_defaults(camera_run=run_stream)


IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff")


def expand_images(paths) -> list[str]:
    """Paths as given, with each directory replaced by the image files in it (sorted by name)."""
    out: list[str] = []
    for p in paths:
        d = Path(p)
        if d.is_dir():
            files = sorted(str(f) for f in d.iterdir() if f.is_file() and f.suffix.lower() in IMAGE_SUFFIXES)
            if not files:
                raise CalibrationError(f"{d}: directory holds no images")
            out.extend(files)
        else:
            out.append(str(p))
    return out


def run(args: argparse.Namespace) -> int:
    return args.camera_run(args)


def _fail(message: str) -> int:
    print(f"softtwin: error: {message}", file=sys.stderr)
    return 2


def run_calibrate(args: argparse.Namespace) -> int:
    # lazy: pulls in cv2
    import cv2

    try:
        board = BoardSpec.parse(args.board, args.square_mm)
        flags = 0
        if args.radial == 2:
            flags |= cv2.CALIB_FIX_K3
        if not args.tangential:
            flags |= cv2.CALIB_ZERO_TANGENT_DIST
        images = expand_images(args.images)
        result = calibrate_images(images, board, flags=flags)
        calib = result.calibration
        if args.output:
            try:
                calib.save(args.output)
            except OSError as e:
                return _fail(f"{args.output}: cannot write ({e.strerror or e})")
    except CalibrationError as e:
        return _fail(str(e))
    if args.json:
        print(json.dumps({**calib.to_dict(), "not_found": list(result.not_found)}, indent=2))
        return 0
    width = max(len(n) for n in (*calib.images, *result.not_found, "image"))
    print(f"{'image':<{width}}  rms_px")
    for name, err in zip(calib.images, calib.per_image_rms_px):
        print(f"{name:<{width}}  {err:.3f}")
    for name in result.not_found:
        print(f"{name:<{width}}  board not found")
    k1, k2, p1, p2, k3 = calib.dist_coeffs[:5]
    print(f"used {len(calib.images)} of {len(images)} images ({board.cols}x{board.rows} inner corners, "
          f"{board.square_mm:g} mm squares), image size {calib.image_size[0]}x{calib.image_size[1]}")
    print(f"fx={calib.fx:.2f} fy={calib.fy:.2f} cx={calib.cx:.2f} cy={calib.cy:.2f}")
    print(f"k1={k1:.5f} k2={k2:.5f} p1={p1:.5f} p2={p2:.5f} k3={k3:.5f}")
    print(f"overall RMS reprojection error: {calib.rms_px:.3f} px")
    if result.not_found:
        print(f"board not found in {len(result.not_found)} image(s): {', '.join(result.not_found)}")
    if args.output:
        print(f"wrote {args.output}")
    return 0


def run_model(args: argparse.Namespace) -> int:
    try:
        if args.sim:
            model = CameraModel.for_sim()
        else:
            if not args.board_image:
                return _fail("--calibration needs --board-image (the board laid in the bending plane)")
            try:
                base = tuple(float(v) for v in args.base_in_board.split(","))
                if len(base) != 3:
                    raise ValueError
            except ValueError:
                return _fail(f"--base-in-board must be X_MM,Y_MM,ANGLE_RAD, got {args.base_in_board!r}")
            model = CameraModel.from_board(CameraCalibration.load(args.calibration), args.board_image,
                                           BoardSpec.parse(args.board, args.square_mm), base, face_up=args.face_up)
        model.save(args.output)
    except CalibrationError as e:
        return _fail(str(e))
    except OSError as e:
        return _fail(f"{args.output}: cannot write ({e.strerror or e})")
    c = model.camera_centre_mm
    print(f"camera model ({model.origin}): camera centre at ({c[0]:.1f}, {c[1]:.1f}, {c[2]:.1f}) mm in the base "
          f"frame; wrote {args.output}")
    return 0


def run_views(args: argparse.Namespace) -> int:
    # lazy: pulls in cv2
    from softtwin.camera.lab import LabConfig, base_in_board, write_views

    if args.views < 3:
        return _fail("--views must be at least 3 (a calibration needs several poses of the board)")
    config = LabConfig(views=args.views, seed=args.seed)
    try:
        boards, plane = write_views(args.output, config)
    except OSError as e:
        return _fail(str(e))
    b, pb = config.board, config.plane_board
    x, y, a = base_in_board(config)
    out = args.output
    print(f"wrote {len(boards)} calibration board views and {plane.name} to {out}; then, as with a real camera:")
    print(f"  softtwin camera calibrate {out}/board_*.png --board {b.cols}x{b.rows} --square-mm {b.square_mm:g} "
          f"-o {out}/calibration.json")
    print(f"  softtwin camera model --calibration {out}/calibration.json --board-image {plane} --board "
          f"{pb.cols}x{pb.rows} --square-mm {pb.square_mm:g} --base-in-board={x:g},{y:g},{a:g} --face-up "
          f"-o {out}/camera-model.json")
    return 0


def run_stream(args: argparse.Namespace) -> int:
    if not 1 <= args.quality <= 100:
        return _fail(f"--quality must be 1..100, got {args.quality}")
    if args.max_frames is not None and args.max_frames < 1:
        return _fail("--max-frames must be at least 1")
    if args.start_ns is not None and args.start_ns < 0:
        return _fail("--start-ns must be a CLOCK_REALTIME time in ns (>= 0)")
    for name in ("width", "height"):
        if getattr(args, name) is not None and getattr(args, name) < 1:
            return _fail(f"--{name} must be a positive number of pixels")
    capture.quiet_video_logs()
    try:
        robot = validate_robot_id(args.robot)
        bus = bus_config_from_args(args)
        if args.device is not None:
            cap = capture.open_device(args.device, args.width, args.height, args.fps)
            what = f"device {args.device}"
        else:
            cap, raw = capture.open_video(args.video)
            what = f"{args.video} ({'JPEG passed through' if raw else 'decoded, re-encoded as JPEG'})"
    except (capture.CaptureError, InvalidRobotIdError, BusConfigError) as e:
        return _fail(str(e))
    stop = stop_event_on_signals()
    stats = capture.CaptureStats()
    deadline = None if args.duration is None else time.monotonic() + args.duration
    if args.device is not None:
        frames = capture.device_frames(cap, stats, args.quality, should_stop=stop.is_set)
    else:
        start_ns = args.start_ns if args.start_ns is not None else time.time_ns()
        frames = capture.video_frames(cap, start_ns, stats, fps=args.fps, quality=args.quality)
        if args.realtime:
            frames = capture.paced(frames)
    try:
        session = open_session(bus)
    except BusConfigError as e:
        cap.release()
        return _fail(str(e))
    stream = keys.stream("camera/image")
    key = keys.data_key(robot, "camera/image")
    pub = StreamPublisher(session, key, stream.type_name, SchemaRegistry.default())
    print(f"streaming {what} on {key}; Ctrl-C to stop", file=sys.stderr)
    wait_until = time.monotonic() + max(0.0, args.wait_subscriber)
    while args.wait_subscriber > 0 and not pub.matched and time.monotonic() < wait_until and not stop.is_set():
        time.sleep(0.01)
    if args.wait_subscriber > 0 and not pub.matched:
        print(f"softtwin: warning: no subscriber of {key} after {args.wait_subscriber:g} s; publishing anyway",
              file=sys.stderr)
    published = 0
    t0 = time.monotonic()
    first_ns = last_ns = None
    try:
        for frame in frames:
            pub.put({"header": header(frame.t_ns, "camera"), "format": "jpeg", "data": frame.jpeg})
            published += 1
            first_ns = frame.t_ns if first_ns is None else first_ns
            last_ns = frame.t_ns
            if stop.is_set() or (deadline is not None and time.monotonic() >= deadline) or \
                    (args.max_frames is not None and published >= args.max_frames):
                break
    finally:
        frames.close()
        cap.release()
        pub.close()
        session.close()
    summary = {"source": f"device:{args.device}" if args.device is not None else f"video:{args.video}",
               "key": key, "published": published, **stats.as_dict(), "wall_s": round(time.monotonic() - t0, 3),
               "first_stamp_ns": first_ns, "last_stamp_ns": last_ns}
    ended = ""
    if stats.ended_early:
        ended = f"; the video ended early: {stats.frames + stats.corrupt} of {stats.expected} announced frames"
    elif args.device is not None and not stop.is_set() and deadline is None and args.max_frames is None:
        ended = "; the device stopped giving frames"
    print(f"published {published} frames ({stats.corrupt} corrupt skipped, {stats.reencoded} re-encoded){ended}",
          file=sys.stderr)
    print(json.dumps(summary))
    return 0
