"""--zenoh-config: the file is the base, only flags given override it; errors are one line."""

from __future__ import annotations

import argparse
import json

import pytest

from softtwin.bus.config_file import ZenohConfigFileError, explain, load_zenoh_config
from softtwin.bus.session import BusConfig, BusConfigError
from softtwin.cli.bus_args import add_bus_arguments, bus_config_from_args


def _args(*argv: str) -> argparse.Namespace:
    p = argparse.ArgumentParser()
    add_bus_arguments(p)
    return p.parse_args(argv)


def _get(conf, key):
    return json.loads(conf.get_json(key))


@pytest.fixture()
def client_file(tmp_path):
    path = tmp_path / "robot-host.json5"
    path.write_text("""{
  // the robot host: a client of the router on the storage host
  mode: "client",
  connect: { endpoints: ["tcp/10.77.0.4:7447"] },
  scouting: { multicast: { enabled: false } },
}""")
    return path


def test_file_decides_what_the_flags_leave_out(client_file):
    conf = bus_config_from_args(_args("--zenoh-config", str(client_file))).to_zenoh()
    assert _get(conf, "mode") == "client"
    assert _get(conf, "connect/endpoints") == ["tcp/10.77.0.4:7447"]
    assert _get(conf, "scouting/multicast/enabled") is False
    assert _get(conf, "timestamping/enabled") is True  # softtwin's stamps need it whatever the file says


def test_flags_given_override_the_file(client_file):
    conf = bus_config_from_args(_args("--zenoh-config", str(client_file), "--mode", "peer",
                                      "--connect", "tcp/10.77.0.9:7447", "--listen", "tcp/10.77.0.2:0")).to_zenoh()
    assert _get(conf, "mode") == "peer"
    assert _get(conf, "connect/endpoints") == ["tcp/10.77.0.9:7447"]
    assert _get(conf, "listen/endpoints") == ["tcp/10.77.0.2:0"]


def test_without_a_file_the_defaults_stay_softtwins():
    conf = bus_config_from_args(_args()).to_zenoh()
    assert _get(conf, "mode") == "peer"
    assert _get(conf, "listen/endpoints") == ["tcp/127.0.0.1:0"]
    assert _get(conf, "scouting/multicast/interface") == "lo"
    assert BusConfig(mode=None).mode == "peer"


@pytest.mark.parametrize(("text", "expected"), [
    ('{ mode: "robot" }', "1:9: unknown value `robot`, expected one of `router`, `peer`, `client`"),
    ('{ mode: 7 }', "1:9: wrong type: integer `7`"),
    ('{\n  connect: { endpoints: ["tcp/"] },\n}', "2:"),
    ('{ transport: { unicast: { lowlatency: "on" } } }', "expected a boolean"),
    ('{ mode: "peer" } extra', "not valid JSON5 (text after the end of the top-level object)"),
    ('{ "mode": "peer", "mode": "client" }', "duplicate field `mode`"),
])
def test_zenoh_errors_become_file_line_column_cause(tmp_path, text, expected):
    path = tmp_path / "z.json5"
    path.write_text(text)
    with pytest.raises(ZenohConfigFileError) as err:
        load_zenoh_config(path)
    message = str(err.value)
    assert message.startswith(f"{path}:") and expected in message, message
    assert "\n" not in message and ".rs:" not in message and "Message {" not in message, message


def test_unknown_zenoh_text_is_kept_on_one_line(tmp_path):
    assert (explain(tmp_path / "z.json5", "first\n  second at /x/y/lib.rs:12.")
            == f"{tmp_path / 'z.json5'}: first second")


def test_folder_and_unreadable_file(tmp_path):
    with pytest.raises(ZenohConfigFileError, match="is a folder"):
        load_zenoh_config(tmp_path)
    with pytest.raises(BusConfigError, match="cannot load Zenoh config .*no such file"):
        BusConfig(zenoh_config=tmp_path / "none.json5").to_zenoh()
