"""The live viewer's hand-over queue and mesh rate limit (pure, no bus)."""

from __future__ import annotations

import threading

import pytest

from softtwin.view.live import IngestQueue, LiveConfig, MeshBudget


def _item(key: str, n: int) -> tuple:
    return (key, "enc", bytes([n]), n)


def test_latest_wins_replaces_a_queued_frame_and_counts_it():
    q = IngestQueue(10)
    q.put(_item("softtwin/r/mesh", 1), latest_wins=True)
    q.put(_item("softtwin/r/sensors/raw", 2), latest_wins=False)
    q.put(_item("softtwin/r/mesh", 3), latest_wins=True)
    assert q.replaced == {"softtwin/r/mesh": 1}
    # the mesh keeps its place in the order, with the newest payload
    assert q.get(0.1)[3] == 3
    assert q.get(0.1)[3] == 2
    assert q.get(0.01) is None
    q.put(_item("softtwin/r/mesh", 4), latest_wins=True)  # taken: a new frame queues again
    assert q.get(0.1)[3] == 4 and q.losses() == 1


def test_full_fifo_drops_the_oldest_counted_per_key():
    q = IngestQueue(3)
    for n in range(5):
        q.put(_item("softtwin/r/markers", n), latest_wins=False)
    q.put(_item("softtwin/r/mesh", 9), latest_wins=True)
    assert q.dropped_full == {"softtwin/r/markers": 3}
    assert [q.get(0.1)[3] for _ in range(3)] == [3, 4, 9]
    assert len(q) == 0


def test_get_wakes_on_put_from_another_thread():
    q = IngestQueue(5)
    threading.Timer(0.05, lambda: q.put(_item("softtwin/r/spline", 7), latest_wins=False)).start()
    assert q.get(5.0)[3] == 7


def test_mesh_budget_average_rate_and_jitter():
    b = MeshBudget(30.0)
    period = int(1e9 / 30)
    t, passed = 0, 0
    for k in range(300):  # exactly at the limit, +-2 ms of jitter: all pass
        t = k * period + (2_000_000 if k % 2 else -2_000_000)
        passed += b.take(t)
    assert passed == 300
    b = MeshBudget(30.0)
    passed = sum(b.take(k * 10_000_000) for k in range(1000))  # 100 Hz for 10 s
    assert 299 <= passed <= 302


@pytest.mark.parametrize("kwargs", [{"robot": "Bad Robot"}, {"max_mesh_hz": 0}, {"queue_max_messages": 0}])
def test_live_config_refuses(kwargs):
    with pytest.raises(ValueError):
        LiveConfig(**kwargs)
