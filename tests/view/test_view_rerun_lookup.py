"""The viewer's `rerun` binary is found through the installed packages, never on PATH."""

from __future__ import annotations

import builtins
import os
import sys

from softtwin.view import serve


def _without_rerun_cli(monkeypatch):
    real_import = builtins.__import__

    def fake_import(name, *args, **kwargs):
        if name == "rerun_cli":
            raise ImportError(name)
        return real_import(name, *args, **kwargs)
    monkeypatch.setattr(builtins, "__import__", fake_import)


def test_the_package_binary_comes_first():
    exe = serve.rerun_executable()
    assert exe is not None and os.access(exe, os.X_OK) and "rerun_cli" in exe


def test_without_the_package_the_binary_beside_the_interpreter_not_path(monkeypatch, tmp_path):
    _without_rerun_cli(monkeypatch)
    on_path = tmp_path / "path"
    on_path.mkdir()
    (on_path / "rerun").write_text("#!/bin/sh\n")
    (on_path / "rerun").chmod(0o755)
    monkeypatch.setenv("PATH", str(on_path))
    venv_bin = tmp_path / "venv" / "bin"
    venv_bin.mkdir(parents=True)
    monkeypatch.setattr(sys, "executable", str(venv_bin / "python"))
    assert serve.rerun_executable() is None          # a `rerun` on PATH is not taken
    (venv_bin / "rerun").write_text("#!/bin/sh\n")
    (venv_bin / "rerun").chmod(0o755)
    assert serve.rerun_executable() == str(venv_bin / "rerun")
