"""ROS 2 ``.msg`` parser, dependency resolution and MCAP ``ros2msg`` schema text.

The syntax is the one of ROS 2 ``rosidl_adapter``: one ``TYPE NAME [DEFAULT]`` field or
``TYPE NAME=VALUE`` constant per line, ``#`` starts a comment, types are primitives,
``pkg/Name`` or ``Name`` (same package), with ``[]``, ``[N]`` or ``[<=N]`` array suffixes and
``string<=N`` bounded strings.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from typing import Any, Callable, Iterable

from .errors import SchemaError

# name -> (struct code, size); "string"/"wstring" have no fixed size.
PRIMITIVES: dict[str, tuple[str, int]] = {
    "bool": ("?", 1), "byte": ("B", 1), "char": ("B", 1),
    "int8": ("b", 1), "uint8": ("B", 1), "int16": ("h", 2), "uint16": ("H", 2),
    "int32": ("i", 4), "uint32": ("I", 4), "int64": ("q", 8), "uint64": ("Q", 8),
    "float32": ("f", 4), "float64": ("d", 8),
}
STRING_TYPES = ("string", "wstring")

_PKG_RE = re.compile(r"^(?!.*__)(?!.*_$)[a-z][a-z0-9_]*$")
_FIELD_RE = _PKG_RE
_MSG_RE = re.compile(r"^[A-Z][A-Za-z0-9]*$")
_CONST_RE = re.compile(r"^[A-Z]([A-Z0-9_]?[A-Z0-9]+)*$")
_TYPE_RE = re.compile(
    r"^(?P<base>[A-Za-z][A-Za-z0-9_]*(?:/[A-Za-z][A-Za-z0-9_]*)?)"
    r"(?:<=(?P<sbound>\d+))?"
    r"(?:\[(?P<abound><=)?(?P<asize>\d*)\])?$"
)
SEPARATOR = "=" * 80


def int_range(prim: str) -> tuple[int, int] | None:
    """(min, max) of an integer primitive, None for the others."""
    if prim in ("byte", "char"):
        return 0, 255
    m = re.fullmatch(r"(u?)int(8|16|32|64)", prim)
    if not m:
        return None
    bits = int(m.group(2))
    return (0, 2**bits - 1) if m.group(1) else (-(2 ** (bits - 1)), 2 ** (bits - 1) - 1)


def normalize_type_name(name: str) -> str:
    """"pkg/Name" or "pkg/msg/Name" -> "pkg/msg/Name"; raises SchemaError otherwise."""
    parts = name.split("/") if isinstance(name, str) else []
    if len(parts) == 3 and parts[1] == "msg":
        parts = [parts[0], parts[2]]
    if len(parts) != 2 or not _PKG_RE.match(parts[0]) or not _MSG_RE.match(parts[1]):
        raise SchemaError(f"invalid message type name {name!r} (expected 'pkg/msg/Name')")
    return f"{parts[0]}/msg/{parts[1]}"


def short_type_name(name: str) -> str:
    """"pkg/msg/Name" -> "pkg/Name"."""
    pkg, _, msg = normalize_type_name(name).split("/")
    return f"{pkg}/{msg}"


@dataclass(frozen=True)
class FieldType:
    """Type of a field: ``base`` is a primitive name or a canonical "pkg/msg/Name"."""

    base: str
    string_bound: int | None = None
    array: str | None = None  # None, "fixed", "bounded" or "unbounded"
    array_size: int | None = None

    @property
    def is_primitive(self) -> bool:
        return "/" not in self.base

    @property
    def is_string(self) -> bool:
        return self.base in STRING_TYPES

    @property
    def is_array(self) -> bool:
        return self.array is not None

    def element(self) -> "FieldType":
        """The type of one element (self if not an array)."""
        return FieldType(self.base, self.string_bound)

    def __str__(self) -> str:
        s = short_type_name(self.base) if not self.is_primitive else self.base
        if self.string_bound is not None:
            s += f"<={self.string_bound}"
        if self.array == "fixed":
            s += f"[{self.array_size}]"
        elif self.array == "bounded":
            s += f"[<={self.array_size}]"
        elif self.array == "unbounded":
            s += "[]"
        return s


@dataclass(frozen=True)
class Field:
    name: str
    type: FieldType
    default: Any = None  # parsed .msg default (None: the type's zero value)


@dataclass(frozen=True)
class Constant:
    name: str
    type: FieldType
    value: Any


@dataclass(frozen=True)
class MessageDef:
    """A parsed ``.msg`` file: ``package``/``name``, fields, constants and the original text."""

    package: str
    name: str
    fields: tuple[Field, ...]
    constants: tuple[Constant, ...]
    text: str

    @property
    def type_name(self) -> str:
        return f"{self.package}/msg/{self.name}"

    @property
    def short_name(self) -> str:
        return f"{self.package}/{self.name}"

    def constant_values(self) -> dict[str, Any]:
        return {c.name: c.value for c in self.constants}

    def dependencies(self) -> list[str]:
        """Canonical names of the directly referenced message types, in field order."""
        out: list[str] = []
        for f in self.fields:
            if not f.type.is_primitive and f.type.base not in out:
                out.append(f.type.base)
        return out


def parse_type(type_string: str, package: str) -> FieldType:
    """Parse a field type such as ``float64[<=3]``, ``string<=8[]`` or ``std_msgs/Header``."""
    m = _TYPE_RE.match(type_string)
    if not m:
        raise SchemaError(f"invalid type {type_string!r}")
    base, sbound = m.group("base"), m.group("sbound")
    if base in ("time", "duration"):
        raise SchemaError(f"legacy type {base!r} is not supported; use builtin_interfaces/Time")
    if base in PRIMITIVES or base in STRING_TYPES:
        pass
    elif "/" in base:
        base = normalize_type_name(base)
    elif _MSG_RE.match(base):
        base = normalize_type_name(f"{package}/{base}")
    else:
        raise SchemaError(f"unknown primitive type {base!r}")
    if sbound is not None:
        if base not in STRING_TYPES or int(sbound) <= 0:
            raise SchemaError(f"invalid bounded string type {type_string!r}")
        sbound = int(sbound)
    array, size = None, None
    if m.group("asize") is not None or m.group("abound") is not None:
        digits = m.group("asize")
        if m.group("abound"):
            array = "bounded"
        elif digits:
            array = "fixed"
        else:
            array = "unbounded"
        if array != "unbounded":
            if not digits or int(digits) <= 0:
                raise SchemaError(f"invalid array size in {type_string!r}")
            size = int(digits)
    return FieldType(base, sbound, array, size)


def _split_string_array(text: str) -> list[str]:
    items: list[str] = []
    i, n = 0, len(text)
    while i < n:
        while i < n and text[i] == " ":
            i += 1
        if i >= n:
            break
        if text[i] in "\"'":
            q, j = text[i], i + 1
            while j < n and not (text[j] == q and text[j - 1] != "\\"):
                j += 1
            if j >= n:
                raise SchemaError(f"unterminated string in [{text}]")
            items.append(text[i + 1 : j].replace("\\" + q, q))
            i = j + 1
        else:
            j = text.find(",", i)
            j = n if j < 0 else j
            items.append(text[i:j].strip())
            i = j
        while i < n and text[i] == " ":
            i += 1
        if i < n:
            if text[i] != ",":
                raise SchemaError(f"expected ',' in [{text}]")
            i += 1
    return items


def parse_value(ftype: FieldType, text: str) -> Any:
    """Parse a default or constant value of a primitive (or primitive array) type."""
    if not ftype.is_primitive:
        raise SchemaError(f"type {ftype} cannot have a default value")
    if ftype.is_array:
        if not (text.startswith("[") and text.endswith("]")):
            raise SchemaError(f"array value {text!r} must be written [a, b, ...]")
        inner = text[1:-1].strip()
        if ftype.is_string:
            items = _split_string_array(inner)
        else:
            items = [s.strip() for s in inner.split(",")] if inner else []
        n = len(items)
        if (ftype.array == "fixed" and n != ftype.array_size) or (
            ftype.array == "bounded" and n > ftype.array_size
        ):
            raise SchemaError(f"array value {text!r} does not fit {ftype}")
        return [parse_value(ftype.element(), s) for s in items]
    base = ftype.base
    if base == "bool":
        low = text.lower()
        if low not in ("true", "false", "1", "0"):
            raise SchemaError(f"bool value must be true/false/1/0, not {text!r}")
        return low in ("true", "1")
    if base in ("float32", "float64"):
        try:
            return float(text)
        except ValueError:
            raise SchemaError(f"invalid {base} value {text!r}") from None
    if base in STRING_TYPES:
        if len(text) >= 2 and text[0] == text[-1] and text[0] in "\"'":
            text = text[1:-1].replace("\\" + text[0], text[0])
        if ftype.string_bound is not None and len(text) > ftype.string_bound:
            raise SchemaError(f"string value {text!r} longer than {ftype.string_bound}")
        return text
    lo, hi = int_range(base)
    try:
        value = int(text, 0)
    except ValueError:
        raise SchemaError(f"invalid {base} value {text!r}") from None
    if not lo <= value <= hi:
        raise SchemaError(f"{base} value {value} outside [{lo}, {hi}]")
    return value


def parse_msg(package: str, name: str, text: str) -> MessageDef:
    """Parse the text of ``<package>/msg/<name>.msg``; raises SchemaError with the line."""
    if not _PKG_RE.match(package) or not _MSG_RE.match(name):
        raise SchemaError(f"invalid message type name {package}/{name}")
    fields: list[Field] = []
    constants: list[Constant] = []
    seen: set[str] = set()
    for lineno, raw in enumerate(text.splitlines(), 1):
        line = raw.replace("\t", " ")
        hash_at = line.find("#")
        line = (line[:hash_at] if hash_at >= 0 else line).strip()
        if not line:
            continue
        try:
            type_string, _, rest = line.partition(" ")
            rest = rest.strip()
            if not rest:
                raise SchemaError(f"missing field name after type {type_string!r}")
            ftype = parse_type(type_string, package)
            if "=" in rest:
                cname, _, value = rest.partition("=")
                cname, value = cname.strip(), value.strip()
                if not _CONST_RE.match(cname):
                    raise SchemaError(f"invalid constant name {cname!r}")
                if not ftype.is_primitive or ftype.is_array:
                    raise SchemaError(f"constant {cname} must have a primitive type")
                if cname in seen:
                    raise SchemaError(f"duplicate name {cname!r}")
                seen.add(cname)
                constants.append(Constant(cname, ftype, parse_value(ftype, value)))
                continue
            fname, _, default_text = rest.partition(" ")
            default_text = default_text.strip()
            if not _FIELD_RE.match(fname):
                raise SchemaError(f"invalid field name {fname!r}")
            if fname in seen:
                raise SchemaError(f"duplicate name {fname!r}")
            seen.add(fname)
            default = parse_value(ftype, default_text) if default_text else None
            fields.append(Field(fname, ftype, default))
        except SchemaError as e:
            raise SchemaError(f"{package}/msg/{name}.msg line {lineno}: {e}: {raw.strip()!r}") from None
    return MessageDef(package, name, tuple(fields), tuple(constants), text)


def resolve_dependencies(
    root: str, lookup: Callable[[str], MessageDef | None]
) -> list[MessageDef]:
    """All transitive dependencies of ``root`` (pre-order, each once, root excluded).

    Raises SchemaError for an unknown type or a cycle.
    """
    order: list[MessageDef] = []
    done: set[str] = {root}

    def visit(name: str, stack: tuple[str, ...]) -> None:
        mdef = lookup(name)
        if mdef is None:
            via = " -> ".join(stack) if stack else name
            raise SchemaError(f"unknown message type {name} (needed by {via})")
        for dep in mdef.dependencies():
            if dep in stack or dep == name:
                raise SchemaError(f"recursive message definition: {' -> '.join(stack + (name, dep))}")
            if dep not in done:
                done.add(dep)
                dep_def = lookup(dep)
                if dep_def is not None:
                    order.append(dep_def)
                visit(dep, stack + (name,))

    visit(root, ())
    return order


def schema_text(root: MessageDef, deps: Iterable[MessageDef]) -> str:
    """The ``ros2msg`` schema text as rosbag2 writes it into MCAP.

    The root definition, then for each dependency a line of 80 ``=``, ``MSG: pkg/Name`` and the
    dependency's definition. Foxglove, Rerun and mcap_ros2 need every transitive dependency.
    """
    parts = [root.text.strip("\n") + "\n"]
    for dep in deps:
        parts.append(f"{SEPARATOR}\nMSG: {dep.short_name}\n{dep.text.strip(chr(10))}\n")
    return "".join(parts)
