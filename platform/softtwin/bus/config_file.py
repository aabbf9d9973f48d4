"""A Zenoh JSON5 config file loaded with one-line errors a person can act on.

`zenoh.Config.from_file` raises a bare ZError whose text is a Rust parser or
serde message with a source location of zenoh itself appended (measured with
eclipse-zenoh 1.10.2): a pest excerpt ` --> L:C ... = expected X` for broken
JSON5, `JSON error: Message { msg: "...", location: Some(Location { line: L,
column: C }) }` for unknown keys, wrong types and malformed endpoints. This
module checks the file itself first (missing, folder, unreadable, not UTF-8,
empty, wrong suffix) and turns zenoh's text into `FILE:L:C: what is wrong`.
"""

from __future__ import annotations

import re
from pathlib import Path

import zenoh

from softtwin.errors import SofttwinError

SUFFIXES = (".json5", ".json", ".yaml", ".yml")

_PEST = re.compile(r"-->\s*(\d+):(\d+).*?=\s*(.+?)(?: at /\S+\.rs:\d+\.)?\s*$", re.S)
_SERDE = re.compile(r'msg: "(.*)", location: Some\(Location \{ line: (\d+), column: (\d+) \}\)', re.S)
_RUST_SOURCE = re.compile(r" at /\S+\.rs:\d+\.?(?=\]|\s|$)")
_LEADING_COMMENTS = re.compile(r"^(?:\s+|//[^\n]*|/\*.*?\*/)*", re.S)
_ENDPOINT = re.compile(r"Endpoints must be of the form [^:]*: (\S*)")


class ZenohConfigFileError(SofttwinError, ValueError):
    """The file cannot make a zenoh.Config; the text is one line with the file, place and cause."""


def load_zenoh_config(path: Path) -> zenoh.Config:
    """The file as a zenoh.Config, or ZenohConfigFileError saying what is wrong and where."""
    _check_file(path)
    try:
        return zenoh.Config.from_file(str(path))
    except Exception as exc:  # zenoh raises a bare ZError with the parser's text
        raise ZenohConfigFileError(explain(path, str(exc))) from None


def _check_file(path: Path) -> None:
    if not path.exists():
        raise ZenohConfigFileError(f"{path}: no such file")
    if path.is_dir():
        raise ZenohConfigFileError(f"{path}: is a folder, not a config file")
    if path.suffix.lower() not in SUFFIXES:
        raise ZenohConfigFileError(f"{path}: a Zenoh config file must end in .json5 (or .json, .yaml)")
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise ZenohConfigFileError(f"{path}: cannot read it ({exc.strerror or exc})") from None
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ZenohConfigFileError(f"{path}: not UTF-8 text (byte {exc.start}); is it a JSON5 file?") from None
    if not text.strip():
        raise ZenohConfigFileError(f"{path}: the file is empty; write at least {{}}")
    body = _LEADING_COMMENTS.sub("", text)
    if body and path.suffix.lower() in (".json5", ".json") and not body.startswith("{"):
        raise ZenohConfigFileError(f"{path}: the top level must be an object {{ ... }}, found {body[:20]!r}")


def explain(path: Path, zenoh_text: str) -> str:
    """Zenoh's error text as `FILE:L:C: cause` (one line, no Rust source paths)."""
    pest = _PEST.search(zenoh_text)
    if pest:
        line, column, expected = pest.group(1), pest.group(2), pest.group(3).strip()
        if expected == "expected EOI":
            expected = "text after the end of the top-level object"
        return f"{path}:{line}:{column}: not valid JSON5 ({expected}){_excerpt(path, int(line))}"
    serde = _SERDE.search(zenoh_text)
    if serde:
        message = serde.group(1).replace('\\"', '"').replace("\\'", "'")
        line = int(serde.group(2))
        return f"{path}:{line}:{serde.group(3)}: {_cause(message)}{_excerpt(path, line)}"
    return f"{path}: {_cause(zenoh_text)}"


def plain(zenoh_text: str) -> str:
    """Zenoh's error text on one line, without the Rust source locations it appends."""
    return " ".join(_RUST_SOURCE.sub("", zenoh_text).split())


def _cause(message: str) -> str:
    message = plain(message)
    endpoint = _ENDPOINT.search(message)
    if endpoint:
        return (f"endpoint {endpoint.group(1)!r} is not <protocol>/<address>; "
                "write it like tcp/192.168.1.10:7447")
    if message.startswith("unknown field"):
        return "unknown key" + message[len("unknown field"):]
    if message.startswith("unknown variant"):
        return "unknown value" + message[len("unknown variant"):]
    if message.startswith("invalid type"):
        return "wrong type" + message[len("invalid type"):]
    return message


def _excerpt(path: Path, line: int) -> str:
    try:
        lines = path.read_text(encoding="utf-8").splitlines()
    except (OSError, UnicodeDecodeError):
        return ""
    if not 1 <= line <= len(lines):
        return ""
    text = lines[line - 1].strip()
    if not text:
        return ""
    return f" in: {text[:60] + '...' if len(text) > 60 else text}"
