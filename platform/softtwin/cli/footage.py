"""`softtwin footage markers IMAGE... [--json]`: red marker centres of still images, in pixels,
ordered along the strip (leftmost end first unless --start-near X Y)."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path


def add_arguments(p: argparse.ArgumentParser) -> None:
    sub = p.add_subparsers(dest="footage", metavar="ACTION")
    sub.required = True
    m = sub.add_parser("markers", help="extract the red markers of still images (pixels, ordered along the strip)")
    m.add_argument("images", nargs="+", type=Path, metavar="IMAGE")
    m.add_argument("--json", action="store_true", help='print {"IMAGE": {"markers_px": [[x, y], ...]}}')
    m.add_argument("--start-near", nargs=2, type=float, metavar=("X", "Y"), default=None,
                   help="start the order at the strip end nearest this pixel (default: the leftmost end)")
    m.add_argument("--max-markers", type=int, default=None, help="keep at most this many markers")


def run(args: argparse.Namespace) -> int:
    # lazy: pulls in cv2
    import cv2

    # lazy: pulls in cv2
    from softtwin.footage.markers import MarkerConfig, MarkerImageError, extract_markers

    cfg = MarkerConfig(start_hint_px=tuple(args.start_near) if args.start_near else None,
                       max_markers=args.max_markers)
    out: dict[str, dict] = {}
    status = 0
    for path in args.images:
        img = cv2.imread(str(path), cv2.IMREAD_COLOR) if path.is_file() else None
        if img is None:
            why = "no such file" if not path.exists() else "not a readable image"
            print(f"softtwin footage markers: {path}: {why}", file=sys.stderr)
            status = 2
            continue
        try:
            det = extract_markers(img, cfg)
        except MarkerImageError as e:
            print(f"softtwin footage markers: {path}: {e}", file=sys.stderr)
            status = 2
            continue
        out[str(path)] = det.to_json()
        if not args.json:
            pts = " ".join(f"({x:.2f}, {y:.2f})" for x, y in det.markers_px)
            print(f"{path}: {len(det)} markers: {pts}")
    if args.json:
        print(json.dumps(out, indent=1))
    return status
