"""Shared fixtures: Zenoh sessions on free loopback ports with multicast scouting off."""

from __future__ import annotations

import time
from pathlib import Path

import pytest

from softtwin.bench.ports import free_port
from softtwin.bus.session import BusConfig, open_session

SHARED_DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data"


@pytest.fixture
def zenoh_pair():
    """Two sessions in this process joined over loopback TCP: (listener, connector, endpoint)."""
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    a = open_session(BusConfig(listen=(endpoint,), multicast=False))
    b = open_session(BusConfig(connect=(endpoint,), listen=(), multicast=False))
    time.sleep(0.3)
    yield a, b, endpoint
    b.close()
    a.close()


@pytest.fixture
def registry():
    from softtwin.msgs import SchemaRegistry
    return SchemaRegistry.default()
