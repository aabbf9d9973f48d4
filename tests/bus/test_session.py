import json
import time

import pytest

from softtwin.bus.session import BusConfig, BusConfigError


def test_flags_validated():
    with pytest.raises(BusConfigError, match="mode"):
        BusConfig(mode="bogus")
    with pytest.raises(BusConfigError, match="protocol"):
        BusConfig(connect=("127.0.0.1:7447",))
    with pytest.raises(BusConfigError, match="client"):
        BusConfig(mode="client", multicast=False)


def test_default_config_is_loopback_peer_with_timestamps():
    conf = BusConfig().to_zenoh()
    assert json.loads(conf.get_json("mode")) == "peer"
    assert json.loads(conf.get_json("listen/endpoints")) == ["tcp/127.0.0.1:0"]
    assert json.loads(conf.get_json("timestamping/enabled")) is True
    assert json.loads(conf.get_json("scouting/multicast/interface")) == "lo"


def test_bad_config_file(tmp_path):
    bad = tmp_path / "z.json5"
    bad.write_text("{ this is not json5")
    with pytest.raises(BusConfigError, match="cannot load Zenoh config"):
        BusConfig(zenoh_config=bad).to_zenoh()


def test_samples_carry_timestamps(zenoh_pair):
    a, b, _ = zenoh_pair
    got = []
    sub = b.declare_subscriber("softtwin/t/x", lambda s: got.append(s.timestamp))
    pub = a.declare_publisher("softtwin/t/x")
    deadline = time.monotonic() + 5
    while not pub.matching_status.matching and time.monotonic() < deadline:
        time.sleep(0.01)
    pub.put(b"1")
    while not got and time.monotonic() < deadline:
        time.sleep(0.01)
    assert got and got[0] is not None
    assert abs(got[0].get_time_as_ntp64().as_nanos() - time.time_ns()) < 5e9
    sub.undeclare()
