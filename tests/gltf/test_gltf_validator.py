"""The rigs softtwin exports as .glb pass the Khronos glTF-Validator with no error and no warning.

The .glb is the one `softtwin demo` and `softtwin reprocess` attach to recordings and `softtwin gateway
--websocket` serves (`rig_to_glb_bytes(mesh_rig(profile))`), for both built-in profiles. The
validator is the npm package `gltf-validator` pinned in `tests/gltf/package.json` + lock, installed by
`.ci/run` with `npm ci` into `tests/gltf/node_modules` and run with Debian's Node; it is looked up
there, never on PATH.
"""

from __future__ import annotations

import json
import shutil
import subprocess
from pathlib import Path

import pytest

from softtwin.profiles import load_profile
from softtwin.rigs import mesh_rig
from softtwin.skin.gltf import rig_to_glb_bytes

HERE = Path(__file__).resolve().parent
VALIDATOR = HERE / "node_modules" / "gltf-validator" / "package.json"
SCRIPT = HERE / "validate.mjs"
NODE = Path("/usr/bin/node") if Path("/usr/bin/node").exists() else None


def _node() -> str:
    node = str(NODE) if NODE else shutil.which("node")
    if node is None:
        pytest.skip("node is not installed (apt-get install nodejs): gltf-validator cannot run")
    if not VALIDATOR.exists():
        pytest.skip("gltf-validator is not installed (npm ci --prefix tests/gltf)")
    return node


@pytest.mark.parametrize("profile_name, vertices", [("bellows-finger", None), ("bellows-finger", 2000),
                                                     ("flex-finger", None), ("flex-finger", 2000)])
def test_exported_rig_passes_the_gltf_validator(tmp_path, profile_name, vertices):
    node = _node()
    rig = mesh_rig(load_profile(profile_name), vertices=vertices)
    glb = tmp_path / f"{profile_name}-rig.glb"
    glb.write_bytes(rig_to_glb_bytes(rig))

    out = subprocess.run([node, str(SCRIPT), str(glb)], capture_output=True, text=True, timeout=120, cwd=HERE)
    assert out.returncode == 0, out.stderr
    report = json.loads(out.stdout.strip().splitlines()[-1])
    errors = [m for m in report["messages"] if m["severity"] == 0]
    assert report["numErrors"] == 0, errors
    assert report["numWarnings"] == 0, report["messages"]
    # the validator read what softtwin wrote: one skinned mesh with the rig's joints
    assert report["info"]["totalVertexCount"] == rig.n_vertices
    assert report["info"]["hasSkins"] is True


def test_validator_reports_errors_on_a_broken_glb(tmp_path):
    """The check can fail: a glb whose accessor points past its buffer is an error to the validator."""
    node = _node()
    data = bytearray(rig_to_glb_bytes(mesh_rig(load_profile("bellows-finger"), vertices=2000)))
    json_len = int.from_bytes(data[12:16], "little")
    doc = json.loads(data[20:20 + json_len])
    doc["accessors"][0]["count"] *= 1000
    text = json.dumps(doc, separators=(",", ":")).encode()
    text += b" " * (-len(text) % 4)
    broken = data[:12] + len(text).to_bytes(4, "little") + data[16:20] + text + data[20 + json_len:]
    broken[8:12] = len(broken).to_bytes(4, "little")
    glb = tmp_path / "broken.glb"
    glb.write_bytes(bytes(broken))

    out = subprocess.run([node, str(SCRIPT), str(glb)], capture_output=True, text=True, timeout=120, cwd=HERE)
    assert out.returncode == 0, out.stderr
    report = json.loads(out.stdout.strip().splitlines()[-1])
    assert report["numErrors"] > 0
