"""CDR encoder plans: built once per type from the parsed definition, no generated source.

A plan is a tuple of small closures ``op(parts, msg, pos) -> pos``: each appends bytes to
``parts`` (later joined once) and returns the new absolute offset (the 4-byte encapsulation
header included). Alignment is XCDR1: relative to the byte after the header, natural up to 8.
Consecutive scalar fields are packed by one ``struct.Struct`` per alignment phase.
"""

from __future__ import annotations

import struct
from collections.abc import Mapping
from typing import Callable

import numpy as np

from ._plan import field_ops, is_scalar
from ._prims import (
    LEN,
    PACK_ERRORS,
    PAD,
    PRIMS,
    Prim,
    array_payload,
    as_sequence,
    check_count,
    coerce_ndarray,
    describe,
    scalar_problem,
)
from ._strings import encode_string_array_op, encode_string_op
from .errors import MessageError
from .idl import Field, MessageDef

Run = Callable[[list, object, int], int]

_EMPTY: Mapping = {}


def run_structs(prims: list[Prim], endian: str) -> tuple[tuple[struct.Struct, ...], tuple[tuple[int, ...], ...]]:
    """One struct per start phase (0..7) with the padding spelled out, and field offsets."""
    structs, offsets = [], []
    for phase in range(8):
        fmt, pos, offs = [endian], phase, []
        for p in prims:
            pad = -pos & (p.size - 1)
            fmt.append(f"{pad}x{p.code}" if pad else p.code)
            pos += pad
            offs.append(pos - phase)
            pos += p.size
        structs.append(struct.Struct("".join(fmt)))
        offsets.append(tuple(offs))
    return tuple(structs), tuple(offsets)


def _zero(prim: Prim):
    return False if prim.kind == "b" else 0.0 if prim.kind == "f" else 0


def _scalar_packer(fields: list[Field]):
    """(structs, names, defaults, fail) of a run of scalar fields."""
    prims = [PRIMS[f.type.base] for f in fields]
    names = tuple(f.name for f in fields)
    defaults = tuple(_zero(p) if f.default is None else f.default for f, p in zip(fields, prims))
    structs, _ = run_structs(prims, "<")

    def fail(msg):
        for name, prim, d in zip(names, prims, defaults):
            problem = scalar_problem(prim, msg.get(name, d))
            if problem:
                return MessageError(problem, name)
        return MessageError("cannot pack these values", names[0])

    bools = tuple((n, d) for n, d, p in zip(names, defaults, prims) if p.kind == "b")
    return structs, names, defaults, fail, bools


def _check_bools(msg, bools):
    for n, d in bools:
        v = msg.get(n, d)
        if v is not True and v is not False:
            problem = scalar_problem(PRIMS["bool"], v)
            if problem:
                raise MessageError(problem, n)


def _scalar_run(fields: list[Field]):
    structs, names, defaults, fail, bools = _scalar_packer(fields)
    if len(names) == 1:
        n0, d0 = names[0], defaults[0]

        def op(parts, msg, pos):
            s = structs[(pos - 4) & 7]
            try:
                parts.append(s.pack(msg.get(n0, d0)))
            except PACK_ERRORS:
                raise fail(msg) from None
            return pos + s.size
    elif len(names) == 2:
        n0, d0, n1, d1 = names[0], defaults[0], names[1], defaults[1]

        def op(parts, msg, pos):
            s = structs[(pos - 4) & 7]
            try:
                parts.append(s.pack(msg.get(n0, d0), msg.get(n1, d1)))
            except PACK_ERRORS:
                raise fail(msg) from None
            return pos + s.size
    else:
        pairs = tuple(zip(names, defaults))

        def op(parts, msg, pos):
            s = structs[(pos - 4) & 7]
            get = msg.get
            try:
                parts.append(s.pack(*[get(n, d) for n, d in pairs]))
            except PACK_ERRORS:
                raise fail(msg) from None
            return pos + s.size

    if not bools:
        return op
    pack_op = op

    def bool_op(parts, msg, pos):
        _check_bools(msg, bools)
        return pack_op(parts, msg, pos)

    return bool_op


def _prim_array_op(f: Field):
    name, kind, size = f.name, f.type.array, f.type.array_size
    prim = PRIMS[f.type.base]
    isz, dtype = prim.size, prim.dtype
    ndarray = np.ndarray
    checked = kind in ("fixed", "bounded")
    if f.default is not None:
        default = array_payload(list(f.default), prim)
    elif kind == "fixed":
        default = (np.zeros(size, dtype), size)
    else:
        default = (b"", 0)

    def payload(v):
        try:
            buf, n = array_payload(v, prim)
        except MessageError as e:
            raise e.prefix(name)
        if checked and (n > size or (kind == "fixed" and n != size)):
            check_count(name, n, kind, size)
        return buf, n

    if kind == "fixed":
        mask = isz - 1

        def op(parts, msg, pos):
            v = msg.get(name)
            buf, n = default if v is None else payload(v)
            pad = (4 - pos) & mask
            if pad:
                parts.append(PAD[pad])
            parts.append(buf)
            return pos + pad + n * isz

        return op

    def op(parts, msg, pos):
        v = msg.get(name)
        if v is None:
            buf, n = default
        elif type(v) is ndarray and v.dtype is dtype and v.ndim and v.flags.c_contiguous and not checked:
            buf, n = v, v.size
        else:
            buf, n = payload(v)
        pad = -pos & 3
        parts.append(LEN[pad].pack(n))
        pos += pad + 4
        if n:
            if isz == 8 and pos & 7 != 4:
                parts.append(PAD[4])
                pos += 4
            parts.append(buf)
            pos += n * isz
        return pos

    return op


def _sub_dict(v, name: str, known: frozenset):
    """Check a nested message value; returns the mapping to read fields from."""
    if v is None:
        return _EMPTY
    if type(v) is not dict and not isinstance(v, Mapping):
        raise _not_mapping(v).prefix(name)
    if not known.issuperset(v):
        raise _unknown_fields(v, known).prefix(name)
    return v


def _nested_op(f: Field, plan: "EncodePlan"):
    name, known = f.name, plan.known
    if plan.fused is not None:  # a message made of one run of scalars (Time, Vector3, ...)
        structs, names, defaults, fail = plan.fused
        pairs = tuple(zip(names, defaults))
        if len(names) == 2:
            (n0, d0), (n1, d1) = pairs

            def values(v):
                return v.get(n0, d0), v.get(n1, d1)
        else:

            def values(v):
                get = v.get
                return [get(n, d) for n, d in pairs]

        def op(parts, msg, pos):
            v = msg.get(name)
            if type(v) is not dict or not known.issuperset(v):
                v = _sub_dict(v, name, known)
            s = structs[(pos - 4) & 7]
            try:
                parts.append(s.pack(*values(v)))
            except PACK_ERRORS:
                raise fail(v).prefix(name) from None
            return pos + s.size

        return op
    ops = plan.ops

    def op(parts, msg, pos):
        v = msg.get(name)
        if type(v) is not dict or not known.issuperset(v):
            v = _sub_dict(v, name, known)
        try:
            for o in ops:
                pos = o(parts, v, pos)
        except MessageError as e:
            raise e.prefix(name)
        return pos

    return op


def _rows_op(f: Field, prim: Prim, width: int):
    """An (n, width) numpy array as n messages of `width` scalars of one type (Point[], ColorRGBA[]):
    one copy instead of n dicts; the bytes are those of the per-element path (no padding between
    elements, whose size is a multiple of their alignment)."""
    name, kind, size = f.name, f.type.array, f.type.array_size
    mask = prim.size - 1

    def op(parts, v, pos):
        if v.ndim != 2 or v.shape[1] != width:
            raise MessageError(f"expected an (n, {width}) array of {prim.name} rows, got shape {v.shape}", name)
        try:
            a = v if v.dtype == prim.dtype else coerce_ndarray(v, prim)
        except MessageError as e:
            raise e.prefix(name)
        n = a.shape[0]
        if kind != "unbounded":
            check_count(name, n, kind, size)
        if kind != "fixed":
            pad = -pos & 3
            parts.append(LEN[pad].pack(n))
            pos += pad + 4
        if n:
            pad = (4 - pos) & mask
            if pad:
                parts.append(PAD[pad])
            parts.append(np.ascontiguousarray(a))
            pos += pad + a.nbytes
        return pos

    return op


def _nested_array_op(f: Field, plan: "EncodePlan"):
    name, kind, size = f.name, f.type.array, f.type.array_size
    default = (_EMPTY,) * size if kind == "fixed" else ()
    sub = plan.run
    rows = _rows_op(f, *plan.uniform) if plan.uniform is not None else None

    def op(parts, msg, pos):
        v = msg.get(name)
        if rows is not None and isinstance(v, np.ndarray):
            return rows(parts, v, pos)
        v = default if v is None else as_sequence(v, name)
        n = len(v)
        if kind != "unbounded":
            check_count(name, n, kind, size)
        if kind != "fixed":
            pad = -pos & 3
            parts.append(LEN[pad].pack(n))
            pos += pad + 4
        for i, item in enumerate(v):
            try:
                pos = sub(parts, item, pos)
            except MessageError as e:
                raise e.prefix(f"{name}[{i}]")
        return pos

    return op


def _empty_struct_op(parts, msg, pos):
    # ROS 2 gives an empty message one uint8 member (structure_needs_at_least_one_member).
    parts.append(b"\0")
    return pos + 1


def _not_mapping(msg) -> MessageError:
    return MessageError(f"expected a dict of fields, got {describe(msg)}")


def _unknown_fields(msg, known: frozenset) -> MessageError:
    extra = sorted(str(k) for k in msg if k not in known)
    return MessageError(f"unknown field(s) {', '.join(map(repr, extra))}; known: {', '.join(sorted(known)) or 'none'}")


class EncodePlan:
    """``run(parts, msg, pos) -> pos`` plus what enclosing plans need to inline it.

    ``uniform`` is ``(prim, count)`` for a message of `count` scalars of one type (Point, Quaternion,
    ColorRGBA): arrays of it also take an (n, count) numpy array.
    """

    __slots__ = ("run", "ops", "known", "fused", "uniform")

    def __init__(self, run, ops, known, fused, uniform=None):
        self.run, self.ops, self.known, self.fused, self.uniform = run, ops, known, fused, uniform


def build_encoder(mdef: MessageDef, sub_plans: dict[str, EncodePlan]) -> EncodePlan:
    """The encoder plan of ``mdef``; ``sub_plans`` holds the plans of its nested types."""
    ops_t = field_ops(
        mdef, scalar_run=_scalar_run, nested=lambda f: _nested_op(f, sub_plans[f.type.base]),
        nested_array=lambda f: _nested_array_op(f, sub_plans[f.type.base]),
        string=encode_string_op, string_array=encode_string_array_op, prim_array=_prim_array_op,
        empty=_empty_struct_op)
    known = frozenset(f.name for f in mdef.fields)
    fused = uniform = None
    scalars = [f for f in mdef.fields if is_scalar(f)]
    if mdef.fields and len(scalars) == len(mdef.fields):
        structs, names, defaults, fail, bools = _scalar_packer(scalars)
        if not bools:
            fused = (structs, names, defaults, fail)
            prims = {PRIMS[f.type.base] for f in scalars}
            if len(prims) == 1:
                uniform = (prims.pop(), len(scalars))

    def run(parts, msg, pos):
        if type(msg) is not dict and not isinstance(msg, Mapping):
            raise _not_mapping(msg)
        if not known.issuperset(msg):
            raise _unknown_fields(msg, known)
        for op in ops_t:
            pos = op(parts, msg, pos)
        return pos

    return EncodePlan(run, ops_t, known, fused, uniform)
