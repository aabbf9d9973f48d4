"""The CLI prints one line for a softtwin error or an OSError (with its path), and a traceback for a bug."""

from __future__ import annotations

import pytest

from softtwin.cli import main as cli_main
from softtwin.errors import SofttwinError
from softtwin.ids import InvalidRobotIdError
from softtwin.mcapio.records import CorruptRecordError, RecordingError
from softtwin.record.writer import DiskFullError, TypeChangedError


def test_every_named_error_is_a_softtwin_error_and_keeps_its_builtin():
    assert issubclass(InvalidRobotIdError, SofttwinError) and issubclass(InvalidRobotIdError, ValueError)
    assert issubclass(DiskFullError, SofttwinError) and issubclass(DiskFullError, OSError)
    assert issubclass(TypeChangedError, SofttwinError) and issubclass(CorruptRecordError, SofttwinError)
    assert issubclass(RecordingError, SofttwinError)


def _run_with(monkeypatch, exc: BaseException) -> int:
    def boom(_args):
        raise exc
    parser = cli_main.build_parser()
    real = parser.parse_args

    def parse(argv=None):
        args = real(argv)
        args.run = boom
        return args
    monkeypatch.setattr(cli_main, "build_parser", lambda: parser)
    monkeypatch.setattr(parser, "parse_args", parse)
    return cli_main.main(["info", "x.mcap"])


def test_a_softtwin_error_is_one_line(monkeypatch, capsys):
    assert _run_with(monkeypatch, RecordingError("x.mcap: not an MCAP file")) == 2
    err = capsys.readouterr().err
    assert err.strip() == "softtwin info: error: x.mcap: not an MCAP file"


def test_an_os_error_names_the_path(monkeypatch, capsys):
    assert _run_with(monkeypatch, FileNotFoundError(2, "No such file or directory", "x.mcap")) == 2
    assert capsys.readouterr().err.strip() == "softtwin info: error: x.mcap: No such file or directory"


def test_a_bug_keeps_its_traceback(monkeypatch):
    with pytest.raises(ValueError, match="a bug"):
        _run_with(monkeypatch, ValueError("a bug"))
