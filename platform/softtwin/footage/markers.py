"""Red marker extraction from a camera frame (pure: image in, ordered marker centres out).

Steps of `extract_markers`:

1. Colour segmentation: a red gate in HSV with both hue ranges (red wraps around 0:
   `0..hue_low_max` and `hue_high_min..179`) and minimum saturation and value (refuses dark
   shadows and pale pixels), intersected with thresholds on the red-ness `R - max(G, B)` at
   several levels (`red_levels`, loosest first). Skin and orange print of the 2018 footage
   reach a red-ness of about 70..95, the markers 110..180. The loosest level is segmented on
   the whole frame; the stricter ones only inside its components, so a marker that touches a
   finger (one blob at a loose level) comes apart from it at a stricter one.
2. Morphological opening (speckle) and closing (small gaps) of every mask.
3. Connected components; a blob must pass area (absolute and as a fraction of the frame:
   fingers are refused), bounding-box aspect and fill of its box (a disc fills pi/4; text
   strokes, slivers and merged blobs fill less). Where blobs of several levels overlap, the
   one with the best fill^2 * sqrt(area) is kept.
4. Markers of one strip look alike: the group of blobs compatible with a reference blob (area
   within `area_ratio`, median hue within `hue_tol`, median saturation at least the
   reference's minus `sat_tol`) with the largest total area is kept; everything else (skin
   specks, date-stamp digits, shadowed print) is counted in `rejected`.
5. Sub-pixel centre: intensity-weighted centroid of the red-ness `R - B` over the blob grown by
   about its radius, gated to red hues and to pixels as red as the blob or unsaturated (takes in
   a bead's pale specular highlight and the anti-aliased edge, which weigh in proportionally, but
   not a touching finger; no threshold bias).
6. Ordering along the strip: the minimum spanning tree of the centres; its longest path (the
   diameter) is the chain; off-chain points are inserted where they lengthen it least. The chain
   starts at the end nearest `start_hint_px` when given (e.g. the projected base marker: then the
   order is base to tip), else at the end with the smaller x (the leftmost end; ties: smaller y),
   i.e. "left to right" like the marker file of the 2018 project.

`MarkerTracker` keeps marker ids stable between frames by gated nearest-neighbour assignment
(Hungarian on pixel distances); on its first frame the ids follow the strip order.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field

import cv2
import numpy as np

from softtwin.errors import SofttwinError


class MarkerImageError(SofttwinError, ValueError):
    """An image the marker extraction cannot read as colour (grey, wrong channel count)."""


@dataclass(frozen=True)
class MarkerConfig:
    hue_low_max: int = 12
    """Red hue range 1: 0..hue_low_max (OpenCV hue, 0..179)."""
    hue_high_min: int = 165
    """Red hue range 2: hue_high_min..179 (the wrap)."""
    sat_min: int = 100
    val_min: int = 60
    red_levels: tuple[int, ...] = (50, 80, 110, 140)
    """Thresholds on the red-ness R - max(G, B), loosest first. Skin and orange print of the 2018
    footage reach 70..95, the markers 110..180 (the over-exposed webcam frame: ~115); a marker
    touching a finger merges with it at a loose level and comes apart at a stricter one."""
    min_area_px: int = 12
    max_area_frac: float = 0.004
    """Largest blob as a fraction of the frame area (fingers, large red objects)."""
    max_aspect: float = 2.2
    """Bounding-box long/short side."""
    min_fill: float = 0.35
    """Blob area / bounding-box area (a disc: 0.785; text strokes and slivers are lower)."""
    area_ratio: float = 3.0
    """Markers of one strip look alike: the group of blobs compatible with a reference blob (area
    within this factor, hue within `hue_tol`, saturation at least the reference's minus `sat_tol`)
    with the largest total area wins; the others are refused (skin specks, date-stamp digits)."""
    hue_tol: float = 3.0
    sat_tol: float = 40.0
    open_px: int = 3
    close_px: int = 3
    start_hint_px: tuple[float, float] | None = None
    """If given, the chain starts at the end nearest this pixel (e.g. the base marker)."""
    max_markers: int | None = None
    """If given and more blobs survive, keep the ones nearest the reference area."""


@dataclass
class MarkerDetection:
    markers_px: np.ndarray
    """(n, 2) float64 centres (x right, y down; pixel centres at integers), ordered along the strip."""
    areas_px: np.ndarray
    """(n,) blob areas in pixels, same order."""
    rejected: int = 0
    """Number of red blobs refused as not markers."""
    ids: np.ndarray | None = None
    """Stable ids from a `MarkerTracker` (None from `extract_markers`)."""

    def __len__(self) -> int:
        return len(self.markers_px)

    def to_json(self) -> dict:
        return {"markers_px": [[round(float(x), 3), round(float(y), 3)] for x, y in self.markers_px]}


def _empty(rejected: int = 0) -> MarkerDetection:
    return MarkerDetection(np.zeros((0, 2)), np.zeros(0), rejected)


def _as_bgr(image: np.ndarray) -> np.ndarray:
    img = np.asarray(image)
    if img.ndim == 2 or img.ndim != 3 or img.shape[2] not in (3, 4):
        raise MarkerImageError(f"expected a BGR colour image (H, W, 3), got shape {img.shape}")
    if img.shape[2] == 4:
        img = img[..., :3]
    if img.dtype != np.uint8:
        if np.issubdtype(img.dtype, np.floating) and img.size and float(np.nanmax(img)) <= 1.0:
            img = img * 255.0
        img = np.clip(np.nan_to_num(img), 0, 255).astype(np.uint8)
    return np.ascontiguousarray(img)


def extract_markers(image_bgr: np.ndarray, config: MarkerConfig | None = None) -> MarkerDetection:
    """Ordered red marker centres in `image_bgr` (uint8 BGR). Raises MarkerImageError for non-colour input.

    Only the red-ness (two cheap whole-frame passes) is computed on the whole frame; the HSV gate is
    evaluated at the pixels the loosest red-ness level keeps and HSV crops around the blobs (HSV is per
    pixel, so the result is the same as converting the whole frame, which cost a third of a frame)."""
    cfg = config or MarkerConfig()
    if not cfg.red_levels:
        raise ValueError("MarkerConfig.red_levels must hold at least one level")
    img = _as_bgr(image_bgr)
    h, w = img.shape[:2]
    if h < 3 or w < 3:
        return _empty()
    b, g, r = cv2.split(img)
    redness = cv2.subtract(r, cv2.max(g, b))
    k_open = _ellipse(cfg.open_px) if cfg.open_px > 1 else None
    k_close = _ellipse(cfg.close_px) if cfg.close_px > 1 else None
    max_area = cfg.max_area_frac * h * w
    found = []   # (score, -level index, label image, label, (x, y, w, h, area) in the frame, centre)
    considered = 0

    def clean(mask: np.ndarray) -> np.ndarray:
        if k_open is not None:
            mask = cv2.morphologyEx(mask, cv2.MORPH_OPEN, k_open)
        if k_close is not None:
            mask = cv2.morphologyEx(mask, cv2.MORPH_CLOSE, k_close)
        return mask

    def collect(mask: np.ndarray, li: int, ox: int, oy: int) -> list:
        """Components of `mask` (a crop at ox, oy): candidates appended to `found`; returns the
        boxes (frame coordinates) of every component big enough to look into at stricter levels."""
        nonlocal considered
        n, labels, stats, cents = cv2.connectedComponentsWithStatsWithAlgorithm(mask, 8, cv2.CV_32S, cv2.CCL_BBDT)
        rois = []
        for i in range(1, n):
            x, y, bw, bh, area = stats[i].tolist()
            if area < cfg.min_area_px:
                continue
            considered += 1
            rois.append((x + ox, y + oy, bw, bh, labels, i, x, y))
            if area > max_area or max(bw, bh) > cfg.max_aspect * min(bw, bh) or area < cfg.min_fill * bw * bh:
                continue
            score = (area / (bw * bh)) ** 2 * np.sqrt(area)
            found.append((score, -li, labels[y:y + bh, x:x + bw] == i, (x + ox, y + oy, bw, bh, area),
                          (cents[i][0] + ox, cents[i][1] + oy)))
        return rois

    # loosest level on the whole frame; stricter levels (subsets) only inside its components
    _, loose = cv2.threshold(redness, int(cfg.red_levels[0]) - 1, 255, cv2.THRESH_BINARY)
    rois = []
    for crop, ox, oy in _pieces(clean(_red_gate(img, loose, cfg))):
        rois += collect(crop, 0, ox, oy)
    for x, y, bw, bh, labels, i, lx, ly in rois:
        comp = (labels[ly:ly + bh, lx:lx + bw] == i).astype(np.uint8) * 255
        red_roi = redness[y:y + bh, x:x + bw]
        pending = [(comp, x, y)]
        for li in range(1, len(cfg.red_levels)):
            nxt = []
            for cmask, cx0, cy0 in pending:
                ch, cw = cmask.shape
                r_roi = red_roi[cy0 - y:cy0 - y + ch, cx0 - x:cx0 - x + cw]
                _, m = cv2.threshold(r_roi, int(cfg.red_levels[li]) - 1, 255, cv2.THRESH_BINARY)
                sub = collect(clean(cv2.bitwise_and(m, cmask)), li, cx0, cy0)
                for sx, sy, sbw, sbh, slabels, si, slx, sly in sub:
                    nxt.append(((slabels[sly:sly + sbh, slx:slx + sbw] == si).astype(np.uint8) * 255, sx, sy))
            pending = nxt
            if not pending:
                break
    # overlapping candidates from several levels: the best of compact (fill^2) and large (sqrt area)
    found.sort(key=lambda f: (f[0], f[1]), reverse=True)
    cands: list[tuple[float, float, float, float, float]] = []   # x, y, area, hue, sat
    boxes: list[tuple[int, int, int, int]] = []
    centres_taken: list[tuple[float, float]] = []
    for _, _, sel, (x, y, bw, bh, area), (cx, cy) in found:
        if any(bx <= cx < bx + bww and by <= cy < by + bhh for bx, by, bww, bhh in boxes):
            continue
        if any(x <= ox < x + bw and y <= oy < y + bh for ox, oy in centres_taken):
            continue
        ux, uy, hue, sat = _measure(img, redness, sel, area, x, y, cfg)
        cands.append((ux, uy, float(area), hue, sat))
        boxes.append((x, y, bw, bh))
        centres_taken.append((cx, cy))
    if not cands:
        return _empty(considered)
    c = np.asarray(cands)
    area, hue, sat = c[:, 2], c[:, 3], c[:, 4]
    compat = ((area[None, :] <= cfg.area_ratio * area[:, None]) & (area[None, :] >= area[:, None] / cfg.area_ratio)
              & (np.abs(hue[None, :] - hue[:, None]) <= cfg.hue_tol) & (sat[None, :] >= sat[:, None] - cfg.sat_tol))
    ref = int(np.argmax((compat * area[None, :]).sum(axis=1)))
    keep = np.flatnonzero(compat[ref])
    if cfg.max_markers is not None and len(keep) > cfg.max_markers:
        keep = keep[np.argsort(np.abs(np.log(area[keep] / area[ref])), kind="stable")[:cfg.max_markers]]
    centres = c[keep, :2]
    order = order_along_strip(centres, cfg.start_hint_px)
    return MarkerDetection(centres[order], area[keep][order], rejected=considered - len(keep))


@functools.lru_cache(maxsize=64)
def _ellipse(size_px: int) -> np.ndarray:
    return cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (size_px, size_px))


def _red_gate(img: np.ndarray, loose: np.ndarray, cfg: MarkerConfig) -> np.ndarray:
    """`loose` (0/255) AND the red HSV gate (both hue ranges, minimum saturation and value),
    the gate evaluated only at the pixels `loose` keeps."""
    gated = np.zeros_like(loose)
    found = cv2.findNonZero(loose)
    if found is None:
        return gated
    xy = found.reshape(-1, 2)
    xs, ys = xy[:, 0], xy[:, 1]
    hsv = cv2.cvtColor(img[ys, xs].reshape(-1, 1, 3), cv2.COLOR_BGR2HSV)
    gate = cv2.bitwise_or(cv2.inRange(hsv, (0, cfg.sat_min, cfg.val_min), (cfg.hue_low_max, 255, 255)),
                          cv2.inRange(hsv, (cfg.hue_high_min, cfg.sat_min, cfg.val_min), (179, 255, 255)))
    gated[ys, xs] = gate.ravel()
    return gated


_MAX_PIECES = 64
"""More separate blobs than this (noise): label the whole frame at once instead."""


def _pieces(mask: np.ndarray) -> list[tuple[np.ndarray, int, int]]:
    """Crops (crop, x, y) of `mask` that hold every 8-connected component whole, each in one crop.

    The red mask is sparse: labelling the boxes of its outer contours (merged where they meet, so no
    component is cut and none is in two crops) instead of the whole frame saves most of the labelling."""
    contours, _ = cv2.findContours(mask, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
    if len(contours) > _MAX_PIECES:
        return [(mask, 0, 0)]
    boxes = [[x, y, x + bw, y + bh] for x, y, bw, bh in (cv2.boundingRect(c) for c in contours)]
    changed = True
    while changed:
        changed = False
        kept: list[list[int]] = []
        for a in boxes:
            for o in kept:
                if a[0] < o[2] and o[0] < a[2] and a[1] < o[3] and o[1] < a[3]:
                    o[:] = [min(a[0], o[0]), min(a[1], o[1]), max(a[2], o[2]), max(a[3], o[3])]
                    changed = True
                    break
            else:
                kept.append(a)
        boxes = kept
    boxes.sort(key=lambda bx: (bx[1], bx[0]))
    return [(mask[y0:y1, x0:x1], x0, y0) for x0, y0, x1, y1 in boxes]


def _median(values: np.ndarray) -> float:
    """`np.median` of a 1-D array without its generic reduction machinery (three per blob)."""
    n = len(values)
    k = n // 2
    if n % 2:
        return float(np.partition(values, k)[k])
    part = np.partition(values, (k - 1, k))
    return (float(part[k - 1]) + float(part[k])) / 2.0


def _measure(img: np.ndarray, redness: np.ndarray, sel: np.ndarray, area_px: int, x: int, y: int,
             cfg: MarkerConfig) -> tuple[float, float, float, float]:
    """(centre x, centre y, median hue, median saturation) of the blob `sel` (its mask in its box at
    (x, y), `area_px` pixels). The centre: the centroid of red-ness R - B over the blob grown by about
    its radius. Counted: pixels of red hue that are either about as red as the blob (R - max(G, B) at
    least half the blob's median; refuses a touching finger) or unsaturated (a bead's pale specular
    highlight, refused by the segmentation). Anti-aliased or blurred edges weigh in proportionally, so
    there is no threshold bias. Hue wraps (175 -> -5) for the median."""
    bh, bw = sel.shape
    g = max(2, int(round(1.0 * np.sqrt(area_px / np.pi))))
    x0, y0 = max(x - g, 0), max(y - g, 0)
    x1, y1 = min(x + bw + g, img.shape[1]), min(y + bh + g, img.shape[0])
    hsv_roi = cv2.cvtColor(img[y0:y1, x0:x1], cv2.COLOR_BGR2HSV)
    blob = hsv_roi[y - y0:y - y0 + bh, x - x0:x - x0 + bw][sel]
    blob_hue = blob[:, 0].astype(np.int16)
    blob_hue[blob_hue >= 90] -= 180
    near = np.zeros((y1 - y0, x1 - x0), np.uint8)
    near[y - y0:y - y0 + bh, x - x0:x - x0 + bw] = sel
    near = cv2.dilate(near, _ellipse(2 * g + 1))
    hue = hsv_roi[..., 0]
    red_roi = redness[y0:y1, x0:x1]
    med = _median(redness[y:y + bh, x:x + bw][sel])
    ok = (((hue <= cfg.hue_low_max) | (hue >= cfg.hue_high_min))
          & ((red_roi >= 0.5 * med) | (hsv_roi[..., 1] < cfg.sat_min)))
    roi = img[y0:y1, x0:x1].astype(np.float32)
    red = np.where((near > 0) & ok, roi[..., 2] - roi[..., 0], np.float32(0.0))
    peak = float(red.max()) if red.size else 0.0
    wgt = np.clip(red - 0.05 * peak, 0.0, None)
    s = float(wgt.sum())
    hue_med, sat_med = _median(blob_hue), _median(blob[:, 1])
    if s <= 0:
        return (x + (bw - 1) / 2.0, y + (bh - 1) / 2.0, hue_med, sat_med)
    cols = wgt.sum(axis=0, dtype=np.float64) @ np.arange(x0, x1, dtype=np.float64)
    rows = wgt.sum(axis=1, dtype=np.float64) @ np.arange(y0, y1, dtype=np.float64)
    return (float(cols / s), float(rows / s), hue_med, sat_med)


def order_along_strip(points: np.ndarray, start_hint_px=None) -> np.ndarray:
    """Indices ordering `points` (n, 2) along the chain they form (see the module doc)."""
    p = np.asarray(points, dtype=np.float64)
    n = len(p)
    if n <= 1:
        return np.arange(n)
    d = np.linalg.norm(p[:, None] - p[None], axis=-1)
    # Prim's minimum spanning tree
    in_tree = np.zeros(n, bool)
    in_tree[0] = True
    best = d[0].copy()
    parent = np.zeros(n, np.int64)
    adj: list[list[int]] = [[] for _ in range(n)]
    for _ in range(n - 1):
        cand = np.where(in_tree, np.inf, best)
        j = int(np.argmin(cand))
        adj[j].append(int(parent[j]))
        adj[int(parent[j])].append(j)
        in_tree[j] = True
        closer = d[j] < best
        best = np.where(closer, d[j], best)
        parent = np.where(closer, j, parent)

    def farthest(src: int) -> tuple[int, list[int]]:
        dist = np.full(n, -1.0)
        prev = np.full(n, -1)
        dist[src] = 0.0
        stack = [src]
        while stack:
            u = stack.pop()
            for v in adj[u]:
                if dist[v] < 0:
                    dist[v] = dist[u] + d[u, v]
                    prev[v] = u
                    stack.append(v)
        end = int(np.argmax(dist))
        path = [end]
        while prev[path[-1]] >= 0:
            path.append(int(prev[path[-1]]))
        return end, path[::-1]

    a, _ = farthest(0)
    _, chain = farthest(a)
    rest = [i for i in range(n) if i not in set(chain)]
    for i in rest:  # cheapest insertion of off-chain points
        costs = [d[i, chain[0]]] + [d[chain[k], i] + d[i, chain[k + 1]] - d[chain[k], chain[k + 1]]
                                    for k in range(len(chain) - 1)] + [d[chain[-1], i]]
        k = int(np.argmin(costs))
        chain.insert(k, i)
    first, last = p[chain[0]], p[chain[-1]]
    if start_hint_px is not None:
        hint = np.asarray(start_hint_px, dtype=np.float64)
        flip = np.linalg.norm(last - hint) < np.linalg.norm(first - hint)
    else:
        flip = (last[0], last[1]) < (first[0], first[1])
    return np.asarray(chain[::-1] if flip else chain, dtype=np.int64)


@dataclass
class MarkerTracker:
    """Stable marker ids between frames: gated nearest-neighbour (optimal assignment).

    A detection within `gate_px` of a track keeps its id; others get new ids; tracks unseen for
    more than `max_missed` frames are dropped."""

    gate_px: float = 25.0
    max_missed: int = 5
    _tracks: dict = field(default_factory=dict)   # id -> (position, missed)
    _next_id: int = 0

    def update(self, detection: MarkerDetection) -> MarkerDetection:
        # lazy: pulls in scipy
        from scipy.optimize import linear_sum_assignment

        pts = np.asarray(detection.markers_px, dtype=np.float64).reshape(-1, 2)
        track_ids = list(self._tracks)
        ids = np.full(len(pts), -1, dtype=np.int64)
        if track_ids and len(pts):
            tp = np.array([self._tracks[t][0] for t in track_ids])
            cost = np.linalg.norm(pts[:, None] - tp[None], axis=-1)
            rows, cols = linear_sum_assignment(np.where(cost <= self.gate_px, cost, 1e9))
            for r, c in zip(rows, cols):
                if cost[r, c] <= self.gate_px:
                    ids[r] = track_ids[c]
        seen = set(int(i) for i in ids if i >= 0)
        for t in track_ids:
            if t not in seen:
                pos, missed = self._tracks[t]
                if missed + 1 > self.max_missed:
                    del self._tracks[t]
                else:
                    self._tracks[t] = (pos, missed + 1)
        if not track_ids and len(pts):
            ids[:] = np.arange(len(pts)) + self._next_id   # first frame: ids follow strip order
            self._next_id += len(pts)
        for k in range(len(pts)):
            if ids[k] < 0:
                ids[k] = self._next_id
                self._next_id += 1
            self._tracks[int(ids[k])] = (pts[k], 0)
        return MarkerDetection(detection.markers_px, detection.areas_px, detection.rejected, ids)

    def reset(self) -> None:
        self._tracks.clear()
        self._next_id = 0
