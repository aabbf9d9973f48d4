"""What the encoder and the decoder plans share: the walk over a message's fields.

Each run of consecutive scalar fields becomes one op (one struct call), every other field an op of its
own; the makers of the ops are the codec's (:mod:`._encode`, :mod:`._decode`).
"""

from __future__ import annotations

from typing import Callable

from .errors import MessageError
from .idl import Field, MessageDef


def is_scalar(f: Field) -> bool:
    """A primitive that is neither a string nor an array: packed with its neighbours in one struct."""
    return f.type.is_primitive and not f.type.is_string and not f.type.is_array


def field_ops(mdef: MessageDef, *, scalar_run: Callable[[list[Field]], object], nested: Callable[[Field], object],
              nested_array: Callable[[Field], object], string: Callable[[Field], object],
              string_array: Callable[[Field], object], prim_array: Callable[[Field], object],
              empty: object) -> tuple:
    """The ops of ``mdef`` in field order (``(empty,)`` for a message without fields)."""
    ops: list = []
    pending: list[Field] = []

    def flush():
        if pending:
            ops.append(scalar_run(list(pending)))
            pending.clear()

    for f in mdef.fields:
        t = f.type
        if is_scalar(f):
            pending.append(f)
            continue
        flush()
        if t.base == "wstring":
            raise MessageError("wstring is not supported "
                               "(no interoperable CDR mapping across ROS 2 middlewares)", f.name)
        if not t.is_primitive:
            ops.append(nested_array(f) if t.is_array else nested(f))
        elif t.is_string:
            ops.append(string_array(f) if t.is_array else string(f))
        else:
            ops.append(prim_array(f))
    flush()
    if not mdef.fields:
        ops.append(empty)
    return tuple(ops)
