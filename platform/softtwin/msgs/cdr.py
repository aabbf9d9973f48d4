"""CDR (XCDR1, ROS 2 wire format) encoder and decoder driven by parsed .msg definitions.

Plans are built once per type (see ``_encode`` / ``_decode``): lists of closures around
precomputed ``struct.Struct`` objects; primitive arrays go through numpy without a Python loop.
Output is byte-identical to ``mcap_ros2``'s encoder (the reference in the tests).
"""

from __future__ import annotations

from typing import Callable

from . import _decode, _encode
from .errors import DecodeError, MessageError
from .idl import MessageDef

CDR_LE_HEADER = b"\x00\x01\x00\x00"

Lookup = Callable[[str], MessageDef]


class _Plans:
    """Builds and caches the runs of every type reachable from a lookup function."""

    def __init__(self, lookup: Lookup):
        self._lookup = lookup
        self._enc: dict[str, _encode.EncodePlan] = {}
        self._dec: dict[tuple[str, str, bool], _decode.DecodePlan] = {}

    def encoder(self, type_name: str) -> _encode.EncodePlan:
        run = self._enc.get(type_name)
        if run is None:
            mdef = self._lookup(type_name)
            subs = {dep: self.encoder(dep) for dep in mdef.dependencies()}
            run = self._enc[type_name] = _encode.build_encoder(mdef, subs)
        return run

    def decoder(self, type_name: str, endian: str, copy_unaligned: bool) -> _decode.DecodePlan:
        key = (type_name, endian, copy_unaligned)
        run = self._dec.get(key)
        if run is None:
            mdef = self._lookup(type_name)
            subs = {dep: self.decoder(dep, endian, copy_unaligned) for dep in mdef.dependencies()}
            run = self._dec[key] = _decode.build_decoder(mdef, subs, endian, copy_unaligned)
        return run


class MessageCodec:
    """Encoder and decoder of one message type; get one with ``SchemaRegistry.codec()``."""

    __slots__ = ("type_name", "definition", "_enc", "_dec", "_dec_view", "_plans")

    def __init__(self, definition: MessageDef, plans: _Plans):
        self.type_name = definition.type_name
        self.definition = definition
        self._plans = plans
        try:
            self._enc = plans.encoder(self.type_name).run
            self._dec = plans.decoder(self.type_name, "<", True).run
            self._dec_view = plans.decoder(self.type_name, "<", False).run
        except MessageError as e:
            e.type_name = self.type_name
            raise

    def encode(self, msg: dict) -> bytes:
        """Encode a dict of fields to a CDR payload (little-endian, with the 4-byte header).

        Missing fields take their default; unknown fields, wrong types and wrong lengths raise
        MessageError naming the field.
        """
        parts = [CDR_LE_HEADER]
        try:
            self._enc(parts, msg, 4)
        except MessageError as e:
            e.type_name = self.type_name
            raise
        except Exception as e:  # anything the fast path did not anticipate
            raise MessageError(f"cannot encode: {e}", None, self.type_name) from e
        return b"".join(parts)

    def decode(self, data: bytes, *, copy_unaligned: bool = True) -> dict:
        """Decode a CDR payload to a dict (nested dicts, numpy arrays, str, list[str]).

        Primitive arrays are read-only ``np.frombuffer`` views into ``data``; a misaligned
        array (float64 in a bytes object always is) is copied unless ``copy_unaligned=False``.
        Raises DecodeError for truncated or malformed payloads.
        """
        if type(data) is not bytes:
            data = _as_bytes(data, self.type_name)
        if len(data) < 4:
            raise DecodeError(f"payload of {len(data)} bytes is shorter than "
                              "the 4-byte CDR header", None, self.type_name)
        if data[1] == 1 and data[0] == 0:
            run = self._dec if copy_unaligned else self._dec_view
        elif data[1] == 0 and data[0] == 0:  # CDR big-endian: rare, decoded through byte-swapping copies
            run = self._plans.decoder(self.type_name, ">", copy_unaligned).run
        else:
            raise DecodeError(
                f"unsupported CDR encapsulation {data[:4].hex(' ')} (expected 00 01 00 00, plain CDR little-endian)",
                None,
                self.type_name,
            )
        out: dict = {}
        try:
            end = run(data, 4, out)
        except MessageError as e:
            e.type_name = self.type_name
            raise
        except Exception as e:
            raise DecodeError(f"malformed payload: {e}", None, self.type_name) from e
        if len(data) - end > 3:
            raise DecodeError(
                f"{len(data) - end} unexpected bytes after the end of the message (at offset {end})",
                None,
                self.type_name,
            )
        return out

    def __repr__(self) -> str:
        return f"MessageCodec({self.type_name!r})"


def _as_bytes(data, type_name: str) -> bytes:
    if isinstance(data, (bytearray, memoryview)):
        return bytes(data)
    if isinstance(data, (str, int, float)) or data is None:
        raise DecodeError(f"expected bytes, got {type(data).__name__}", None, type_name)
    to_bytes = getattr(data, "to_bytes", None)  # zenoh.ZBytes
    if callable(to_bytes):
        try:
            return bytes(to_bytes())
        except Exception:
            pass
    try:
        return bytes(memoryview(data))
    except TypeError:
        raise DecodeError(f"expected bytes, got {type(data).__name__}", None, type_name) from None
