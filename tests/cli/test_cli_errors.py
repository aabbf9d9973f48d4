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


def test_a_refused_config_value_is_a_softtwin_error_and_a_value_error():
    from softtwin.errors import ConfigError
    from softtwin.replay.player import ReplayConfig

    assert issubclass(ConfigError, SofttwinError) and issubclass(ConfigError, ValueError)
    with pytest.raises(ConfigError, match="rate must be between"):
        ReplayConfig(rate=1000)


def test_a_bad_flag_refused_by_its_config_is_one_line(capsys, tmp_path):
    assert cli_main.main(["replay", "--rate", "1000", str(tmp_path / "x.mcap")]) == 2
    err = capsys.readouterr().err.strip()
    assert "rate must be between 0.01 and 100" in err and len(err.splitlines()) == 1, err


def test_a_value_error_below_a_command_is_a_bug_with_its_traceback(monkeypatch, tmp_path):
    """The command catches the config's own error, not every ValueError: a bug there is not a one-line error."""
    from softtwin.cli import replay as replay_cli

    def broken(**_kw):
        raise ValueError("a bug in the config")
    monkeypatch.setattr(replay_cli, "ReplayConfig", broken)
    with pytest.raises(ValueError, match="a bug in the config"):
        cli_main.main(["replay", str(tmp_path / "x.mcap")])
