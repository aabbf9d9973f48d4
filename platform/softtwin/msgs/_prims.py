"""Primitive types of the CDR codec: struct codes, numpy dtypes, value checks."""

from __future__ import annotations

import struct
from dataclasses import dataclass

import numpy as np

from .errors import DecodeError, MessageError
from .idl import PRIMITIVES, int_range

PACK_ERRORS = (struct.error, TypeError, ValueError, OverflowError, AttributeError)
LEN = tuple(struct.Struct(f"<{p}xI") for p in range(4))  # alignment pad + uint32 length
PAD = tuple(b"\0" * p for p in range(8))


@dataclass(frozen=True)
class Prim:
    """One primitive: ``code`` (struct), ``size``, numpy ``dtype``, ``kind`` (b, i, u, f)."""

    name: str
    code: str
    size: int
    dtype: np.dtype
    kind: str
    lo: int | None
    hi: int | None

    def struct(self, endian: str, count: int) -> struct.Struct:
        return struct.Struct(f"{endian}{count}{self.code}")


def _make(name: str) -> Prim:
    code, size = PRIMITIVES[name]
    if name == "bool":
        kind, dtype = "b", np.dtype(np.bool_)
    elif name.startswith("float"):
        kind, dtype = "f", np.dtype(f"<f{size}")
    else:
        kind = "i" if code.islower() else "u"
        dtype = np.dtype(f"<{kind}{size}")
    rng = int_range(name)
    return Prim(name, code, size, dtype, kind, *(rng if rng else (None, None)))


PRIMS: dict[str, Prim] = {name: _make(name) for name in PRIMITIVES}


def describe(value: object) -> str:
    text = repr(value)
    if len(text) > 40:
        text = text[:37] + "..."
    return f"{text} ({type(value).__name__})"


def scalar_problem(prim: Prim, value: object) -> str | None:
    """Why ``value`` is not a valid scalar of ``prim`` (None if it is valid)."""
    if prim.kind == "b":
        if isinstance(value, (bool, np.bool_)):
            return None
        if isinstance(value, (int, np.integer)) and value in (0, 1):
            return None
        return f"expected a bool, got {describe(value)}"
    try:
        struct.pack("<" + prim.code, value)
    except (struct.error, TypeError, OverflowError, ValueError):
        if prim.kind == "f":
            return f"expected a {prim.name} number, got {describe(value)}"
        if isinstance(value, (int, np.integer)) and not isinstance(value, bool):
            return f"{value} is outside the {prim.name} range [{prim.lo}, {prim.hi}]"
        return f"expected an integer ({prim.name}), got {describe(value)}"
    return None


def check_bools(values) -> None:
    for i, v in enumerate(values):
        if v is True or v is False:
            continue
        if scalar_problem(PRIMS["bool"], v):
            raise MessageError(f"element {i}: expected a bool, got {describe(v)}")


def list_problem(prim: Prim, values) -> str:
    """Explain why a list could not be packed as ``prim`` elements."""
    for i, v in enumerate(values):
        problem = scalar_problem(prim, v)
        if problem:
            return f"element {i}: {problem}"
    return f"cannot pack as {prim.name}[]"


def coerce_ndarray(a: np.ndarray, prim: Prim) -> np.ndarray:
    """Cast a numpy array to ``prim.dtype``, refusing lossy kind changes and out-of-range ints."""
    kind = a.dtype.kind
    target = prim.kind
    if a.ndim == 0:
        raise MessageError(f"expected a sequence of {prim.name}, got a 0-d array")
    if target == "f":
        if kind not in "fiub":
            raise MessageError(f"expected a {prim.name} array, got dtype {a.dtype}")
        return a.astype(prim.dtype)
    if kind not in "iub":
        raise MessageError(f"expected an integer/bool array for {prim.name}[], got dtype {a.dtype}")
    if target == "b":
        if kind != "b" and a.size and bool(((a != 0) & (a != 1)).any()):
            raise MessageError("bool array values must be 0 or 1")
        return a.astype(np.bool_)
    if a.size and not np.can_cast(a.dtype, prim.dtype, "safe"):
        lo, hi = int(a.min()), int(a.max())
        if lo < prim.lo or hi > prim.hi:
            raise MessageError(f"values [{lo}, {hi}] outside the {prim.name} range [{prim.lo}, {prim.hi}]")
    return a.astype(prim.dtype)


_BYTE_LIKE = (bytes, bytearray, memoryview)


def array_payload(value, prim: Prim):
    """(buffer, count) of a primitive sequence: numpy array, list, tuple, or bytes for uint8.

    The buffer is a C-contiguous little-endian numpy array, bytes or a memoryview.
    """
    t = type(value)
    if t is list or t is tuple:
        n = len(value)
        if prim.kind == "b":
            check_bools(value)
        try:
            return struct.pack(f"<{n}{prim.code}", *value), n
        except PACK_ERRORS:
            raise MessageError(list_problem(prim, value)) from None
    if t is np.ndarray or isinstance(value, np.ndarray):
        a = value
        if a.dtype != prim.dtype:
            a = coerce_ndarray(a, prim)
        elif a.ndim == 0:
            raise MessageError(f"expected a sequence of {prim.name}, got a 0-d array")
        if not a.flags.c_contiguous:
            a = np.ascontiguousarray(a)
        return a, a.size
    if isinstance(value, _BYTE_LIKE) and prim.size == 1 and prim.kind == "u":
        mv = memoryview(value)
        if mv.itemsize != 1 or not mv.c_contiguous:
            mv = memoryview(mv.tobytes())
        return mv, mv.nbytes
    if isinstance(value, (list, tuple)):
        return array_payload(list(value), prim)
    if isinstance(value, (str, bytes, bytearray, memoryview, dict)) or not hasattr(value, "__len__"):
        raise MessageError(f"expected a list, tuple or numpy array of {prim.name}, got {describe(value)}")
    return array_payload(np.asarray(value), prim)


def check_count(name: str, n: int, kind: str | None, size: int | None):
    if kind == "fixed" and n != size:
        raise MessageError(f"expected exactly {size} elements, got {n}", name)
    if kind == "bounded" and n > size:
        raise MessageError(f"{n} elements exceed the bound of {size}", name)


def as_sequence(value, name: str) -> list | tuple:
    if type(value) is list or type(value) is tuple:
        return value
    if isinstance(value, np.ndarray) and value.ndim == 1:
        return value.tolist()
    if isinstance(value, (list, tuple)):
        return value
    raise MessageError(f"expected a list or tuple, got {describe(value)}", name)


def truncated(what: str, need: int, data: bytes, off: int, where: str) -> DecodeError:
    left = max(0, len(data) - off)
    return DecodeError(f"truncated payload: {what} needs {need} bytes at offset {off}, {left} left", where)


def read_len(u32, data, off, where):
    try:
        return u32.unpack_from(data, off)[0]
    except struct.error:
        raise truncated("uint32 length", 4, data, off, where) from None
