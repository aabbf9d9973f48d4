"""A short demo recording shared by the view tests (made once per session: the demo takes a while)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from softtwin.bus.ports import free_port


@pytest.fixture(scope="session")
def demo_recording(tmp_path_factory) -> Path:
    from softtwin.pipeline.model_setup import ensure_model
    from softtwin.profiles import load_profile

    tmp = tmp_path_factory.mktemp("view")
    model, _card = ensure_model(load_profile("bellows-finger"), tmp / "m.onnx", n=200, say=lambda _m: None)
    out = tmp / "demo.mcap"
    subprocess.run([sys.executable, "-m", "softtwin", "demo", "--duration", "3", "--mesh-vertices", "1000",
                    "--model", str(model), "-o", str(out), "--no-multicast",
                    "--listen", f"tcp/127.0.0.1:{free_port()}"], cwd=tmp, check=True, capture_output=True, timeout=120)
    assert out.exists()
    return out
