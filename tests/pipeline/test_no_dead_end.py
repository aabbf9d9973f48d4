"""A newcomer in a folder without a model: `run` on the virtual actuator trains one (saying so), the rest say how."""

from __future__ import annotations

import json

import pytest

from softtwin.bus.ports import free_port
from softtwin.cli.main import main


def _bus() -> list[str]:
    return ["--no-multicast", "--listen", f"tcp/127.0.0.1:{free_port()}"]


@pytest.mark.parametrize("argv", [["stage", "ffnn"], ["run", "--source", "serial:/dev/null-softtwin"],
                                  ["run", "--model", "absent.onnx"]], ids=["stage ffnn", "run serial", "run --model"])
def test_no_model_says_which_command_makes_one(argv, tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    assert main([*argv, "--duration", "0.5", *_bus()]) == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1, lines
    assert "not found" in lines[0] and "softtwin demo" in lines[0] and "softtwin calibrate cal.npz -o" in lines[0]
    assert not (tmp_path / "models").exists()


@pytest.mark.e2e  # trains the default model (~25 s on 2 cores), then runs over Zenoh on loopback
def test_run_on_the_virtual_actuator_trains_the_missing_model_as_the_demo_does(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    assert main(["run", "--duration", "1.5", "--stages", "ffnn,shape", "--rate", "50", *_bus()]) == 0
    captured = capsys.readouterr()
    assert "training one on the virtual actuator as `softtwin demo` does" in captured.err
    assert (tmp_path / "models" / "bellows-finger.onnx").is_file()
    assert (tmp_path / "models" / "bellows-finger.card.json").is_file()
    summary = json.loads(captured.out.strip().splitlines()[-1])
    assert summary["ffnn"]["out"] > 0 and summary["shape"]["out"] > 0
