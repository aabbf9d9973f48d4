"""String and string-array ops of the encoder and decoder plans (UTF-8, NUL-terminated)."""

from __future__ import annotations

import struct

from ._prims import LEN, as_sequence, check_count, describe, read_len, truncated
from .errors import DecodeError, MessageError
from .idl import Field


def _encode_str(value, where: str, bound: int | None) -> bytes:
    try:
        b = value.encode()
    except AttributeError:
        raise MessageError(f"expected a str, got {describe(value)}", where) from None
    except UnicodeEncodeError as e:
        raise MessageError(f"not encodable as UTF-8: {e.reason}", where) from None
    if bound is not None and len(b) > bound:
        raise MessageError(f"string of {len(b)} bytes exceeds the bound of {bound}", where)
    return b


def encode_string_op(f: Field):
    name, bound = f.name, f.type.string_bound
    default = "" if f.default is None else f.default

    def op(parts, msg, pos):
        v = msg.get(name, default)
        if type(v) is str and bound is None:
            try:
                b = v.encode()
            except UnicodeEncodeError as e:
                raise MessageError(f"not encodable as UTF-8: {e.reason}", name) from None
        else:
            b = _encode_str(v, name, bound)
        n = len(b)
        pad = -pos & 3
        parts.append(LEN[pad].pack(n + 1))
        parts.append(b)
        parts.append(b"\0")
        return pos + pad + 5 + n

    return op


_CACHE_MIN = 4
_CACHE_ENTRIES = 8
"""Name arrays kept per field: one message type carries several streams' names (a SensorFrame is both
`sensors/raw` and `truth/state`), so one entry would be overwritten at every other message."""


def encode_string_array_op(f: Field):
    name, kind, size, bound = f.name, f.type.array, f.type.array_size, f.type.string_bound
    default = tuple(f.default) if f.default is not None else ("",) * size if kind == "fixed" else ()
    fixed = kind == "fixed"
    checked = kind != "unbounded"
    # Name arrays (bone names, channel names, parameter layouts) repeat in every message of a
    # stream: the bytes of recent values are kept per start alignment and reused when equal.
    recent: list[tuple[int, object, bytes, int]] = []

    def op(parts, msg, pos):
        v = msg.get(name)
        tv = type(v)
        if (tv is list or tv is tuple) and len(v) >= _CACHE_MIN:
            phase = pos & 3
            for hit in recent:
                if hit[0] == phase and tv is type(hit[1]) and v == hit[1]:
                    parts.append(hit[2])
                    return pos + hit[3]
            start, first = len(parts), pos
            pos = encode(parts, v, pos)
            if len(recent) >= _CACHE_ENTRIES:
                recent.pop()
            recent.insert(0, (phase, list(v) if tv is list else v, b"".join(parts[start:]), pos - first))
            return pos
        return encode(parts, v, pos)

    def encode(parts, v, pos):
        if v is None:
            if not default:
                pad = -pos & 3
                parts.append(LEN[pad].pack(0))
                return pos + pad + 4
            v = default
        elif type(v) is not list and type(v) is not tuple:
            v = as_sequence(v, name)
        n = len(v)
        if checked:
            check_count(name, n, kind, size)
        if not fixed:
            pad = -pos & 3
            parts.append(LEN[pad].pack(n))
            pos += pad + 4
        append = parts.append
        for i, s in enumerate(v):
            if type(s) is str and bound is None:
                try:
                    b = s.encode()
                except UnicodeEncodeError as e:
                    raise MessageError(f"not encodable as UTF-8: {e.reason}", f"{name}[{i}]") from None
            else:
                b = _encode_str(s, f"{name}[{i}]", bound)
            k = len(b)
            pad = -pos & 3
            append(LEN[pad].pack(k + 1))
            append(b)
            append(b"\0")
            pos += pad + 5 + k
        return pos

    return op


def _read_str(u32, data, off, where, bound):
    """Read one string at 4-aligned ``off``; returns (str, new offset)."""
    n = read_len(u32, data, off, where)
    off += 4
    end = off + n
    if end > len(data):
        raise DecodeError(f"string length {n} exceeds the {len(data) - off} bytes left", where)
    if n <= 1:
        return "", end
    if data[end - 1]:
        raise DecodeError("string is not NUL-terminated", where)
    if bound is not None and n - 1 > bound:
        raise DecodeError(f"string of {n - 1} bytes exceeds the bound of {bound}", where)
    try:
        return data[off : end - 1].decode(), end
    except UnicodeDecodeError as e:
        raise DecodeError(f"invalid UTF-8 ({e.reason})", where) from None


def decode_string_op(f: Field, u32):
    name, bound = f.name, f.type.string_bound

    unpack = u32.unpack_from
    simple = bound is None

    def op(data, off, out):
        off += -off & 3
        try:
            n = unpack(data, off)[0]
        except struct.error:
            raise truncated("uint32 length", 4, data, off, name) from None
        end = off + 4 + n
        if simple and n > 1 and end <= len(data) and not data[end - 1]:
            try:
                out[name] = data[off + 4 : end - 1].decode()
                return end
            except UnicodeDecodeError:
                pass
        out[name], end = _read_str(u32, data, off, name, bound)
        return end

    return op


def decode_string_array_op(f: Field, u32):
    name, kind, size, bound = f.name, f.type.array, f.type.array_size, f.type.string_bound

    unpack = u32.unpack_from
    simple = bound is None
    # The decoding twin of the encoder's cache: a byte-identical region parses to the same names.
    last: list = [None]

    def op(data, off, out):
        off += -off & 3
        hit = last[0]
        if hit is not None and (off & 3) == hit[0] and data[off:off + len(hit[1])] == hit[1]:
            out[name] = list(hit[2])
            return off + len(hit[1])
        start = off
        end = parse(data, off, out)
        if len(out[name]) >= _CACHE_MIN:
            last[0] = (start & 3, bytes(data[start:end]), tuple(out[name]))
        return end

    def parse(data, off, out):
        if kind == "fixed":
            n = size
        else:
            try:
                n = unpack(data, off)[0]
            except struct.error:
                raise truncated("uint32 length", 4, data, off, name) from None
            off += 4
            if not n:
                out[name] = []
                return off
            if kind == "bounded" and n > size:
                raise DecodeError(f"{n} elements exceed the bound of {size}", name)
        if n * 4 > len(data) - off:
            raise DecodeError(f"{n} strings cannot fit in the {len(data) - off} bytes left", name)
        items = []
        append = items.append
        size_left = len(data)
        for i in range(n):
            off += -off & 3
            if simple and off + 4 <= size_left:  # fast path; _read_str explains any problem
                k = unpack(data, off)[0]
                end = off + 4 + k
                if 1 < k and end <= size_left and not data[end - 1]:
                    try:
                        append(data[off + 4 : end - 1].decode())
                        off = end
                        continue
                    except UnicodeDecodeError:
                        pass
            s, off = _read_str(u32, data, off, f"{name}[{i}]", bound)
            append(s)
        out[name] = items
        return off

    return op
