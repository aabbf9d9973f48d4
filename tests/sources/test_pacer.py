"""The pacer that ticks every robot's source of a process on one thread: order, phases, removal, faults.
No timed assertions: what is checked is which ticks ran, in which order, on which thread."""

from __future__ import annotations

import threading

import pytest

from softtwin.sources.pacer import PacedLoop, Pacer


def _until(event: threading.Event) -> None:
    assert event.wait(10), "the pacer did not tick"


def test_tasks_tick_in_index_order_on_the_pacer_thread():
    pacer = Pacer("test-pacer")
    seen: dict[str, list[int]] = {"a": [], "b": []}
    threads = set()
    done = threading.Event()

    def tick(name):
        def run(i):
            seen[name].append(i)
            threads.add(threading.current_thread().name)
            if all(len(v) >= 20 for v in seen.values()):
                done.set()
        return run

    a = pacer.add(1000.0, tick("a"))
    b = pacer.add(1000.0, tick("b"), phase=0.5)
    pacer.start()
    _until(done)
    pacer.remove(a)
    pacer.remove(b)
    pacer.stop()
    for v in seen.values():
        assert v == list(range(len(v)))          # every index once, in order: no tick skipped or repeated
    assert threads == {"test-pacer"}


def test_no_tick_after_remove_returns():
    pacer = Pacer()
    ticks: list[int] = []
    started = threading.Event()
    release = threading.Event()

    def slow(i):
        ticks.append(i)
        started.set()
        release.wait(5)

    task = pacer.add(500.0, slow)
    pacer.start()
    _until(started)
    remover = threading.Thread(target=pacer.remove, args=(task,))
    remover.start()
    remover.join(0.2)
    assert remover.is_alive()                    # remove waits for the tick in progress
    release.set()
    remover.join(5)
    assert not remover.is_alive()
    n = len(ticks)
    other = threading.Event()
    pacer.add(500.0, lambda i: other.set())
    _until(other)                                # the pacer went on ticking, the removed task did not
    assert len(ticks) == n
    pacer.stop()


def test_a_failing_tick_is_logged_and_the_others_go_on(caplog):
    pacer = Pacer()
    good = threading.Event()
    count = [0]

    def bad(i):
        raise RuntimeError("boom")

    def ok(i):
        count[0] += 1
        if count[0] >= 5:
            good.set()

    pacer.add(1000.0, bad)
    pacer.add(1000.0, ok)
    pacer.start()
    _until(good)
    pacer.stop()
    assert "paced tick failed" in caplog.text


def test_paced_loop_on_its_own_pacer_and_on_a_shared_one():
    own_ticks = threading.Event()
    loop = PacedLoop(1000.0, lambda i: own_ticks.set(), "own")
    loop.start()
    _until(own_ticks)
    loop.stop()
    shared = Pacer()
    shared_ticks = threading.Event()
    loop2 = PacedLoop(1000.0, lambda i: shared_ticks.set(), "unused")
    loop2.start(shared)
    shared.start()
    _until(shared_ticks)
    loop2.stop()
    shared.stop()
    PacedLoop(10.0, lambda i: None, "never").stop()     # a loop that never started stops quietly


def test_a_rate_that_is_not_positive_is_refused():
    with pytest.raises(ValueError, match="positive rate"):
        Pacer().add(0.0, lambda i: None)
