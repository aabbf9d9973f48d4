"""CDR decoder plans: closures ``op(data, off, out) -> off`` built once per type.

``data`` is the whole payload (bytes), ``off`` the absolute offset, ``out`` the dict being
filled. Every bounds problem raises DecodeError naming the field; primitive arrays are numpy
views into ``data`` (copied only when misaligned and ``copy_unaligned``, or byte-swapped).
"""

from __future__ import annotations

import struct
from typing import Callable

import numpy as np

from ._encode import run_structs
from ._plan import field_ops, is_scalar
from ._prims import PRIMS, read_len, truncated
from ._strings import decode_string_array_op, decode_string_op
from .errors import DecodeError, MessageError
from .idl import Field, MessageDef

Run = Callable[[bytes, int, dict], int]

_U8 = np.dtype(np.uint8)


def _bytes_buffers_aligned() -> bool:
    """True if bytes objects keep their data 8-byte aligned (CPython: 16), checked once."""
    return all(np.frombuffer(bytes(n), _U8).ctypes.data % 8 == 0 for n in (1, 7, 100, 5000, 1 << 20))


# With aligned bytes buffers, arrays of 1-4 byte elements are always aligned in a CDR
# payload and 8-byte ones never are (offset 4 mod 8): no per-array alignment check needed.
BYTES_ALIGNED = _bytes_buffers_aligned()


def _empty(dtype: np.dtype) -> np.ndarray:
    a = np.empty(0, dtype)
    a.flags.writeable = False
    return a


def _scalar_unpacker(fields: list[Field], endian: str):
    prims = [PRIMS[f.type.base] for f in fields]
    names = tuple(f.name for f in fields)
    structs, offsets = run_structs(prims, endian)

    def fail(data, off):
        phase = (off - 4) & 7
        for name, prim, rel in zip(names, prims, offsets[phase]):
            if off + rel + prim.size > len(data):
                return truncated(prim.name, prim.size, data, off + rel, name)
        return DecodeError("truncated payload", names[0])

    return structs, names, fail


def _scalar_run(fields: list[Field], endian: str):
    structs, names, fail = _scalar_unpacker(fields, endian)

    if len(names) == 1:
        n0 = names[0]

        def op(data, off, out):
            s = structs[(off - 4) & 7]
            try:
                out[n0] = s.unpack_from(data, off)[0]
            except struct.error:
                raise fail(data, off) from None
            return off + s.size
    elif len(names) == 2:
        n0, n1 = names

        def op(data, off, out):
            s = structs[(off - 4) & 7]
            try:
                out[n0], out[n1] = s.unpack_from(data, off)
            except struct.error:
                raise fail(data, off) from None
            return off + s.size
    else:

        def op(data, off, out):
            s = structs[(off - 4) & 7]
            try:
                out.update(zip(names, s.unpack_from(data, off)))
            except struct.error:
                raise fail(data, off) from None
            return off + s.size

    return op


def _prim_array_op(f: Field, u32, endian: str, copy_unaligned: bool):
    name, kind, size = f.name, f.type.array, f.type.array_size
    prim = PRIMS[f.type.base]
    isz = prim.size
    is_bool = prim.kind == "b"
    wire = _U8 if is_bool else (prim.dtype if endian == "<" else prim.dtype.newbyteorder(">"))
    swap = endian != "<" and isz > 1
    # A bytes object's buffer is 16-byte aligned and CDR puts 8-byte elements at offset 4 mod 8:
    # such arrays are copied through a bytes slice (one memcpy, result aligned).
    slice_copy = copy_unaligned and isz == 8 and not swap
    empty = _empty(prim.dtype)
    mask = isz - 1
    fixed = kind == "fixed"
    frombuffer = np.frombuffer
    unpack = u32.unpack_from

    if kind == "unbounded" and not is_bool and not swap:
        return _fast_array_op(name, prim, wire, empty, unpack, slice_copy, copy_unaligned)

    def op(data, off, out):
        if fixed:
            n = size
        else:
            off += -off & 3
            try:
                n = unpack(data, off)[0]
            except struct.error:
                raise truncated("uint32 length", 4, data, off, name) from None
            off += 4
            if not n:
                out[name] = empty
                return off
            if kind == "bounded" and n > size:
                raise DecodeError(f"{n} elements exceed the bound of {size}", name)
        off += (4 - off) & mask
        end = off + n * isz
        if end > len(data):
            raise DecodeError(
                f"array of {n} {prim.name} needs {n * isz} bytes, only {max(0, len(data) - off)} left", name
            )
        if slice_copy:
            a = frombuffer(data[off:end], wire)
            if not a.flags.aligned:
                a = a.copy()
        else:
            a = frombuffer(data, wire, n, off)
            if is_bool:
                a = a != 0
            elif swap:
                a = a.astype(prim.dtype)
            elif copy_unaligned and isz > 1 and not a.flags.aligned:
                a = a.copy()
        out[name] = a
        return end

    return op


def _fast_array_op(name, prim, wire, empty, unpack, slice_copy, copy_unaligned):
    """Unbounded little-endian numeric array (the common case), with fewer branches."""
    isz = prim.size
    frombuffer = np.frombuffer
    check = copy_unaligned and isz > 1 and not BYTES_ALIGNED

    def too_long(n, data, off):
        left = max(0, len(data) - off)
        return DecodeError(f"array of {n} {prim.name} needs {n * isz} bytes, only {left} left", name)

    if isz == 8:

        def op(data, off, out):
            off += -off & 3
            try:
                n = unpack(data, off)[0]
            except struct.error:
                raise truncated("uint32 length", 4, data, off, name) from None
            if n:
                off += 8 if off & 7 == 4 else 4  # skip the length, then align the elements to 8
                end = off + n * 8
                if end > len(data):
                    raise too_long(n, data, off)
                if slice_copy:
                    a = frombuffer(data[off:end], wire)
                    if check and not a.flags.aligned:
                        a = a.copy()
                else:
                    a = frombuffer(data, wire, n, off)
                out[name] = a
                return end
            out[name] = empty
            return off + 4

        return op

    def op(data, off, out):
        off += -off & 3
        try:
            n = unpack(data, off)[0]
        except struct.error:
            raise truncated("uint32 length", 4, data, off, name) from None
        off += 4
        if n:
            end = off + n * isz
            if end > len(data):
                raise too_long(n, data, off)
            a = frombuffer(data, wire, n, off)
            if check and not a.flags.aligned:
                a = a.copy()
            out[name] = a
            return end
        out[name] = empty
        return off

    return op


def _nested_op(f: Field, plan: "DecodePlan"):
    name = f.name
    if plan.fused is not None:
        structs, names, fail = plan.fused
        if len(names) == 2:
            n0, n1 = names

            def op(data, off, out):
                s = structs[(off - 4) & 7]
                try:
                    v0, v1 = s.unpack_from(data, off)
                except struct.error:
                    raise fail(data, off).prefix(name) from None
                out[name] = {n0: v0, n1: v1}
                return off + s.size
        else:

            def op(data, off, out):
                s = structs[(off - 4) & 7]
                try:
                    out[name] = dict(zip(names, s.unpack_from(data, off)))
                except struct.error:
                    raise fail(data, off).prefix(name) from None
                return off + s.size

        return op
    ops = plan.ops

    def op(data, off, out):
        d: dict = {}
        try:
            for o in ops:
                off = o(data, off, d)
        except MessageError as e:
            raise e.prefix(name)
        out[name] = d
        return off

    return op


def _nested_array_op(f: Field, plan: "DecodePlan", u32):
    name, kind, size = f.name, f.type.array, f.type.array_size
    sub = plan.run

    def op(data, off, out):
        if kind == "fixed":
            n = size
        else:
            off += -off & 3
            n = read_len(u32, data, off, name)
            off += 4
            if kind == "bounded" and n > size:
                raise DecodeError(f"{n} elements exceed the bound of {size}", name)
        if n > len(data) - off:  # every element takes at least one byte
            raise DecodeError(f"{n} elements cannot fit in the {len(data) - off} bytes left", name)
        items = []
        for i in range(n):
            d: dict = {}
            try:
                off = sub(data, off, d)
            except MessageError as e:
                raise e.prefix(f"{name}[{i}]")
            items.append(d)
        out[name] = items
        return off

    return op


def _empty_struct_op(data, off, out):
    if off >= len(data):
        raise truncated("empty-message placeholder byte", 1, data, off, "")
    return off + 1


class DecodePlan:
    """``run(data, off, out) -> off`` plus what enclosing plans need to inline it."""

    __slots__ = ("run", "ops", "fused")

    def __init__(self, run, ops, fused):
        self.run, self.ops, self.fused = run, ops, fused


def build_decoder(
    mdef: MessageDef, sub_plans: dict[str, DecodePlan], endian: str = "<", copy_unaligned: bool = True
) -> DecodePlan:
    """The decoder plan of ``mdef``; ``sub_plans`` holds the plans of its nested types."""
    u32 = struct.Struct(endian + "I")
    ops_t = field_ops(
        mdef, scalar_run=lambda fields: _scalar_run(fields, endian),
        nested=lambda f: _nested_op(f, sub_plans[f.type.base]),
        nested_array=lambda f: _nested_array_op(f, sub_plans[f.type.base], u32),
        string=lambda f: decode_string_op(f, u32), string_array=lambda f: decode_string_array_op(f, u32),
        prim_array=lambda f: _prim_array_op(f, u32, endian, copy_unaligned), empty=_empty_struct_op)
    fused = None
    if mdef.fields and all(is_scalar(f) for f in mdef.fields):
        fused = _scalar_unpacker(list(mdef.fields), endian)

    def run(data, off, out):
        for op in ops_t:
            off = op(data, off, out)
        return off

    return DecodePlan(run, ops_t, fused)
