"""A recording into Rerun a batch of messages at a time: the conversion of `softtwin view FILE --save`.

The same entities, styles, timelines and rules as `softtwin.view.convert.Converter` (which live viewing
feeds one message at a time), but nothing per message in Python: `softtwin.view.mcapscan` reads the file
a chunk at a time (one decompression, payloads per channel), `softtwin.view.cdrbatch` reads a batch of
same-layout payloads as arrays, and each entity's rows go to Rerun as one `rr.send_columns` per batch.
Mesh frames are read in place in the chunk and only those shown are copied (`ConvertConfig`). Batches are
bounded by `BatchConfig` (rows and bytes held over every stream), so memory does not grow with the
recording; the prediction/truth pairs of the error series are matched across batches (by header stamp,
at most `pair_window` unmatched ones kept).
"""

from __future__ import annotations

import ctypes
import sys
from collections import OrderedDict
from dataclasses import dataclass, field
from typing import Callable

import numpy as np
import rerun as rr

from softtwin.keys import REPROCESSED, parse_data_key
from softtwin.msgs import SchemaRegistry, type_from_encoding
from softtwin.view import columns as cols
from softtwin.view.cdrbatch import BatchDecoder, LayoutError, Run
from softtwin.view.mcapscan import ChannelRows, scan
from softtwin.view.rate import MeshBudget

_IN_PLACE = ("mesh", "camera/image")  # read in the chunk's buffer; only what is shown is copied, once


@dataclass
class _Pending:
    """The rows of one topic not yet decoded: payloads end to end, sizes and times."""

    pieces: list = field(default_factory=list)
    sizes: list = field(default_factory=list)
    log_ns: list = field(default_factory=list)
    pub_ns: list = field(default_factory=list)
    index: list = field(default_factory=list)


@dataclass
class _Block:
    """Rows of one output entity gathered during a flush."""

    kind: str
    dims: int = 3
    times: list = field(default_factory=list)    # (index, log, pub) arrays
    values: list = field(default_factory=list)   # flat arrays (points, scalars) or blobs
    lengths: list = field(default_factory=list)  # instances per row (points, scalars), strips per row
    extra: list = field(default_factory=list)    # strip sizes, media types


class _T:
    """The time columns of some rows."""

    __slots__ = ("index", "log", "pub")

    def __init__(self, index: np.ndarray, log: np.ndarray, pub: np.ndarray) -> None:
        self.index, self.log, self.pub = index, log, pub

    def sel(self, i) -> "_T":
        return _T(self.index[i], self.log[i], self.pub[i])

    def __len__(self) -> int:
        return len(self.index)


def _malloc_trim():
    """The C library's `malloc_trim` (glibc), or a no-op elsewhere."""
    if sys.platform.startswith("linux"):
        try:
            trim = ctypes.CDLL("libc.so.6").malloc_trim
            return lambda: trim(0)
        except (OSError, AttributeError):
            pass
    return lambda: None


# After each batch the allocator gives back the pages of what was freed: the batches' buffers (a few MiB, sizes
# varying from batch to batch) left holes in the heap that were kept, and the peak RSS of a conversion crept up
# with the recording's length (about 3 MiB a minute of recording); with this it stays flat.
_trim = _malloc_trim()


def _rot(u: np.ndarray, w: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Rotate vectors v (n, 3) by unit quaternions (u: xyz (n, 3), w (n, 1))."""
    c = np.cross(u, v) + w * v
    return v + 2.0 * np.cross(u, c)


def chain_to_base(pos: np.ndarray, quats: np.ndarray, parents: list[int]) -> np.ndarray:
    """Parent-relative bone heads (n, N, 3) with orientations (n, N, 4, xyzw) -> base frame, all rows at once."""
    world = np.empty_like(pos)
    wq = np.empty_like(quats)
    for i, p in enumerate(parents):  # parents come before children
        if p < 0:
            world[:, i], wq[:, i] = pos[:, i], quats[:, i]
            continue
        u, w = wq[:, p, :3], wq[:, p, 3:]
        world[:, i] = world[:, p] + _rot(u, w, pos[:, i])
        b, bw = quats[:, i, :3], quats[:, i, 3:]
        wq[:, i, :3] = w * b + bw * u + np.cross(u, b)
        wq[:, i, 3] = (w * bw)[:, 0] - np.einsum("ij,ij->i", u, b)
    return world


class FileConverter:
    """Batches of recorded messages into Rerun columns, through a `Converter`'s static helpers and stats."""

    def __init__(self, conv, pair_window: int | None = None) -> None:
        self.conv = conv  # softtwin.view.convert.Converter: styles, labels, series names, stats, config
        self.rec = conv.rec
        self.stats = conv.stats
        self.reg: SchemaRegistry = conv.reg
        self.project = conv.project
        self.batch = conv.config.batch
        self.pair_window = pair_window or (2 * self.batch.max_rows + 1000)
        self._pending: dict[str, _Pending] = {}
        self._held_rows = 0
        self._held_bytes = 0
        self._decoders: dict[str, BatchDecoder] = {}
        self._blocks: dict[str, _Block] = {}
        self._routes: dict[str, tuple | None] = {}
        self._pairs: dict[tuple[str, str], dict[str, OrderedDict]] = {}
        self._bone_pairs: dict[bytes, np.ndarray] = {}
        self._mesh_budget: dict[str, MeshBudget] = {}
        self._mesh_last: dict[str, np.ndarray] = {}
        self._frames: dict[str, _Frames] = {}
        self._blobs: dict[str, _Blobs] = {}
        self._diff: np.ndarray | None = None
        self._handlers: dict[str, Callable] = {
            "sensors/raw": self._sensors, "markers": self._markers, "truth/markers": self._markers,
            "spline": self._spline, "armature": self._armature, "truth/armature": self._armature,
            "footage/markers": self._footage, "footage/markers_mm": self._footage_mm,
            "camera/radius": self._curvature, "truth/radius": self._curvature, "radius": self._curvature,
        }

    # -- routing ---------------------------------------------------------------------------------------
    def route(self, topic: str, encoding: str):
        """(robot, infix, stream, handler, type name) of a topic, or None when the view does not show it
        (counted in `stats.skipped` by the caller's `count_skipped`)."""
        if topic in self._routes:
            return self._routes[topic]
        r = None
        parsed = parse_data_key(topic)
        if parsed is not None:
            robot, stream = parsed
            infix = ""
            if stream.startswith(REPROCESSED + "/"):
                stream, infix = stream[len(REPROCESSED) + 1:], REPROCESSED + "/"
            handler = self._handlers.get(stream)
            if handler is None and stream.startswith("diag/"):
                handler = self._diag
            if stream in _IN_PLACE or stream == "mesh/topology":
                handler = stream
            type_name = type_from_encoding(encoding)
            if handler is not None and type_name is not None:
                r = (robot, infix, stream, handler, type_name)
        self._routes[topic] = r
        return r

    def skip_reason(self, topic: str, encoding: str) -> str:
        parsed = parse_data_key(topic)
        if parsed is None:
            return "not a softtwin key"
        stream = parsed[1]
        if stream.startswith(REPROCESSED + "/"):
            stream = stream[len(REPROCESSED) + 1:]
        if type_from_encoding(encoding) is None and (stream in self._handlers or stream.startswith("diag/")
                                                     or stream in _IN_PLACE or stream == "mesh/topology"):
            return f"not CDR ({encoding})"
        return f"no view for stream {stream}"

    def _decoder(self, type_name: str) -> BatchDecoder:
        d = self._decoders.get(type_name)
        if d is None:
            d = self._decoders[type_name] = BatchDecoder(self.reg.definition(type_name), self.reg.definition)
        return d

    # -- input -----------------------------------------------------------------------------------------
    def add_rows(self, rows: ChannelRows) -> None:
        r = self.route(rows.topic, rows.encoding)
        if r is None:
            return
        n = len(rows.sizes)
        self.stats.messages += n
        if not self.conv._coords_logged:
            self.conv._coords_logged = True
            self.conv._log("/world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        robot, infix, stream, handler, type_name = r
        if handler == "mesh":
            self._mesh_rows(robot, infix, type_name, rows)
        elif handler == "camera/image":
            self._camera_rows(robot, infix, type_name, rows)
        elif handler == "mesh/topology":
            for k in range(n):
                self._topology(robot, infix, type_name, self._nth(rows, k))
        else:
            p = self._pending.get(rows.topic)
            if p is None:
                p = self._pending[rows.topic] = _Pending()
            p.pieces.append(rows.payload)
            p.sizes.extend(rows.sizes)
            p.log_ns.extend(rows.log_ns)
            p.pub_ns.extend(rows.pub_ns)
            p.index.extend(rows.index)
            self._held_rows += n
            self._held_bytes += len(rows.payload)
        if self._held_rows >= self.batch.max_rows or self._held_bytes >= self.batch.max_bytes:
            self.flush(final=False)

    @staticmethod
    def _nth(rows: ChannelRows, k: int) -> bytes:
        if rows.data:
            s = rows.starts[k]
            return bytes(rows.data[s:s + rows.sizes[k]])
        at = sum(rows.sizes[:k])
        return rows.payload[at:at + rows.sizes[k]]

    def flush(self, final: bool = True) -> None:
        """Decode every held row and send the entities' columns: all of them when `final`, else those that
        hold a chunk's worth (`_send_blocks`)."""
        pending, self._pending = self._pending, {}
        self._held_rows = self._held_bytes = 0
        for topic, p in pending.items():
            robot, infix, stream, handler, type_name = self._routes[topic]
            sizes = np.asarray(p.sizes, dtype=np.int64)
            t_all = _T(np.asarray(p.index, dtype=np.int64), np.asarray(p.log_ns, dtype=np.int64),
                       np.asarray(p.pub_ns, dtype=np.int64))
            buf = p.pieces[0] if len(p.pieces) == 1 else b"".join(p.pieces)
            bad = []
            for run in self._decoder(type_name).runs(buf, sizes, bad.append):
                try:
                    handler(robot, infix, stream, run, t_all.sel(run.index))
                except (LayoutError, ValueError, KeyError, IndexError):
                    self._by_row(handler, robot, infix, stream, run, t_all)
            if bad:
                self.stats.skipped[f"undecodable {stream}"] += len(bad)
        for path, frames in self._frames.items():
            if frames.count:
                t, flat, lengths = frames.take()
                self._put(path, "mesh", t, flat, lengths)
        for path, blobs in self._blobs.items():
            if blobs.count:
                t, blob, media = blobs.take()
                self._put(path, "image", t, blob, None, media)
        self._send_blocks(final)
        # wait for Rerun's sink to take what was sent (the arrays are shared, not copied): a sink that fell
        # behind (a loaded machine, a slow disk) would otherwise hold batch after batch
        self.rec.flush()
        _trim()

    def _by_row(self, handler, robot, infix, stream, run: Run, t_all: _T) -> None:
        """A run a handler could not take whole (rows that disagree on a count): row by row."""
        for i in range(run.n):
            one = run.take(i)
            try:
                handler(robot, infix, stream, one, t_all.sel(one.index))
            except (LayoutError, ValueError, KeyError, IndexError):
                self.stats.skipped[f"malformed {stream}"] += 1

    # -- output ----------------------------------------------------------------------------------------
    def _put(self, path: str, kind: str, t: _T, values, lengths, extra=None, dims: int = 3) -> None:
        b = self._blocks.get(path)
        if b is None:
            b = self._blocks[path] = _Block(kind, dims)
        b.times.append(t)
        b.values.append(values)
        b.lengths.append(lengths)
        if extra is not None:
            b.extra.append(extra)
        self.stats.logged[path] += len(t)

    def _send_blocks(self, final: bool = True) -> None:
        """Each entity's rows as one chunk. Before the end, an entity that holds fewer than `max_rows` rows and a
        quarter of `max_bytes` keeps them for the next batch: a slow stream (stage diagnostics at 1 Hz) sent with
        every batch made tens of thousands of chunks an hour, and the .rrd's footer index, which Rerun's file
        sink keeps until the end, grew with them (about 70 MiB an hour)."""
        blocks, self._blocks = self._blocks, {}
        for path, b in blocks.items():
            if not final and sum(len(t) for t in b.times) < self.batch.max_rows and \
                    sum(getattr(v, "nbytes", 0) if not isinstance(v, tuple) else v[0].nbytes
                        for v in b.values) < self.batch.max_bytes // 4:
                self._blocks[path] = b
                continue
            ts = b.times
            index = np.concatenate([t.index for t in ts]) if len(ts) > 1 else ts[0].index
            log = np.concatenate([t.log for t in ts]) if len(ts) > 1 else ts[0].log
            pub = np.concatenate([t.pub for t in ts]) if len(ts) > 1 else ts[0].pub
            if not len(index):
                continue

            def cat(parts):
                return parts[0] if len(parts) == 1 else np.concatenate(parts)

            if b.kind == "points":
                columns = cols.points_block(cat(b.values), cat(b.lengths), b.dims)
            elif b.kind == "mesh":
                columns = cols.mesh_block(cat(b.values), cat(b.lengths))
            elif b.kind == "strips":
                columns = cols.strips_block(cat(b.values), cat(b.extra), cat(b.lengths), b.dims)
            elif b.kind == "scalars":
                columns = cols.scalars_block(cat(b.values), cat(b.lengths))
            elif b.kind == "image":
                blob = b.values[0] if len(b.values) == 1 else (np.concatenate([v[0] for v in b.values]),
                                                                np.concatenate([v[1] for v in b.values]))
                columns = cols.blob_block(blob, [x for v in b.extra for x in v])
            else:  # pragma: no cover
                raise AssertionError(b.kind)
            rr.send_columns(path, indexes=cols.time_columns(index, log, pub), columns=columns, recording=self.rec)

    # -- streams ---------------------------------------------------------------------------------------
    @staticmethod
    def _xyz(run: Run, field_name: str) -> tuple[np.ndarray, int]:
        """(rows, points, 3) float64 and the recorded dims, from a dims + flat positions pair."""
        dims = run.scalar("dims")
        d = int(dims[0]) or 3
        if (dims != dims[0]).any():
            raise ValueError("dims differ between rows")
        flat = run.array(field_name)
        if d not in (2, 3) or flat.shape[1] % d:
            raise ValueError(f"bad point array: {flat.shape[1]} values, dims {d}")
        pts = flat.reshape(run.n, -1, d).astype(np.float64, copy=False)
        if d == 2:
            pts = np.concatenate([pts, np.zeros(pts.shape[:2] + (1,))], axis=2)
        return pts, d

    def _sensors(self, robot, infix, stream, run: Run, t: _T) -> None:
        path = f"/signals/sensors/{robot}" + (f"/{infix[:-1]}" if infix else "")
        values = run.array("values")
        self.conv._series_names(path, run.strings("channel_names"))
        self._put(path, "scalars", t, values.reshape(-1), np.full(run.n, values.shape[1]))

    def _markers(self, robot, infix, stream, run: Run, t: _T) -> None:
        # lazy: at module level it fails a fresh import of this module (a cycle)
        from softtwin.view.convert import MARKER_RADIUS_MM, PREDICTED_COLOR, TRUTH_COLOR

        truth = stream.startswith("truth/")
        pts, _d = self._xyz(run, "positions")
        n, m = pts.shape[:2]
        ids = run.array("ids").astype(np.int64)
        if ids.shape[1] != m:
            ids = np.broadcast_to(np.arange(m), (n, m))
        color = TRUTH_COLOR if truth else PREDICTED_COLOR
        path = f"/world/{robot}/{infix}{stream}"
        radius = MARKER_RADIUS_MM * (0.65 if truth else 1.0)
        self.conv._style(path, lambda: rr.Points3D.from_fields(colors=color, radii=radius, show_labels=truth))
        if truth:
            self.conv._labels(path, map(str, ids[-1].tolist()))
        flat = pts.reshape(-1, 3)
        self._put(path, "points", t, flat, np.full(n, m))
        if self.project is not None and run.string("units") == "mm":
            cpath = f"/camera/{robot}/{infix}{stream}"
            self.conv._style(cpath, lambda: rr.Points2D.from_fields(colors=color, radii=4.0 if truth else 2.5))
            self._put(cpath, "points", t, self.project(flat), np.full(n, m), dims=2)
        stamps = run.scalar("header.stamp.sec").astype(np.int64) * 1_000_000_000 + run.scalar("header.stamp.nanosec")
        self._pair(robot, infix, "truth" if truth else "pred", stamps, ids, pts, t)

    def _pair(self, robot, infix, side, stamps, ids, pts, t: _T) -> None:
        pend = self._pairs.setdefault((robot, infix), {"pred": OrderedDict(), "truth": OrderedDict()})
        mine, other = pend[side], pend["pred" if side == "truth" else "truth"]
        hits, entries = [], []
        for i, s in enumerate(stamps.tolist()):
            e = other.pop(s, None)
            if e is None:  # copies: a view would keep its whole batch alive while it waits for its pair
                mine[s] = (ids[i].copy(), pts[i].copy(), int(t.index[i]), int(t.log[i]), int(t.pub[i]))
            else:
                hits.append(i)
                entries.append(e)
        while len(mine) > self.pair_window:
            mine.popitem(last=False)
        if not hits:
            return
        path = f"/signals/error/{robot}/{infix}markers"
        h = np.asarray(hits)
        shapes = {e[1].shape for e in entries}
        if len(shapes) == 1 and shapes == {pts.shape[1:]}:
            o_ids = np.stack([e[0] for e in entries])
            if np.array_equal(o_ids, ids[h]):
                o_pts = np.stack([e[1] for e in entries])
                d = pts[h] - o_pts
                err = np.sqrt(np.einsum("ijk,ijk->ij", d, d))
                o_log = np.fromiter((e[3] for e in entries), dtype=np.int64, count=len(entries))
                later = o_log > t.log[h]
                tt = _T(np.where(later, [e[2] for e in entries], t.index[h]), np.where(later, o_log, t.log[h]),
                        np.where(later, [e[4] for e in entries], t.pub[h]))
                self.conv._series_names(path, [f"marker {i}" for i in ids[h[0]].tolist()])
                self._put(path, "scalars", tt, err.reshape(-1), np.full(len(h), err.shape[1]))
                return
        for i, e in zip(hits, entries):  # different markers on the two sides: the common ones
            common, ia, ib = np.intersect1d(ids[i], e[0], return_indices=True)
            if not len(common):
                continue
            d = pts[i][ia] - e[1][ib]
            err = np.sqrt(np.einsum("ij,ij->i", d, d))
            later = e[3] > t.log[i]
            tt = _T(np.array([e[2] if later else t.index[i]]), np.array([e[3] if later else t.log[i]]),
                    np.array([e[4] if later else t.pub[i]]))
            self.conv._series_names(path, [f"marker {k}" for k in common.tolist()])
            self._put(path, "scalars", tt, err, np.array([len(err)]))

    def _footage(self, robot, infix, stream, run: Run, t: _T) -> None:
        # lazy: at module level it fails a fresh import of this module (a cycle)
        from softtwin.view.convert import FOOTAGE_COLOR

        dims = run.scalar("dims")
        if run.string("units") != "px" or (dims != 2).any():
            raise ValueError("footage markers must be 2D pixels")
        flat = run.array("positions").astype(np.float64, copy=False)
        pts = flat.reshape(-1, 2)
        path = f"/camera/{robot}/{infix}footage/markers"
        self.conv._style(path, lambda: rr.Points2D.from_fields(colors=FOOTAGE_COLOR, radii=3.0, show_labels=False))
        self._put(path, "points", t, pts, np.full(run.n, flat.shape[1] // 2), dims=2)

    def _footage_mm(self, robot, infix, stream, run: Run, t: _T) -> None:
        # lazy: at module level it fails a fresh import of this module (a cycle)
        from softtwin.view.convert import FOOTAGE_COLOR, MARKER_RADIUS_MM

        pts, _d = self._xyz(run, "positions")
        path = f"/world/{robot}/{infix}footage/markers_mm"
        self.conv._style(path, lambda: rr.Points3D.from_fields(colors=FOOTAGE_COLOR, radii=0.8 * MARKER_RADIUS_MM,
                                                               show_labels=False))
        self._put(path, "points", t, pts.reshape(-1, 3), np.full(run.n, pts.shape[1]))

    def _spline(self, robot, infix, stream, run: Run, t: _T) -> None:
        # lazy: at module level it fails a fresh import of this module (a cycle)
        from softtwin.view.convert import SPLINE_COLOR

        pts, _d = self._xyz(run, "points_mm")
        n, m = pts.shape[:2]
        flat = pts.reshape(-1, 3)
        path = f"/world/{robot}/{infix}spline"
        self.conv._style(path, lambda: rr.LineStrips3D.from_fields(colors=SPLINE_COLOR, radii=0.5))
        self._put(path, "strips", t, flat, np.ones(n), np.full(n, m))
        if self.project is not None:
            cpath = f"/camera/{robot}/{infix}spline"
            self.conv._style(cpath, lambda: rr.LineStrips2D.from_fields(colors=SPLINE_COLOR, radii=1.0))
            self._put(cpath, "strips", t, self.project(flat), np.ones(n), np.full(n, m), dims=2)

    def _armature(self, robot, infix, stream, run: Run, t: _T) -> None:
        # lazy: at module level it fails a fresh import of this module (a cycle)
        from softtwin.view.convert import BONE_COLOR, TRUTH_BONE_COLOR

        parents_all = run.array("parent_indices").astype(np.int64)
        parents = parents_all[0]
        if (parents_all != parents).any():
            raise ValueError("bone tables differ between rows")
        nb = len(parents)
        pos = run.array("positions_mm").astype(np.float64, copy=False)
        if pos.shape[1] != 3 * nb:
            raise ValueError("parent_indices and positions_mm disagree")
        pos = pos.reshape(run.n, nb, 3)
        rel = run.scalar("relative_to_parent")
        if (rel != rel[0]).any():
            raise ValueError("relative_to_parent differs between rows")
        if rel[0]:
            quats = run.array("orientations_xyzw").astype(np.float64, copy=False)
            if quats.shape[1] != 4 * nb:
                raise ValueError("orientations_xyzw and positions_mm disagree")
            plist = parents.tolist()
            if any(p >= i for i, p in enumerate(plist)):
                raise ValueError("a bone's parent must come before it")
            pos = chain_to_base(pos, quats.reshape(run.n, nb, 4), plist)
        truth = stream.startswith("truth/")
        base = f"/world/{robot}/{infix}{stream}"
        color = TRUTH_BONE_COLOR if truth else BONE_COLOR
        key = parents.tobytes()
        pairs = self._bone_pairs.get(key)
        if pairs is None:
            child = np.flatnonzero((parents >= 0) & (parents < nb))
            pairs = self._bone_pairs[key] = np.column_stack([parents[child], child])
        self.conv._style(f"{base}/joints", lambda: rr.Points3D.from_fields(colors=color, radii=1.0,
                                                                           show_labels=False))
        if not truth:
            self.conv._labels(f"{base}/joints", run.strings("bone_names"))
        self._put(f"{base}/joints", "points", t, pos.reshape(-1, 3), np.full(run.n, nb))
        self.conv._style(f"{base}/bones", lambda: rr.LineStrips3D.from_fields(colors=color, radii=0.6))
        segs = pos[:, pairs]  # (rows, bones, 2, 3)
        self._put(f"{base}/bones", "strips", t, segs.reshape(-1, 3), np.full(run.n, len(pairs)),
                  np.full(run.n * len(pairs), 2))

    def _curvature(self, robot, infix, stream, run: Run, t: _T) -> None:
        # lazy: at module level it fails a fresh import of this module (a cycle)
        from softtwin.view.convert import CURVATURE_OK, CURVATURE_STRAIGHT

        status = run.scalar("status")
        ok = (status == CURVATURE_OK) | (status == CURVATURE_STRAIGHT)
        for s in status[~ok].tolist():
            self.stats.skipped[f"{stream}: no fit (status {s})"] += 1
        if not ok.any():
            return
        source = {"camera/radius": "camera", "truth/radius": "truth", "radius": "model"}[stream]
        path = f"/signals/curvature/{robot}/{infix}{source}"
        self.conv._series_names(path, [f"{infix}{source} curvature (1/m)"])
        k = 1000.0 * run.scalar("curvature_per_mm")[ok].astype(np.float64)
        self._put(path, "scalars", t.sel(ok), k, np.ones(int(ok.sum())))

    def _diag(self, robot, infix, stream, run: Run, t: _T) -> None:
        stage = stream[len("diag/"):]
        base = f"/signals/diag/{robot}/{stage}"
        rows = [(f"{base}/{name}", name, np.column_stack([run.scalar(k).astype(np.float64) for k in keys]))
                for name, keys in (("step_time_us", ("step_time_p50_us", "step_time_p99_us")),
                                   ("latency_us", ("latency_p50_us", "latency_p99_us")))]
        for path, name, values in rows:
            self.conv._series_names(path, [f"{stage} {name[:-3]} p50", f"{stage} {name[:-3]} p99"])
            self._put(path, "scalars", t, values.reshape(-1), np.full(run.n, 2))

    # -- mesh: read in place, only the frames shown are copied -----------------------------------------
    def _topology(self, robot, infix, type_name, payload: bytes) -> None:
        try:
            self.conv._topology(robot, infix, "mesh/topology", self.reg.decode(type_name, payload))
        except Exception:
            self.stats.skipped["undecodable mesh/topology"] += 1
            return
        self._mesh_last.pop(f"/world/{robot}/{infix}mesh", None)

    def _in_place(self, rows: ChannelRows):
        """(uint8 view of the payload bytes, start of each payload) of rows read in place (or copied)."""
        if rows.data:
            return np.frombuffer(rows.data, dtype=np.uint8), rows.starts
        starts = np.zeros(len(rows.sizes), dtype=np.int64)
        np.cumsum(rows.sizes[:-1], out=starts[1:])
        return np.frombuffer(rows.payload, dtype=np.uint8), starts.tolist()

    def _mesh_rows(self, robot, infix, type_name, rows: ChannelRows) -> None:
        cfg = self.conv.config
        path = f"/world/{robot}/{infix}mesh"
        dec = self._decoder(type_name)
        u8, starts = self._in_place(rows)
        budget = self._mesh_budget.get(path)
        if budget is None and cfg.mesh_hz is not None:
            budget = self._mesh_budget[path] = MeshBudget(cfg.mesh_hz)
        last = self._mesh_last.get(path)
        tol = cfg.mesh_tolerance_mm
        for k, size in enumerate(rows.sizes):
            if budget is not None and not budget.take(rows.log_ns[k]):
                self.stats.skipped["mesh frames above the viewer rate"] += 1
                continue
            start = starts[k]
            try:
                lay = dec._layout(u8, start, size)
                _kind, off, count, dt = lay.spans["positions_mm"]
                if count % 3 or dt != np.float32:
                    raise LayoutError("positions_mm is not float32 triples")
            except (LayoutError, KeyError):
                self.stats.skipped["undecodable mesh"] += 1
                continue
            frames = self._frames.get(path)
            if frames is None or frames.width != count:
                if frames is not None and frames.count:
                    t, flat, lengths = frames.take()
                    self._put(path, "mesh", t, flat, lengths)
                frames = self._frames[path] = _Frames(count, self.batch.max_bytes)
            cur = frames.slot()  # the frame is copied once, into the block sent to Rerun (aligned there)
            cur[:] = u8[start + off:start + off + 4 * count].view(np.float32)
            if tol > 0 and last is not None and last.shape == cur.shape:
                d = self._diff
                if d is None or d.shape != cur.shape:
                    d = self._diff = np.empty_like(cur)
                np.subtract(cur, last, out=d)
                np.abs(d, out=d)
                if float(d.max()) <= tol:
                    self.stats.skipped["mesh frames without a visible change"] += 1
                    continue
            last = cur
            frames.commit(rows.index[k], rows.log_ns[k], rows.pub_ns[k])
            self._held_rows += 1
            self._held_bytes += 4 * count
            if frames.full:
                t, flat, lengths = frames.take()
                self._put(path, "mesh", t, flat, lengths)
        if last is not None:
            self._mesh_last[path] = last

    def _camera_rows(self, robot, infix, type_name, rows: ChannelRows) -> None:
        """Encoded frames: the image bytes copied once, straight from the chunk into the blob column."""
        path = f"/camera/{robot}/{infix}image"
        dec = self._decoder(type_name)
        u8, starts = self._in_place(rows)
        blobs = self._blobs.get(path)
        if blobs is None:
            blobs = self._blobs[path] = _Blobs(self.batch.max_bytes)
        for k, size in enumerate(rows.sizes):
            start = starts[k]
            try:
                lay = dec._layout(u8, start, size)
                _kind, off, count, dt = lay.spans["data"]
                _kind, foff, flen, _dt = lay.spans["format"]
                if dt.itemsize != 1:
                    raise LayoutError("image data is not bytes")
            except (LayoutError, KeyError):
                self.stats.skipped["undecodable camera/image"] += 1
                continue
            fmt = u8[start + foff:start + foff + flen].tobytes().lower()
            media = "image/png" if b"png" in fmt else "image/jpeg"
            if not blobs.fits(count) and blobs.count:
                t, blob, media_list = blobs.take()
                self._put(path, "image", t, blob, None, media_list)
            blobs.add(u8[start + off:start + off + count], media, rows.index[k], rows.log_ns[k], rows.pub_ns[k])
            self._held_rows += 1
            self._held_bytes += count


class _Frames:
    """Mesh frames of one entity for the next chunk sent, in one preallocated float32 block."""

    def __init__(self, width: int, max_bytes: int) -> None:
        self.width = width
        self.cap = max(1, max_bytes // (4 * width))
        self._new()

    def _new(self) -> None:
        self.block = np.empty((self.cap, self.width), dtype=np.float32)
        self.count = 0
        self.times: list[tuple[int, int, int]] = []

    @property
    def full(self) -> bool:
        return self.count >= self.cap

    def slot(self) -> np.ndarray:
        return self.block[self.count]

    def commit(self, index: int, log_ns: int, pub_ns: int) -> None:
        self.count += 1
        self.times.append((index, log_ns, pub_ns))

    def take(self) -> tuple[_T, np.ndarray, np.ndarray]:
        tt = np.asarray(self.times, dtype=np.int64).reshape(-1, 3)
        out = (_T(tt[:, 0], tt[:, 1], tt[:, 2]), self.block[:self.count].reshape(-1, 3),
               np.full(self.count, self.width // 3))
        self._new()
        return out


class _Blobs:
    """Encoded images of one entity for the next chunk sent: their bytes end to end in one buffer."""

    def __init__(self, max_bytes: int) -> None:
        self.max_bytes = max_bytes
        self._new(max_bytes)

    def _new(self, capacity: int) -> None:
        self.buf = np.empty(capacity, dtype=np.uint8)
        self.used = 0
        self.sizes: list[int] = []
        self.media: list[str] = []
        self.times: list[tuple[int, int, int]] = []

    @property
    def count(self) -> int:
        return len(self.sizes)

    def fits(self, n: int) -> bool:
        return self.used + n <= len(self.buf)

    def add(self, data: np.ndarray, media: str, index: int, log_ns: int, pub_ns: int) -> None:
        n = len(data)
        if not self.fits(n):  # a single image larger than the batch: a buffer of its own
            self._new(max(self.max_bytes, n))
        self.buf[self.used:self.used + n] = data
        self.used += n
        self.sizes.append(n)
        self.media.append(media)
        self.times.append((index, log_ns, pub_ns))

    def take(self) -> tuple[_T, tuple[np.ndarray, np.ndarray], list[str]]:
        tt = np.asarray(self.times, dtype=np.int64).reshape(-1, 3)
        out = (_T(tt[:, 0], tt[:, 1], tt[:, 2]), (self.buf[:self.used], np.asarray(self.sizes)), self.media)
        self._new(self.max_bytes)
        return out


def convert_chunked(timeline, conv, *, on_chunk: Callable[[int], None] = lambda _n: None) -> None:
    """Every accepted message of a chunked `timeline` through `FileConverter` on `conv` (a `Converter`)."""
    fc = FileConverter(conv)
    wanted, views = set(), set()
    accepted = set(timeline.topics())
    for f in timeline.files:
        counts = f.summary.statistics.channel_message_counts
        for cid, ch in f.channels.items():
            if ch.companion or ch.topic not in accepted:
                continue
            r = fc.route(ch.topic, ch.encoding)
            if r is None:
                conv.stats.skipped[fc.skip_reason(ch.topic, ch.encoding)] += counts.get(cid, 0)
                continue
            wanted.add(ch.topic)
            if r[3] in _IN_PLACE:
                views.add(ch.topic)
    for n, rows in scan(timeline, wanted, frozenset(views)):
        for r in rows:
            fc.add_rows(r)
        on_chunk(n)
    fc.flush()
