"""Robot profiles: the built-in one loads; garbage and impossible robots give a clear ProfileError."""

import tomllib
from importlib import resources

import pytest

from softtwin.profiles import ProfileError, load_profile
from softtwin.profiles.profile import profile_from_dict


def builtin() -> dict:
    return tomllib.loads((resources.files("softtwin.profiles") / "bellows-finger.toml").read_text())


def test_builtin_profile():
    p = load_profile("bellows-finger")
    assert p.sensors.n_inputs == 16 and p.markers.count == 6 and p.bone_names[0] == "base"
    assert p.actuator.length_mm == pytest.approx(110.0)
    assert p.builtin and p.model_path("ffnn").name == "bellows-finger.onnx"


@pytest.mark.parametrize("text,match", [
    ("this is [not toml", "invalid TOML"),
    ("", "missing field"),
    ("[robot]\nname = 'x'\n", "missing field"),
])
def test_garbage_files(tmp_path, text, match):
    path = tmp_path / "bad.toml"
    path.write_text(text)
    with pytest.raises(ProfileError, match=match):
        load_profile(path)


def test_binary_garbage_and_missing(tmp_path):
    path = tmp_path / "bin.toml"
    path.write_bytes(bytes(range(256)))
    with pytest.raises(ProfileError, match="not a text file"):
        load_profile(path)
    with pytest.raises(ProfileError, match="not found"):
        load_profile(tmp_path / "missing.toml")
    with pytest.raises(ProfileError, match="built-in"):
        load_profile("no-such-robot")


@pytest.mark.parametrize("edit,match", [
    (lambda d: d["robot"].update(id="a/**"), "robot id"),
    (lambda d: d["sensors"].update(count=3), "arc_s_mm"),
    (lambda d: d["sensors"]["range_counts"].__setitem__(0, [5, 1]), "empty"),
    (lambda d: d["markers"].update(rest_s_mm=[15, 10, 49, 66, 83, 100]), "increase"),
    (lambda d: d["bones"][2].update(parent=5), "parent"),
    (lambda d: d["bones"][1].update(name="base"), "unique"),
    (lambda d: d["actuator"].update(bellows=0), "bellows"),
    (lambda d: d["serial"].update(request="ab"), "one byte"),
    (lambda d: d["markers"].update(dims=4), "dims"),
    (lambda d: d["actuator"].update(width_mm="wide"), "wide"),
])
def test_impossible_robots_refused(edit, match):
    d = builtin()
    edit(d)
    with pytest.raises(ProfileError, match=match):
        profile_from_dict(d)
