"""The virtual actuator's outputs for seed 0 stay what they are (a change that makes the source
cheaper must not change what it produces). The reference was rewritten for issue 14's simulator
(elastic rod with loads and penalty contact, markers off the boundaries, sensor effects) by this
file's `_record`: `python tests/sim/test_reference_outputs.py` rewrites it. 2000 steps of 10 ms
cover free bending, loads, contacts and sensor outliers."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

from softtwin.profiles.profile import load_profile
from softtwin.sim.actuator import VirtualActuator
from softtwin.sources.live import sensor_frame, truth_messages

REFERENCE = Path(__file__).with_name("data") / "actuator_seed0.npz"
STEPS, EVERY_ANGLES, EVERY_GEOMETRY = 2000, 2, 40
T0_NS = 1_700_000_000_000_000_000


def _obstacle_row(ob) -> list[float]:
    if ob is None:
        return [-1.0] * 6
    return [0.0 if ob.kind == "point" else 1.0, *ob.point, *ob.normal, ob.radius_mm]


def _record(profile) -> dict[str, np.ndarray]:
    """Run seed 0 for STEPS steps (every other one stamped by the caller) and keep its outputs."""
    act = VirtualActuator(profile, seed=0)
    rows: dict[str, list] = {}

    def keep(name, value):
        rows.setdefault(name, []).append(value)

    for i in range(STEPS):
        s = act.step_auto(0.01, t_ns=T0_NS + i * 10_000_000) if i % 2 else act.step_auto(0.01)
        keep("t_ns", s.t_ns)
        keep("counts", s.counts)
        keep("contact", s.contact)
        keep("outlier", s.outlier)
        keep("obstacle", _obstacle_row(s.obstacle))
        keep("loaded", s.load is not None)
        keep("temperature_c", s.temperature_c)
        if i % EVERY_ANGLES == 0:
            keep("angles", s.bellow_angles_rad)
            keep("pressures", [s.chamber_pressure_kpa, s.commanded_pressure_kpa, s.effective_pressure_kpa])
        if i % EVERY_GEOMETRY == 0:
            keep("markers", s.markers_mm)
            keep("bones", s.bone_poses)
            keep("layer", s.layer_mm)
            truth = truth_messages(profile, s)
            keep("truth_markers", truth["truth/markers"]["positions"])
            keep("truth_positions", truth["truth/armature"]["positions_mm"])
            keep("truth_quats", truth["truth/armature"]["orientations_xyzw"])
            keep("frame_values", sensor_frame(profile, s.t_ns, i, s.counts, "sim")["values"])
    return {k: np.array(v) for k, v in rows.items()}


@pytest.fixture(scope="module")
def recorded(profile):
    return _record(profile)


def test_reference_covers_contact_and_outliers():
    ref = np.load(REFERENCE)
    kinds = ref["obstacle"][ref["contact"], 0]
    assert len(kinds) > 100 and (kinds == 1).any()      # wall contacts (seed 0's rods are all slipped past)
    assert ref["outlier"].sum() >= 2 and (~ref["contact"]).sum() > 500
    assert ref["loaded"].sum() > 100 and (ref["loaded"] & ~ref["contact"]).any()


def test_outputs_match_the_reference(recorded):
    ref = np.load(REFERENCE)
    assert set(ref.files) == set(recorded)
    for name in ("t_ns", "counts", "contact", "outlier", "loaded"):
        np.testing.assert_array_equal(recorded[name], ref[name], err_msg=name)
    for name in sorted(set(ref.files) - {"t_ns", "counts", "contact", "outlier", "loaded"}):
        np.testing.assert_allclose(recorded[name], ref[name], rtol=0, atol=1e-9, err_msg=name)


if __name__ == "__main__":
    REFERENCE.parent.mkdir(exist_ok=True)
    np.savez_compressed(REFERENCE, **_record(load_profile("bellows-finger")))
    print(REFERENCE, REFERENCE.stat().st_size, "bytes", file=sys.stderr)
