"""Every module the WebXR page imports is there (vendored three.js) and installs as package data, so
`pip install .` + `softtwin gateway --websocket` serves a page that loads."""

from __future__ import annotations

import fnmatch
import json
import re
import tomllib
from pathlib import Path, PurePosixPath

from softtwin.gateway.websocket import bundled_webxr_dir

ROOT = Path(__file__).resolve().parents[2]
_IMPORT = re.compile(r"""(?:^|[\s;])(?:import|export)\s[^'"]*?from\s*['"]([^'"]+)['"]"""
                     r"""|import\(\s*['"]([^'"]+)['"]\s*\)""", re.M)


def _import_map(page: Path) -> dict[str, str]:
    text = (page / "index.html").read_text()
    block = re.search(r'<script type="importmap">(.*?)</script>', text, re.S)
    assert block, "index.html has no import map"
    return json.loads(block.group(1))["imports"]


def _resolve(spec: str, importer: PurePosixPath, imports: dict[str, str]) -> PurePosixPath:
    if spec.startswith("."):
        parts = []
        for part in (importer.parent / spec).parts:
            if part == "..":
                parts.pop()
            elif part != ".":
                parts.append(part)
        return PurePosixPath(*parts)
    if spec in imports:
        return _resolve(imports[spec], PurePosixPath("index.html"), imports)
    prefix = max((k for k in imports if k.endswith("/") and spec.startswith(k)), key=len, default=None)
    assert prefix is not None, f"{importer} imports {spec!r}, which the import map does not resolve"
    return _resolve(imports[prefix] + spec[len(prefix):], PurePosixPath("index.html"), imports)


def page_modules(page: Path) -> set[PurePosixPath]:
    """The page's module graph from main.js, through the import map, as paths under the page."""
    imports = _import_map(page)
    seen: set[PurePosixPath] = set()
    todo = [PurePosixPath("main.js")]
    while todo:
        mod = todo.pop()
        if mod in seen:
            continue
        seen.add(mod)
        path = page / mod
        assert path.is_file(), f"{mod} is imported but missing from {page}"
        for a, b in _IMPORT.findall(path.read_text()):
            todo.append(_resolve(a or b, mod, imports))
    return seen


def test_every_imported_module_is_vendored_and_packaged():
    """From the source folder: the module graph is complete and the package-data globs cover it; and
    the page the imported package serves (the link itself when editable, the installed copy
    otherwise) holds the same bytes."""
    source = ROOT / "viewers" / "webxr"
    modules = page_modules(source)
    assert PurePosixPath("vendor/three/build/three.core.js") in modules
    assert PurePosixPath("vendor/three/examples/jsm/loaders/GLTFLoader.js") in modules
    globs = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]["package-data"]["softtwin"]
    served = bundled_webxr_dir()
    for mod in (*modules, PurePosixPath("index.html")):
        packaged = f"gateway/webxr/{mod}"
        assert any(fnmatch.fnmatch(packaged, g) for g in globs), f"{packaged} is not in the package data"
        assert (served / mod).read_bytes() == (source / mod).read_bytes(), f"{served / mod} differs from the source"


def test_vendored_three_matches_the_pinned_version():
    page = ROOT / "viewers" / "webxr"
    pinned = json.loads((page / "package.json").read_text())["dependencies"]["three"]
    lock = json.loads((page / "package-lock.json").read_text())["packages"]["node_modules/three"]["version"]
    core = (page / "vendor" / "three" / "build" / "three.core.js").read_text()
    revision = re.search(r"const REVISION = '(\d+)'", core).group(1)
    assert pinned == lock == f"0.{revision}.0"
    assert f"three.js {pinned}" in (page / "index.html").read_text()
