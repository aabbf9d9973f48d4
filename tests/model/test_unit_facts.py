"""The marker arc lengths measured on the unit at calibration: read from the model card, garbage refused,
and used by the shape stage to place the bones."""

import json
import logging
import math

import numpy as np
import pytest

from softtwin.model.unit_facts import marker_s_from_card, marker_s_from_meta, measured_marker_s_mm
from softtwin.profiles import load_profile
from softtwin.rigs import rig_for
from softtwin.rigs.config import PipelineConfig
from softtwin.shape.stage import ShapeCore

PROFILE = load_profile("bellows-finger")
MEASURED = [14.8572, 31.9439, 48.6857, 65.7793, 81.9629, 100.2475]


def card(values):
    return {"dataset": {"meta": {"marker_s_mm": values}}}


def test_moving_markers_take_the_measured_places_the_fixed_one_keeps_the_design():
    s = marker_s_from_card(card(MEASURED), PROFILE)
    assert PROFILE.markers.fixed == (0,) or list(PROFILE.markers.fixed) == [0]
    assert s == (15.0, *MEASURED[1:])


@pytest.mark.parametrize("values", [
    "14,32", 42, [], [1.0] * 5, [*MEASURED[:-1], math.nan], [*MEASURED[:-1], math.inf],
    [*MEASURED[:-1], True], [*MEASURED[:-1], "100"], [15.0, 40.0, 30.0, 66.0, 83.0, 100.0],
    [15.0, 15.0, 49.0, 66.0, 83.0, 100.0], [{"s": 1}] * 6,
])
def test_garbage_arc_lengths_give_the_nominal_places_with_a_warning(values, caplog):
    with caplog.at_level(logging.WARNING, logger="softtwin.model.unit_facts"):
        assert marker_s_from_card(card(values), PROFILE) is None
    assert "nominal" in caplog.text


@pytest.mark.parametrize("doc", [None, [], "x", {}, {"dataset": []}, {"dataset": {"meta": "m"}},
                                 {"dataset": {"meta": {}}}])
def test_cards_that_name_no_arc_lengths_give_none(doc):
    assert marker_s_from_card(doc, PROFILE) is None
    assert marker_s_from_meta(doc, PROFILE) is None


def test_the_card_beside_the_model(tmp_path, caplog):
    model = tmp_path / "m.onnx"
    assert measured_marker_s_mm(None, PROFILE) is None
    assert measured_marker_s_mm(model, PROFILE) is None                  # no card
    (tmp_path / "m.card.json").write_text(json.dumps(card(MEASURED)))
    assert measured_marker_s_mm(model, PROFILE) == (15.0, *MEASURED[1:])
    (tmp_path / "m.card.json").write_bytes(b'{"dataset": {"meta": {"marker_s_mm": [1, 2')  # truncated
    with caplog.at_level(logging.WARNING, logger="softtwin.model.unit_facts"):
        assert measured_marker_s_mm(model, PROFILE) is None
    assert "does not parse" in caplog.text


def _tip_x(core: ShapeCore, marker_s) -> float:
    """A straight actuator along x with its markers at `marker_s`: the tip bone's x."""
    pos = np.array([[s, 0.0] for s in marker_s])
    out = core.step({"header": {"stamp": {"sec": 1, "nanosec": 0}, "frame_id": "base"}, "dims": 2,
                     "positions": pos.ravel()})
    names = list(out["armature"]["bone_names"])
    return float(out["armature"]["positions_mm"][names.index("tip")][0])


def test_the_shape_stage_places_the_tip_bone_from_the_measured_last_marker():
    measured = (15.0, *MEASURED[1:])
    tip_rest = [b.rest_s_mm for b in PROFILE.bones if b.name == "tip"][0]
    assert _tip_x(ShapeCore(PROFILE, marker_s_mm=measured), measured) == pytest.approx(tip_rest, abs=1e-6)
    # with the nominal places the tip bone lands on the last marker, 0.25 mm past the tip's place
    assert _tip_x(ShapeCore(PROFILE), measured) == pytest.approx(MEASURED[-1], abs=1e-6)


def test_the_rig_gives_the_shape_stage_the_card_of_its_model(tmp_path):
    model = tmp_path / "m.onnx"
    (tmp_path / "m.card.json").write_text(json.dumps(card(MEASURED)))
    core = rig_for(PROFILE).make_core("shape", PROFILE, PipelineConfig(model_path=model))
    assert core.marker_s_mm == (15.0, *MEASURED[1:])
    bare = rig_for(PROFILE).make_core("shape", PROFILE, PipelineConfig(model_path=tmp_path / "none.onnx"))
    assert bare.marker_s_mm == tuple(PROFILE.markers.rest_s_mm)
