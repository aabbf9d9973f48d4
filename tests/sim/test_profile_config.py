"""The profile's [sim] table: the built-in one writes out the defaults; overrides and typos."""

import pytest

from softtwin.sim.actuator import SimConfig
from softtwin.sim.profile_config import config_from_table, sim_config


def test_builtin_profile_documents_the_defaults(profile):
    assert profile.sim["effects"]["light_leak"] is True
    assert sim_config(profile) == SimConfig()


def test_overrides_and_switches():
    cfg = config_from_table({"load_fraction": 0.0, "bend": {"model": "arcs"},
                             "effects": {"death": True, "temperature_coeff_per_c": [0.0, 0.0, 0.0, 0.0]}})
    assert cfg.load_fraction == 0.0 and cfg.bend.model == "arcs" and cfg.effects.death
    assert cfg.effects.temperature_coeff_per_c == (0.0, 0.0, 0.0, 0.0)
    assert cfg.effects.light_leak and cfg.bend.rod == SimConfig().bend.rod


def test_a_misspelt_key_is_refused():
    with pytest.raises(ValueError, match="sim.effects.ligth_leak"):
        config_from_table({"effects": {"ligth_leak": False}})
    with pytest.raises(ValueError, match="must be a table"):
        config_from_table({"effects": 3})
