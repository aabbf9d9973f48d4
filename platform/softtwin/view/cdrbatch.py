"""CDR messages of one type decoded many at a time, as numpy views: the file conversion's decoder.

Most streams of a recording repeat one layout message after message (the same frame id, the same number of
markers, bones, channels): the byte offset of every field is then the same in each payload. `layout` walks
one payload with the message definition and notes where each field is and which bytes fix the layout (the
encapsulation header, every length prefix, every string); `runs` cuts a batch of payloads into runs of
equal size, and a run whose layout bytes all equal those of its first payload is read as a (rows, bytes)
array, each field a strided view (`Run.scalar`, `Run.array`), with no per-message Python. A run that does not
share one layout is read payload by payload (a run of one), so the result is the same as decoding each
message, only faster where the layout repeats. Little-endian CDR only (what the recorder and ROS 2 write);
anything else, and a payload that does not parse, raises `LayoutError`.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass
from typing import Callable, Iterator

import numpy as np

from softtwin.msgs.idl import PRIMITIVES, MessageDef

_U32 = struct.Struct("<I")
_CDR_LE = (b"\x00\x01", b"\x00\x03")  # CDR_LE, PL_CDR_LE (the same layout for a final type)
_DTYPES = {"bool": np.dtype("u1"), "byte": np.dtype("u1"), "char": np.dtype("u1"), "uint8": np.dtype("u1"),
           "int8": np.dtype("i1"), "uint16": np.dtype("<u2"), "int16": np.dtype("<i2"), "uint32": np.dtype("<u4"),
           "int32": np.dtype("<i4"), "uint64": np.dtype("<u8"), "int64": np.dtype("<i8"),
           "float32": np.dtype("<f4"), "float64": np.dtype("<f8")}
assert set(_DTYPES) == set(PRIMITIVES)


class LayoutError(ValueError):
    """A payload this decoder does not read (not little-endian CDR, truncated, a nested array)."""


@dataclass(frozen=True)
class Layout:
    """Where the fields of one payload are: name -> (kind, offset, count, dtype); kind is "s" (scalar),
    "a" (array of `count`), "str" (`count` UTF-8 bytes) or "strs" (offset: a tuple of (offset, bytes)).
    `fixed`: byte positions that must be equal for another payload of the same size to share the layout."""

    size: int
    spans: dict
    fixed: np.ndarray


def _plan(mdef: MessageDef, resolve: Callable[[str], MessageDef], prefix: str = "") -> list[tuple]:
    """The fields of a type flattened (nested messages inlined) into (kind, name, item size, dtype, fixed count):
    the walk below then runs without recursion or type lookups."""
    ops: list[tuple] = []
    for f in mdef.fields:
        t, name = f.type, prefix + f.name
        fixed = t.array_size if t.array == "fixed" else None
        if not t.is_primitive:
            if t.is_array:
                ops.append(("bad", name, 0, None, None))
            else:
                ops.extend(_plan(resolve(t.base), resolve, name + "."))
        elif t.is_string:
            ops.append(("strs" if t.is_array else "str", name, 1, None, fixed))
        else:
            dt = _DTYPES[t.base]
            ops.append(("a" if t.is_array else "s", name, dt.itemsize, dt, fixed))
    return ops


def layout(plan: list[tuple], buf, base: int, size: int) -> Layout:
    """The layout of the payload ``buf[base:base + size]`` (`plan` from `_plan`)."""
    if size < 4 or bytes(buf[base:base + 2]) not in _CDR_LE:
        raise LayoutError("not a little-endian CDR payload")
    spans: dict = {}
    fixed: list[tuple[int, int]] = [(0, 4)]
    unpack = _U32.unpack_from
    off = 4
    try:
        for kind, name, isz, dt, count in plan:
            if kind == "s":
                off += (4 - off) & (isz - 1)
                if off + isz > size:
                    raise LayoutError(f"{name}: truncated payload")
                spans[name] = ("s", off, 1, dt)
                off += isz
            elif kind == "a":
                if count is None:
                    off += (4 - off) & 3
                    fixed.append((off, off + 4))
                    n = unpack(buf, base + off)[0]
                    off += 4
                else:
                    n = count
                if n:
                    off += (4 - off) & (isz - 1)
                if off + n * isz > size:
                    raise LayoutError(f"{name}: array runs past the payload")
                spans[name] = ("a", off, n, dt)
                off += n * isz
            elif kind == "str":
                off += (4 - off) & 3
                k = unpack(buf, base + off)[0]
                if k < 1 or off + 4 + k > size:
                    raise LayoutError(f"{name}: bad string length")
                fixed.append((off, off + 4 + k))
                spans[name] = ("str", off + 4, k - 1, None)
                off += 4 + k
            elif kind == "strs":
                if count is None:
                    off += (4 - off) & 3
                    fixed.append((off, off + 4))
                    n = unpack(buf, base + off)[0]
                    off += 4
                else:
                    n = count
                if n > size:
                    raise LayoutError(f"{name}: bad array length")
                items = []
                for _ in range(n):
                    off += (4 - off) & 3
                    k = unpack(buf, base + off)[0]
                    if k < 1 or off + 4 + k > size:
                        raise LayoutError(f"{name}: bad string length")
                    fixed.append((off, off + 4 + k))
                    items.append((off + 4, k - 1))
                    off += 4 + k
                spans[name] = ("strs", tuple(items), n, None)
            else:
                raise LayoutError(f"{name}: arrays of messages are not read in batches")
    except struct.error:
        raise LayoutError("truncated payload") from None
    if off > size:
        raise LayoutError("truncated payload")
    return Layout(size, spans, np.concatenate([np.arange(lo, hi) for lo, hi in fixed]))


class Run:
    """Payloads of one layout, as a (rows, size) uint8 array; fields as views (copies where unaligned)."""

    __slots__ = ("layout", "rows", "n", "index")

    def __init__(self, lay: Layout, rows: np.ndarray, index: np.ndarray) -> None:
        self.layout, self.rows, self.n, self.index = lay, rows, len(rows), index

    def _span(self, name: str):
        try:
            return self.layout.spans[name]
        except KeyError:
            raise LayoutError(f"no field {name}") from None

    def scalar(self, name: str) -> np.ndarray:
        kind, off, _n, dt = self._span(name)
        return np.ascontiguousarray(self.rows[:, off:off + dt.itemsize]).view(dt)[:, 0]

    def array(self, name: str) -> np.ndarray:
        """(rows, count) values of an array field."""
        kind, off, n, dt = self._span(name)
        if kind != "a":
            raise LayoutError(f"{name} is not an array")
        return np.ascontiguousarray(self.rows[:, off:off + n * dt.itemsize]).view(dt).reshape(self.n, n)

    def string(self, name: str) -> str:
        """A string field (the same in every row of a run: strings fix the layout)."""
        _kind, off, n, _dt = self._span(name)
        return self.rows[0, off:off + n].tobytes().decode("utf-8", "replace")

    def strings(self, name: str) -> list[str]:
        _kind, items, _n, _dt = self._span(name)
        row = self.rows[0]
        return [row[o:o + k].tobytes().decode("utf-8", "replace") for o, k in items]

    def take(self, i: int) -> "Run":
        return Run(self.layout, self.rows[i:i + 1], self.index[i:i + 1])


class BatchDecoder:
    """Runs of one message type."""

    def __init__(self, mdef: MessageDef, resolve: Callable[[str], MessageDef], min_run: int = 2) -> None:
        self.plan, self.min_run = _plan(mdef, resolve), min_run
        self._last: Layout | None = None  # the layout of the previous run: most batches repeat it
        self._ref: np.ndarray | None = None  # its layout bytes

    def _layout(self, u8: np.ndarray, start: int, size: int) -> Layout:
        last = self._last
        if last is not None and last.size == size:
            ref = self._ref
            if np.array_equal(u8[start + last.fixed], ref):
                return last
        lay = layout(self.plan, u8, start, size)
        self._last, self._ref = lay, u8[start + lay.fixed].copy()
        return lay

    def runs(self, buf: bytes, sizes: np.ndarray, bad: Callable[[int], None]) -> Iterator[Run]:
        """The payloads laid end to end in `buf` (sizes in order), as runs; `bad(i)` for each payload that
        does not parse (then left out)."""
        u8 = np.frombuffer(buf, dtype=np.uint8)
        n = len(sizes)
        if not n:
            return
        starts = np.zeros(n + 1, dtype=np.int64)
        np.cumsum(sizes, out=starts[1:])
        cuts = np.flatnonzero(np.diff(sizes)) + 1
        bounds = np.concatenate(([0], cuts, [n])).tolist()
        for a, b in zip(bounds[:-1], bounds[1:]):
            size = int(sizes[a])
            rows = u8[int(starts[a]):int(starts[a]) + (b - a) * size].reshape(b - a, size)
            at = 0
            while at < b - a:  # the longest stretch sharing the layout of its first payload, then the next
                try:
                    lay = self._layout(u8, int(starts[a + at]), size)
                except LayoutError:
                    bad(a + at)
                    at += 1
                    continue
                k = 1
                if b - a - at >= self.min_run:
                    rest = rows[at:]
                    same = (rest[:, lay.fixed] == rest[0, lay.fixed]).all(axis=1)
                    k = len(same) if same.all() else int(np.argmin(same))
                yield Run(lay, rows[at:at + k], np.arange(a + at, a + at + k))
                at += k
