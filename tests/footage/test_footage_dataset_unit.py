"""The virtual print a calibration session ran on, read from its metadata: garbage names no unit."""

from __future__ import annotations

import json

import pytest

from softtwin.errors import ConfigError
from softtwin.footage.dataset import _unit_seed
from softtwin.rigs.config import PipelineConfig


def test_the_unit_comes_from_the_calibration_metadata_and_garbage_gives_none():
    assert _unit_seed({"calibration": json.dumps({"unit_seed": 7})}) == 7
    for bad in ({}, {"calibration": ""}, {"calibration": "{not json"}, {"calibration": "[1, 2]"},
                {"calibration": json.dumps({"unit_seed": "7"})}, {"calibration": json.dumps({"unit_seed": True})},
                {"calibration": json.dumps({"unit_seed": 7.5})}):
        assert _unit_seed(bad) is None, bad


def test_a_negative_camera_blur_is_refused():
    with pytest.raises(ConfigError, match="camera blur"):
        PipelineConfig(camera_blur_px=-1.0)
    with pytest.raises(ConfigError, match="camera blur"):
        PipelineConfig(camera_blur_px=float("nan"))
