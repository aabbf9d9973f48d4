import pytest

from softtwin import keys
from softtwin.ids import InvalidRobotIdError, validate_robot_id

HOSTILE = ["a/**", "../x", "$*", "", "a" * 65, "A", "f 1", "*", "**", "a/b", "..", "x$", "f1\n", "é", "a?b", "a#b"]


@pytest.mark.parametrize("robot", HOSTILE)
def test_hostile_robot_ids_refused(robot):
    with pytest.raises(InvalidRobotIdError, match="robot id"):
        validate_robot_id(robot)
    with pytest.raises(InvalidRobotIdError):
        keys.data_key(robot, "armature")
    with pytest.raises(InvalidRobotIdError):
        keys.robot_keys(robot)


def test_non_string_robot_id_refused():
    with pytest.raises(InvalidRobotIdError, match="string"):
        validate_robot_id(None)


def test_good_ids():
    for robot in ("f1", "finger-1", "a" * 64, "0", "bellows_finger"):
        assert validate_robot_id(robot) == robot


def test_key_builders():
    assert keys.data_key("f1", "armature") == "softtwin/f1/armature"
    assert keys.data_key("f1", "sensors/raw") == "softtwin/f1/sensors/raw"
    assert keys.diag_key("f1", "ffnn") == "softtwin/f1/diag/ffnn"
    assert keys.control_key("recorder", "stop") == "softtwin/@ctl/recorder/stop"
    assert keys.status_key("replay") == "softtwin/@status/replay"
    assert keys.parse_data_key("softtwin/f1/sensors/raw") == ("f1", "sensors/raw")
    assert keys.parse_data_key("softtwin/@ctl/recorder/stop") is None
    assert keys.parse_data_key("other/f1/x") is None


def test_unknown_stream_and_bad_names():
    with pytest.raises(keys.InvalidKey, match="unknown stream"):
        keys.data_key("f1", "nonsense")
    with pytest.raises(keys.InvalidKey):
        keys.control_key("recorder", "st*p")
    with pytest.raises(keys.InvalidKey):
        keys.custom_data_key("f1", "a/**")
    assert keys.custom_data_key("f1", "bench/x") == "softtwin/f1/bench/x"


def test_stream_table_is_consistent(registry):
    for s in keys.STREAMS:
        assert s.type_name in registry.type_names(), s
        assert s.rate_hz >= 0
    assert keys.stream("diag/ffnn").type_name == keys.DIAG_TYPE
    assert keys.DIAG_TYPE in registry.type_names()


def test_ctl_keys_not_matched_by_data_wildcard():
    import zenoh

    data = zenoh.KeyExpr(keys.ALL_DATA)
    assert not data.intersects(zenoh.KeyExpr(keys.control_key("recorder", "stop")))
    assert not data.intersects(zenoh.KeyExpr(keys.status_key("recorder")))
    assert data.intersects(zenoh.KeyExpr(keys.data_key("f1", "armature")))
