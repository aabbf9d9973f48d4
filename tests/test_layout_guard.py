"""The source root is `platform/`, which must never become a package shadowing the stdlib."""

from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_no_platform_init():
    assert not (ROOT / "platform" / "__init__.py").exists(), "platform/__init__.py shadows the stdlib platform module"


def test_stdlib_platform_works_under_pytest():
    import platform

    assert platform.system()
    assert hasattr(platform, "python_version")


def test_no_module_named_after_a_dependency():
    banned = {"zenoh", "mcap", "serial", "numpy", "scipy", "onnx", "onnxruntime", "rerun", "paho", "platform"}
    for path in (ROOT / "platform" / "softtwin").rglob("*.py"):
        assert path.stem not in banned, f"{path} is named after a dependency"
