"""The virtual actuator's configuration from a profile's `[sim]` table.

The table mirrors `SimConfig`: sub-tables `[sim.bend]` (with `[sim.bend.rod]`), `[sim.sensor]`, `[sim.effects]`,
`[sim.loads]`, `[sim.command]`, `[sim.pressure]`, `[sim.obstacle]` and top-level keys of `SimConfig`
(`load_fraction`). A key the dataclasses do not have is refused (a typo must not silently keep a
default); lists become tuples. Keys left out keep the dataclass defaults, so an empty table (or
none) is the default virtual actuator.
"""

from __future__ import annotations

import dataclasses
import typing

from softtwin.profiles.profile import RobotProfile
from softtwin.sim.actuator import SimConfig


def _build(cls, table: dict, where: str):
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls)}
    kwargs = {}
    for key, value in table.items():
        if key not in fields or key.startswith("_"):
            raise ValueError(f"unknown key {where}.{key} "
                             f"(known: {', '.join(sorted(k for k in fields if k[0] != '_'))})")
        hint = hints[key]
        if dataclasses.is_dataclass(hint):
            if not isinstance(value, dict):
                raise ValueError(f"{where}.{key} must be a table")
            kwargs[key] = _build(hint, value, f"{where}.{key}")
        else:
            kwargs[key] = tuple(tuple(v) if isinstance(v, list) else v for v in value) if isinstance(value, list) \
                else value
    return cls(**kwargs)


def config_from_table(table: dict | None) -> SimConfig:
    """`[sim]` table (parsed TOML) -> SimConfig."""
    return _build(SimConfig, dict(table or {}), "sim")


def sim_config(profile: RobotProfile) -> SimConfig:
    """The configuration a profile asks for (the defaults when it has no `[sim]` table)."""
    return config_from_table(getattr(profile, "sim", None))
