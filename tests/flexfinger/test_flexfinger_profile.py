"""The flex-finger profile: loads, describes the station channels and the chamber, and garbage or
impossible variants are refused with a ProfileError naming the problem."""

import copy
import tomllib
from importlib import resources

import pytest

from softtwin.profiles import ProfileError, load_profile
from softtwin.profiles.profile import ChamberSpec, StationSensorSpec, profile_from_dict


def builtin() -> dict:
    return tomllib.loads((resources.files("softtwin.profiles") / "flex-finger.toml").read_text())


def test_flex_finger_loads():
    p = load_profile("flex-finger")
    assert p.robot_id == "flex1" and p.actuator.kind == "single-chamber" and p.markers is None
    assert isinstance(p.sensors, StationSensorSpec) and isinstance(p.actuator, ChamberSpec)
    assert p.sensors.channel_names == ["board_time", "pressure", "strain", "valve_duty", "reference"]
    assert list(p.sensors.units) == ["s", "bar", "V", "1", "bar"]
    assert p.sensors.index("strain") == 2
    assert p.actuator.length_mm == pytest.approx(118.0)
    assert (p.actuator.arc_start_mm, p.actuator.arc_end_mm) == (10.0, 110.0)
    assert p.bone_names[0] == "base" and p.bone_names[-1] == "tip" and len(p.bones) == 12
    assert p.serial.baud == 115200 and p.sensor_rate_hz == 10.0
    assert p.model_path("state").name == "flex-finger-state.onnx"
    assert load_profile("bellows-finger").actuator.kind == "bellows"


def test_unknown_channel_named():
    with pytest.raises(ProfileError, match="no sensor channel 'flow'"):
        load_profile("flex-finger").sensors.index("flow")


def _drop(d, section, key):
    del d[section][key]


@pytest.mark.parametrize("edit,match", [
    (lambda d: d["sensors"].update(units=["s", "bar"]), "one unit per channel"),
    (lambda d: d["sensors"]["ranges"].__setitem__(1, [2.0, 0.0]), "range of pressure"),
    (lambda d: d["sensors"].update(channels=["a", "a", "b", "c", "d"]), "unique"),
    (lambda d: d["sensors"].update(ranges="wide"), "ranges|unpack|not enough|too many"),
    (lambda d: _drop(d, "sensors", "units"), "missing field 'units'"),
    (lambda d: d["actuator"].update(kind="tentacle"), "bellows or single-chamber"),
    (lambda d: d["actuator"].update(chamber_length_mm=0), "chamber_length_mm must be positive"),
    (lambda d: d["actuator"].update(layer_mm=20.0), "thinner"),
    (lambda d: d["actuator"].update(max_curvature_per_mm="big"), "big"),
    (lambda d: d["actuator"].update(wheels=4), "wheels"),
    (lambda d: d["bones"][3].update(rest_s_mm=31.0), "tile the chamber"),
    (lambda d: d["bones"][10].update(length_mm=5.0), "must end where the chamber does"),
    (lambda d: d["bones"][1].update(rest_s_mm=12.0), "start where the chamber does|tile"),
    (lambda d: d["bones"][11].update(rest_s_mm=60.0), "rigid bone must lie on the base"),
    (lambda d: [b.update(rigid=True) for b in d["bones"]], "at least one non-rigid"),
    (lambda d: d["robot"].update(id="Flex 1"), "robot id"),
    (lambda d: d.update(bones=[]), "at least one bone"),
])
def test_impossible_flex_fingers_refused(edit, match):
    d = copy.deepcopy(builtin())
    edit(d)
    with pytest.raises(ProfileError, match=match):
        profile_from_dict(d)


@pytest.mark.parametrize("text,match", [
    ("[robot]\nname = 'flex'\n[sensors]\nkind = 'station'\n", "missing field 'channels'"),
    ("[robot\nname = 'flex'", "invalid TOML"),
    ("[robot]\nname = 'flex'\n[sensors]\nkind = 'station'\nchannels = 3\nunits = []\nranges = []\n", "flex|int"),
])
def test_garbage_toml_refused(tmp_path, text, match):
    path = tmp_path / "flex.toml"
    path.write_text(text)
    with pytest.raises(ProfileError, match=match):
        load_profile(path)


def test_bellows_actuator_with_station_sensors_refused():
    d = builtin()
    bellows = tomllib.loads((resources.files("softtwin.profiles") / "bellows-finger.toml").read_text())
    bellows["sensors"] = d["sensors"]
    with pytest.raises(ProfileError, match="colour sensors"):
        profile_from_dict(bellows)
    del bellows["markers"]
    bellows["sensors"] = builtin_bellows_sensors()
    with pytest.raises(ProfileError, match="needs \\[markers\\]"):
        profile_from_dict(bellows)


def builtin_bellows_sensors() -> dict:
    return tomllib.loads((resources.files("softtwin.profiles") / "bellows-finger.toml").read_text())["sensors"]


def test_require_bellows():
    assert load_profile("bellows-finger").require_bellows("x").name == "bellows-finger"
    with pytest.raises(ProfileError, match="softtwin dataset needs a bellows profile.*flex-finger is a single-chamber"):
        load_profile("flex-finger").require_bellows("softtwin dataset")
