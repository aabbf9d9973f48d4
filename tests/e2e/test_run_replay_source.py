"""`softtwin run --source replay:FILE` reruns the live stages on a recording's sensor frames."""

from __future__ import annotations

import json

import pytest

from softtwin.bus.ports import free_port
from softtwin.pipeline.model_setup import ensure_model
from softtwin.profiles import load_profile
from st_helpers import run_softtwin

pytestmark = pytest.mark.e2e


def flags() -> list[str]:
    return ["--no-multicast", "--listen", f"tcp/127.0.0.1:{free_port()}"]


def test_run_with_a_replay_source(tmp_path):
    model, _ = ensure_model(load_profile("bellows-finger"), tmp_path / "m.onnx", n=300, say=lambda _m: None)
    rec = tmp_path / "src.mcap"
    demo = run_softtwin("demo", "--duration", "2", "--mesh-vertices", "1000", "--no-camera", "--model", str(model),
                        "-o", str(rec), "--json", *flags(), cwd=tmp_path)
    assert demo.returncode == 0, demo.stderr
    frames = json.loads(demo.stdout)["stages"][0]["out"]
    result = run_softtwin("run", "--source", f"replay:{rec}", "--duration", "6", "--mesh-vertices", "1000",
                          "--model", str(model), *flags(), cwd=tmp_path)
    assert result.returncode == 0, result.stderr
    assert "Traceback" not in result.stderr
    summary = json.loads(result.stdout.strip().splitlines()[-1])
    assert summary["ffnn"]["in"] >= 0.9 * frames, (summary, frames)
    assert summary["shape"]["out"] == summary["ffnn"]["out"] > 0
    bad = run_softtwin("run", "--source", f"replay:{tmp_path / 'missing.mcap'}", "--duration", "1", *flags())
    assert bad.returncode == 2 and "Traceback" not in bad.stderr
