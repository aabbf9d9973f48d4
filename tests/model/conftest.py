"""Fixtures of the network tests: the 2018 network JSON, the shared 2018 data (skipped when absent)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from model_helpers import FIXTURE_JSON, SHARED_2018


@pytest.fixture(scope="session")
def net_json() -> dict:
    return json.loads(FIXTURE_JSON.read_text())


@pytest.fixture(scope="session")
def shared_2018() -> Path:
    if not (SHARED_2018 / "ffnn-16-10-12.json").is_file():
        pytest.skip(f"shared data not present: {SHARED_2018} (the 2018 softgripper data set)")
    return SHARED_2018
