"""`softtwin camera ...`: camera sub-commands (`calibrate` for now)."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from softtwin.camera.calibration import BoardSpec, CalibrationError, calibrate_images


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
    cal.add_argument("images", nargs="+", metavar="IMAGE", help="checkerboard images (all the same size) or directories of them")
    cal.add_argument("--board", default="8x6", help="inner corners COLSxROWS (default 8x6)")
    cal.add_argument("--square-mm", type=_positive_float, default=30.0, help="square size in mm (default 30)")
    cal.add_argument("--radial", type=int, choices=(2, 3), default=2,
                     help="radial distortion coefficients to estimate (default 2: k3 fixed at 0)")
    cal.add_argument("--tangential", action="store_true", help="also estimate tangential distortion p1, p2")
    cal.add_argument("-o", "--output", metavar="CALIB.json", help="write the calibration as JSON")
    cal.add_argument("--json", action="store_true", help="print the calibration as JSON instead of a table")
    cal.set_defaults(camera_run=run_calibrate)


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
