"""Rows of one entity gathered and sent to Rerun as columns (`rr.send_columns`), a chunk at a time.

Per-sample `rr.log` cost about 0.7 ms a message (archetype validation, one chunk per call); a column of a
few hundred rows built straight as Arrow arrays costs about as much as one row did. Each `EntityRows`
keeps the three timelines (``message``, ``message_log_time``, ``message_publish_time``) and one part per
row; `flush` turns them into one chunk. Memory stays bounded: an entity is flushed as soon as it holds
`max_rows` rows or `max_bytes` bytes.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np
import pyarrow as pa
import rerun as rr
from rerun._baseclasses import ComponentColumn

from softtwin.errors import ConfigError

TIMELINES = ("message", "message_log_time", "message_publish_time")


class _Arrow:
    """An Arrow array in the shape `ComponentColumn` wants (anything with `as_arrow_array`)."""

    __slots__ = ("array",)

    def __init__(self, array: pa.Array) -> None:
        self.array = array

    def as_arrow_array(self) -> pa.Array:
        return self.array


def _descriptor(columns) -> object:
    return next(iter(columns)).descriptor


# descriptors and Arrow types taken from the SDK once, so the columns built here are exactly what it builds
_POS3 = _descriptor(rr.Points3D.columns(positions=np.zeros((1, 3))))
_POS2 = _descriptor(rr.Points2D.columns(positions=np.zeros((1, 2))))
_MESH = _descriptor(rr.Mesh3D.columns(vertex_positions=np.zeros((1, 3), dtype=np.float32)))
_STRIP3 = _descriptor(rr.LineStrips3D.columns(strips=[np.zeros((2, 3))]))
_STRIP2 = _descriptor(rr.LineStrips2D.columns(strips=[np.zeros((2, 2))]))
_SCALARS = _descriptor(rr.Scalars.columns(scalars=np.zeros(1)))
_VEC3 = rr.components.Position3DBatch(np.zeros((1, 3))).as_arrow_array().type
_VEC2 = rr.components.Position2DBatch(np.zeros((1, 2))).as_arrow_array().type
_STRIP3_T = rr.components.LineStrip3DBatch([np.zeros((2, 3))]).as_arrow_array().type
_STRIP2_T = rr.components.LineStrip2DBatch([np.zeros((2, 2))]).as_arrow_array().type


def _vectors(flat: np.ndarray, dims: int) -> pa.Array:
    values = pa.array(np.ascontiguousarray(flat, dtype=np.float32).reshape(-1))
    return pa.FixedSizeListArray.from_arrays(values, type=_VEC3 if dims == 3 else _VEC2)


def _lengths(parts: list[np.ndarray]) -> np.ndarray:
    return np.fromiter((len(p) for p in parts), dtype=np.int32, count=len(parts))


def points_columns(parts: list[np.ndarray], dims: int) -> list[ComponentColumn]:
    """Rows of (n_i, dims) points -> one positions column (Points3D / Points2D)."""
    flat = np.concatenate(parts) if parts else np.zeros((0, dims))
    return [ComponentColumn(_POS3 if dims == 3 else _POS2, _Arrow(_vectors(flat, dims)), lengths=_lengths(parts))]


def mesh_columns(parts: list[np.ndarray]) -> list[ComponentColumn]:
    """Rows of (n, 3) float32 vertex positions -> one Mesh3D vertex_positions column."""
    return [ComponentColumn(_MESH, _Arrow(_vectors(np.concatenate(parts), 3)), lengths=_lengths(parts))]


def strips_columns(parts: list[np.ndarray], dims: int) -> list[ComponentColumn]:
    """Rows of (k_i, m_i, dims) arrays (k_i strips of m_i points each) -> one strips column."""
    points = np.concatenate([p.reshape(-1, dims) for p in parts])
    per_strip = np.concatenate([np.full(p.shape[0], p.shape[1], dtype=np.int32) for p in parts])
    offsets = np.zeros(len(per_strip) + 1, dtype=np.int32)
    np.cumsum(per_strip, out=offsets[1:])
    strips = pa.ListArray.from_arrays(pa.array(offsets), _vectors(points, dims),
                                      type=_STRIP3_T if dims == 3 else _STRIP2_T)
    lengths = np.fromiter((p.shape[0] for p in parts), dtype=np.int32, count=len(parts))
    return [ComponentColumn(_STRIP3 if dims == 3 else _STRIP2, _Arrow(strips), lengths=lengths)]


def scalars_columns(parts: list[np.ndarray]) -> list[ComponentColumn]:
    """Rows of 1-D values (one per series) -> one Scalars column."""
    flat = pa.array(np.concatenate(parts).astype(np.float64, copy=False))
    return [ComponentColumn(_SCALARS, _Arrow(flat), lengths=_lengths(parts))]


def image_columns(parts: list[tuple[bytes, str]]) -> list:
    """Rows of (encoded bytes, media type) -> EncodedImage blob and media type columns."""
    return list(rr.EncodedImage.columns(blob=[p[0] for p in parts], media_type=[p[1] for p in parts]))


@dataclass(frozen=True)
class BatchConfig:
    """When an entity's rows go out as a chunk: whichever bound is reached first."""

    max_rows: int = 4096
    max_bytes: int = 8 << 20

    def __post_init__(self) -> None:
        if self.max_rows < 1 or self.max_bytes < 1:
            raise ConfigError("batch bounds must be positive")


class EntityRows:
    """The rows of one entity not yet sent; `build(parts)` makes their component columns."""

    __slots__ = ("path", "build", "seq", "log_ns", "pub_ns", "parts", "nbytes")

    def __init__(self, path: str, build: Callable[[list], list]) -> None:
        self.path = path
        self.build = build
        self.seq: list[int] = []
        self.log_ns: list[int] = []
        self.pub_ns: list[int] = []
        self.parts: list = []
        self.nbytes = 0

    def append(self, seq: int, log_ns: int, pub_ns: int, part, nbytes: int) -> None:
        self.seq.append(seq)
        self.log_ns.append(log_ns)
        self.pub_ns.append(pub_ns)
        self.parts.append(part)
        self.nbytes += nbytes

    def take(self) -> tuple[list, list]:
        """(index columns, component columns) of the rows held, and forget them."""
        def stamps(ns: list[int]) -> np.ndarray:
            return np.asarray(ns, dtype=np.int64).view("datetime64[ns]")

        indexes = [rr.TimeColumn(TIMELINES[0], sequence=np.asarray(self.seq, dtype=np.int64)),
                   rr.TimeColumn(TIMELINES[1], timestamp=stamps(self.log_ns)),
                   rr.TimeColumn(TIMELINES[2], timestamp=stamps(self.pub_ns))]
        columns = self.build(self.parts)
        self.seq, self.log_ns, self.pub_ns, self.parts, self.nbytes = [], [], [], [], 0
        return indexes, columns


class ColumnBatcher:
    """Rows per entity, sent with `rr.send_columns` when an entity's batch is full and on `flush`."""

    def __init__(self, rec: rr.RecordingStream, config: BatchConfig = BatchConfig()) -> None:
        self.rec = rec
        self.config = config
        self._rows: dict[str, EntityRows] = {}
        self.chunks_sent = 0

    def append(self, path: str, build: Callable[[list], list], seq: int, log_ns: int, pub_ns: int, part,
               nbytes: int = 0) -> None:
        rows = self._rows.get(path)
        if rows is None:
            rows = self._rows[path] = EntityRows(path, build)
        rows.append(seq, log_ns, pub_ns, part, nbytes)
        if len(rows.seq) >= self.config.max_rows or rows.nbytes >= self.config.max_bytes:
            self._send(rows)

    def _send(self, rows: EntityRows) -> None:
        if not rows.seq:
            return
        indexes, columns = rows.take()
        rr.send_columns(rows.path, indexes=indexes, columns=columns, recording=self.rec)
        self.chunks_sent += 1

    def flush(self) -> None:
        for rows in self._rows.values():
            self._send(rows)


# ---------------------------------------------------------------------------------------------------------
# Whole blocks of rows, already flat (the file conversion decodes a batch of messages at once): one array per
# component and the number of instances per row, no list of per-row parts.
_BLOB = _descriptor(rr.EncodedImage.columns(blob=[b"\0"], media_type=["image/jpeg"]))
_MEDIA = list(rr.EncodedImage.columns(blob=[b"\0"], media_type=["image/jpeg"]))[1].descriptor
_BLOB_T = rr.components.BlobBatch([b"\0"]).as_arrow_array().type


def points_block(flat: np.ndarray, lengths: np.ndarray, dims: int) -> list[ComponentColumn]:
    """(m, dims) points of n rows, `lengths[i]` points in row i."""
    return [ComponentColumn(_POS3 if dims == 3 else _POS2, _Arrow(_vectors(flat, dims)),
                            lengths=np.asarray(lengths, dtype=np.int32))]


def mesh_block(flat: np.ndarray, lengths: np.ndarray) -> list[ComponentColumn]:
    return [ComponentColumn(_MESH, _Arrow(_vectors(flat, 3)), lengths=np.asarray(lengths, dtype=np.int32))]


def strips_block(flat: np.ndarray, strip_sizes: np.ndarray, strips_per_row: np.ndarray,
                 dims: int) -> list[ComponentColumn]:
    """(m, dims) points cut into strips of `strip_sizes` points, `strips_per_row[i]` strips in row i."""
    offsets = np.zeros(len(strip_sizes) + 1, dtype=np.int32)
    np.cumsum(strip_sizes, out=offsets[1:])
    strips = pa.ListArray.from_arrays(pa.array(offsets), _vectors(flat, dims),
                                      type=_STRIP3_T if dims == 3 else _STRIP2_T)
    return [ComponentColumn(_STRIP3 if dims == 3 else _STRIP2, _Arrow(strips),
                            lengths=np.asarray(strips_per_row, dtype=np.int32))]


def scalars_block(flat: np.ndarray, lengths: np.ndarray) -> list[ComponentColumn]:
    return [ComponentColumn(_SCALARS, _Arrow(pa.array(np.asarray(flat, dtype=np.float64))),
                            lengths=np.asarray(lengths, dtype=np.int32))]


def blob_block(blob: tuple[np.ndarray, np.ndarray], media: list[str]) -> list[ComponentColumn]:
    """One encoded image per row: (their bytes end to end, the size of each) and the media types."""
    values, sizes = blob
    offsets = np.zeros(len(sizes) + 1, dtype=np.int32)
    np.cumsum(sizes, out=offsets[1:])
    arr = pa.ListArray.from_arrays(pa.array(offsets), pa.array(values, type=pa.uint8()), type=_BLOB_T)
    ones = np.ones(len(sizes), dtype=np.int32)
    return [ComponentColumn(_BLOB, _Arrow(arr), lengths=ones),
            ComponentColumn(_MEDIA, _Arrow(pa.array(media, type=pa.string())), lengths=ones)]


def time_columns(index: np.ndarray, log_ns: np.ndarray, pub_ns: np.ndarray) -> list:
    return [rr.TimeColumn(TIMELINES[0], sequence=np.asarray(index, dtype=np.int64)),
            rr.TimeColumn(TIMELINES[1], timestamp=np.asarray(log_ns, dtype=np.int64).view("datetime64[ns]")),
            rr.TimeColumn(TIMELINES[2], timestamp=np.asarray(pub_ns, dtype=np.int64).view("datetime64[ns]"))]
