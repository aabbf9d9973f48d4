"""Loading the .msg folders at run time, and the type <-> Zenoh encoding mapping."""

from __future__ import annotations

import functools
import importlib.resources
import os
import threading
from pathlib import Path
from typing import Any, Iterable, Union

from .cdr import MessageCodec, _Plans
from .errors import MessageError, SchemaError
from .idl import MessageDef, normalize_type_name, parse_msg, resolve_dependencies, schema_text

CDR_ENCODING_PREFIX = "application/cdr;"
_MAX_DEPTH = 8

PathLike = Union[str, "os.PathLike[str]", Any]  # Any: importlib.resources Traversable


def schemas_root():
    """The ``schemas`` folder shipped inside the installed ``softtwin`` package (a Traversable)."""
    return importlib.resources.files("softtwin") / "schemas"


def _iter_msg_files(root, depth: int = 0):
    """Yield (package, name, text, source) for every ``<package>/msg/<Name>.msg`` under root."""
    if depth > _MAX_DEPTH or not root.is_dir():
        return
    for child in sorted(root.iterdir(), key=lambda c: c.name):
        if child.name.startswith(".") or not child.is_dir():
            continue
        if child.name == "msg":
            for f in sorted(child.iterdir(), key=lambda c: c.name):
                if f.name.endswith(".msg") and f.is_file():
                    yield root.name, f.name[:-4], f.read_text(encoding="utf-8"), str(f)
        else:
            yield from _iter_msg_files(child, depth + 1)


class SchemaRegistry:
    """Message definitions loaded from folders of ROS 2 interface packages.

    Every ``<package>/msg/<Name>.msg`` below the given folders is parsed (vendored standard
    types included); codecs are built lazily and cached. Type names are accepted as
    ``pkg/msg/Name`` or ``pkg/Name``; methods return the ``pkg/msg/Name`` spelling.
    """

    def __init__(self, paths: Iterable[PathLike]):
        self._defs: dict[str, MessageDef] = {}
        self._sources: dict[str, str] = {}
        for p in paths:
            root = Path(p) if isinstance(p, (str, os.PathLike)) else p
            if not root.is_dir():
                raise SchemaError(f"schema folder {root} does not exist")
            for pkg, name, text, source in _iter_msg_files(root):
                mdef = parse_msg(pkg, name, text)
                if mdef.type_name in self._defs:
                    raise SchemaError(
                        f"{mdef.type_name} defined twice: {self._sources[mdef.type_name]} and {source}"
                    )
                self._defs[mdef.type_name] = mdef
                self._sources[mdef.type_name] = source
        self._deps = {name: resolve_dependencies(name, self._defs.get) for name in self._defs}
        self._names: dict[str, str] = {}
        for name, mdef in self._defs.items():
            self._names[name] = name
            self._names[mdef.short_name] = name
        self._plans = _Plans(self._defs.__getitem__)
        self._codecs: dict[str, MessageCodec] = {}
        self._texts: dict[str, str] = {}
        self._lock = threading.Lock()

    @classmethod
    def default(cls) -> "SchemaRegistry":
        """The registry of the shipped schemas (``softtwin/schemas``), loaded once."""
        return _default_registry()

    # -- types -------------------------------------------------------------------------
    def type_names(self) -> list[str]:
        """All loaded types, sorted, as ``pkg/msg/Name``."""
        return sorted(self._defs)

    def has_type(self, type_name: str) -> bool:
        return type_name in self._names

    def canonical(self, type_name: str) -> str:
        """``pkg/Name`` or ``pkg/msg/Name`` -> ``pkg/msg/Name``; MessageError if not loaded."""
        name = self._names.get(type_name)
        if name is None:
            raise MessageError(f"unknown message type {type_name!r}; known: {', '.join(self.type_names())}")
        return name

    def definition(self, type_name: str) -> MessageDef:
        """The parsed definition (fields, constants, original text)."""
        return self._defs[self.canonical(type_name)]

    def constants(self, type_name: str) -> dict[str, Any]:
        """The constants declared in the type's .msg (``{"NO_PARENT": -1}``)."""
        return self.definition(type_name).constant_values()

    def source(self, type_name: str) -> str:
        """Where the .msg file was loaded from."""
        return self._sources[self.canonical(type_name)]

    def dependencies(self, type_name: str) -> list[str]:
        """Every transitive dependency of the type, in schema-text order."""
        return [d.type_name for d in self._deps[self.canonical(type_name)]]

    def schema_text(self, type_name: str) -> str:
        """The MCAP ``ros2msg`` schema text, with every transitive dependency embedded."""
        name = self.canonical(type_name)
        text = self._texts.get(name)
        if text is None:
            text = self._texts[name] = schema_text(self._defs[name], self._deps[name])
        return text

    # -- codec -------------------------------------------------------------------------
    def codec(self, type_name: str) -> MessageCodec:
        """The (cached) codec of a type: ``.encode(dict) -> bytes``, ``.decode(bytes) -> dict``."""
        codec = self._codecs.get(type_name)
        if codec is None:
            name = self.canonical(type_name)
            with self._lock:
                codec = self._codecs.get(name)
                if codec is None:
                    codec = MessageCodec(self._defs[name], self._plans)
                    self._codecs[name] = codec
                self._codecs[self._defs[name].short_name] = codec
        return codec

    def encode(self, type_name: str, msg: dict) -> bytes:
        """Encode a dict to a CDR payload (see ``MessageCodec.encode``)."""
        codec = self._codecs.get(type_name)
        return (codec or self.codec(type_name)).encode(msg)

    def decode(self, type_name: str, data: bytes, *, copy_unaligned: bool = True) -> dict:
        """Decode a CDR payload to a dict (see ``MessageCodec.decode``)."""
        codec = self._codecs.get(type_name)
        return (codec or self.codec(type_name)).decode(data, copy_unaligned=copy_unaligned)

    def defaults(self, type_name: str) -> dict:
        """A message of the type with every field at its default, as decode would return it."""
        codec = self.codec(type_name)
        return codec.decode(codec.encode({}))

    # -- Zenoh encodings ---------------------------------------------------------------
    def zenoh_encoding(self, type_name: str) -> str:
        """``application/cdr;pkg/msg/Name`` for a loaded type."""
        return CDR_ENCODING_PREFIX + self.canonical(type_name)

    def type_from_encoding(self, encoding: Any) -> str | None:
        """The type named by ``application/cdr;<type>`` if loaded, else None."""
        text = encoding if isinstance(encoding, str) else str(encoding) if encoding is not None else ""
        if not text.startswith(CDR_ENCODING_PREFIX):
            return None
        return self._names.get(text[len(CDR_ENCODING_PREFIX) :])

    def __repr__(self) -> str:
        return f"SchemaRegistry({len(self._defs)} types)"


@functools.lru_cache(maxsize=1)
def _default_registry() -> SchemaRegistry:
    return SchemaRegistry([schemas_root()])


def zenoh_encoding(type_name: str) -> str:
    """``application/cdr;softtwin_msgs/msg/ArmaturePose`` for a shipped type."""
    return SchemaRegistry.default().zenoh_encoding(type_name)


def type_from_encoding(encoding: Any) -> str | None:
    """The shipped type named by a Zenoh encoding string, or None (not CDR, unknown type)."""
    return SchemaRegistry.default().type_from_encoding(encoding)


__all__ = [
    "CDR_ENCODING_PREFIX",
    "SchemaRegistry",
    "normalize_type_name",
    "schemas_root",
    "type_from_encoding",
    "zenoh_encoding",
]
