"""Fixtures of the message-layer tests: registries, random messages, mcap_ros2 reference."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from softtwin.msgs import SchemaRegistry, schemas_root
from softtwin.msgs._prims import PRIMS

DATA = Path(__file__).resolve().parents[1] / "data" / "msgs"
REPO = Path(__file__).resolve().parents[2]

_TEXT = ["", "a", "base_link", "ünïcødé ✓", "日本語", "emoji 🤖", "x" * 37, "tab\tand space"]


@pytest.fixture(scope="session")
def registry() -> SchemaRegistry:
    return SchemaRegistry.default()


@pytest.fixture(scope="session")
def test_registry() -> SchemaRegistry:
    """The shipped types plus the test types of tests/data/msgs (st_test_msgs)."""
    return SchemaRegistry([schemas_root(), DATA])


def _random_scalar(rng, prim_name):
    prim = PRIMS[prim_name]
    if prim.kind == "b":
        return bool(rng.integers(2))
    if prim.kind == "f":
        v = float(rng.normal() * 1e3)
        return float(np.float32(v)) if prim.size == 4 else v
    lo, hi = prim.lo, prim.hi
    if prim_name == "char":
        hi = 127  # mcap_ros2 reads char as int8
    return int(rng.integers(lo, hi, endpoint=True, dtype=np.uint64 if lo == 0 else np.int64))


def _random_string(rng, bound):
    s = _TEXT[int(rng.integers(len(_TEXT)))]
    if bound is not None:
        s = s.encode()[:bound].decode(errors="ignore")
    return s


def random_message(reg: SchemaRegistry, type_name: str, rng, empty: bool = False, max_len: int = 6) -> dict:
    """A message with every field set; arrays are numpy arrays (empty ones if ``empty``)."""
    mdef = reg.definition(type_name)
    msg: dict = {}
    for f in mdef.fields:
        t = f.type
        if t.array == "fixed":
            n = t.array_size
        elif empty:
            n = 0
        else:
            n = int(rng.integers(0, (t.array_size if t.array == "bounded" else max_len) + 1))
        if not t.is_primitive:
            if t.is_array:
                msg[f.name] = [random_message(reg, t.base, rng, empty, max_len) for _ in range(n)]
            else:
                msg[f.name] = random_message(reg, t.base, rng, empty, max_len)
        elif t.is_string:
            if t.is_array:
                msg[f.name] = [_random_string(rng, t.string_bound) for _ in range(n)]
            else:
                msg[f.name] = _random_string(rng, t.string_bound)
        elif t.is_array:
            prim = PRIMS[t.base]
            msg[f.name] = np.array([_random_scalar(rng, t.base) for _ in range(n)], dtype=prim.dtype)
        else:
            msg[f.name] = _random_scalar(rng, t.base)
    return msg


def to_plain(value):
    """Numpy arrays -> lists (mcap_ros2 refuses numpy), recursively; uint8 arrays -> bytes."""
    if isinstance(value, dict):
        return {k: to_plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [to_plain(v) for v in value]
    if isinstance(value, np.ndarray):
        return value.tolist()
    return value


def from_ros(obj):
    """An mcap_ros2 decoded object -> plain dict/list structure."""
    if hasattr(obj, "__slots__") and not isinstance(obj, (bytes, str)):
        return {k: from_ros(getattr(obj, k)) for k in obj.__slots__}
    if isinstance(obj, (list, tuple)):
        return [from_ros(v) for v in obj]
    if isinstance(obj, bytes):
        return list(obj)
    return obj


def assert_same(a, b, path="msg"):
    """Deep equality where numpy arrays, lists and bytes compare by value."""
    if isinstance(a, dict) or isinstance(b, dict):
        assert isinstance(a, dict) and isinstance(b, dict), path
        assert set(a) == set(b), f"{path}: keys {sorted(a)} != {sorted(b)}"
        for k in a:
            assert_same(a[k], b[k], f"{path}.{k}")
        return
    if isinstance(a, (np.ndarray, list, tuple, bytes)) or isinstance(b, (np.ndarray, list, tuple, bytes)):
        la, lb = to_plain(list(a) if isinstance(a, bytes) else a), to_plain(list(b) if isinstance(b, bytes) else b)
        assert len(la) == len(lb), f"{path}: length {len(la)} != {len(lb)}"
        for i, (x, y) in enumerate(zip(la, lb)):
            assert_same(x, y, f"{path}[{i}]")
        return
    assert a == b, f"{path}: {a!r} != {b!r}"


@pytest.fixture(scope="session")
def helpers():
    class H:
        pass

    h = H()
    h.random_message = random_message
    h.to_plain = to_plain
    h.from_ros = from_ros
    h.assert_same = assert_same
    return h
