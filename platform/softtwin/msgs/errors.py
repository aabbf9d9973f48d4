"""Exceptions of the message layer."""

from __future__ import annotations

from softtwin.errors import SofttwinError


class SchemaError(SofttwinError, ValueError):
    """A .msg definition is malformed, or references a type that is not loaded."""


class MessageError(SofttwinError, ValueError):
    """A message does not fit its type: unknown field, wrong type, wrong length, bad bytes.

    ``path`` names the field (``["header", "stamp", "sec"]``, ``["bones[2]", "x"]``);
    ``reason`` says what is wrong; ``type_name`` is the top-level message type, if known.
    """

    def __init__(self, reason: str, field: str | None = None, type_name: str | None = None):
        super().__init__(reason)
        self.reason = reason
        self.path: list[str] = [field] if field else []
        self.type_name = type_name

    def prefix(self, field: str) -> "MessageError":
        """Prepend an enclosing field name to the path (used while the error propagates)."""
        self.path.insert(0, field)
        return self

    @property
    def field(self) -> str:
        """Dotted path of the offending field ("" for the message as a whole)."""
        return ".".join(self.path)

    def __str__(self) -> str:
        where = self.type_name or "message"
        if self.path:
            where += f" field '{self.field}'"
        return f"{where}: {self.reason}"

    def __reduce__(self):
        return (_rebuild, (type(self), self.reason, list(self.path), self.type_name))


def _rebuild(cls, reason, path, type_name):
    err = cls(reason, None, type_name)
    err.path = path
    return err


class DecodeError(MessageError):
    """Bytes that are not a valid CDR payload of the expected type."""
