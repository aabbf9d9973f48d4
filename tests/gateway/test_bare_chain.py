"""The gateway bench's floor: the bare relay chain forwards every payload through real processes and a
real mosquitto to the measuring subscriber (what `softtwin bench gateway` divides its figures by)."""

from __future__ import annotations

from pathlib import Path

import pytest

from softtwin.bus.session import BusConfig, open_session
from softtwin_bench.bare_chain import bare_chain_latency
from softtwin_bench.procs import MOSQUITTO, Broker, endpoint, listen_ports

pytestmark = [pytest.mark.e2e, pytest.mark.skipif(not Path(MOSQUITTO).exists(), reason="mosquitto not installed")]


def test_every_payload_goes_through_the_bare_chain(tmp_path):
    broker = Broker(tmp_path)
    broker.start()
    ep = [endpoint(p) for p in listen_ports(4)]
    session = open_session(BusConfig(listen=(ep[0],), multicast=False))
    try:
        out = bare_chain_latency(session, broker.port, ep, rate_hz=200.0, seconds=0.5, payload_bytes=572,
                                 pcts=lambda v: {"n": len(v), "all_positive": bool((v > 0).all())})
    finally:
        session.close()
        broker.kill()
    assert out["sent"] == 100 and out["received"] == 100 and out["n"] == 100
    assert out["all_positive"]          # receipt after the stamp: the stamp is the payload's, not a stale one
