"""The host client against the firmware emulator over a real pseudo-terminal: faults counted, never raised."""

import time

import pytest

from softtwin.station.client import ClientError, StampedSample, StationClient
from softtwin.station.firmware import Fault, FirmwareConfig, StationEmulator, StationFirmware
from softtwin.station.plant import PlantConfig

T = 0.2  # answer timeout: generous, a loaded shared machine must not turn good answers into timeouts


@pytest.fixture
def emu(tmp_path):
    e = StationEmulator(StationFirmware(FirmwareConfig(plant=PlantConfig(seed=1))), link=tmp_path / "station").start()
    yield e
    e.stop()


def _next_good(client, tries=5):
    """The next good sample (a loaded machine may time out a request of its own; those are counted too)."""
    for _ in range(tries):
        r = client.request_sample()
        if isinstance(r, StampedSample):
            return r
    raise AssertionError(f"no good sample in {tries} requests: {client.counters.snapshot()}")


def _ack(call, *args, tries=5):
    for _ in range(tries):
        r = call(*args)
        if not isinstance(r, ClientError):
            return r
    raise AssertionError(f"no acknowledgement in {tries} tries: {r}")


def test_reference_and_samples(emu):
    with StationClient(emu.path, timeout_s=T) as client:
        ack = _ack(client.set_reference, 1.0)
        assert ack.command == "REF" and ack.value == 1.0
        samples = []
        for _ in range(5):
            samples.append(_next_good(client))
            time.sleep(0.02)
        counters = [s.sample.counter for s in samples]
        assert counters == sorted(set(counters))
        assert all(b.stamp_ns > a.stamp_ns for a, b in zip(samples, samples[1:]))
        assert all(b.sample.board_time_s > a.sample.board_time_s for a, b in zip(samples, samples[1:]))
        assert samples[-1].sample.reference_bar == 1.0
        assert samples[-1].sample.valve_duty > 0   # the controller opened the valve
        truth = emu.truth_for(samples[-1].sample.counter)
        assert truth is not None and truth.t_s == pytest.approx(samples[-1].sample.board_time_s, abs=1e-6)
        snap = client.counters.snapshot()
        assert client.counters.samples == 5 and snap["lost_answers"] == counters[-1] - counters[0] - 4
        assert snap["errors_total"] == client.counters.commands - 5 - client.counters.acks  # failures, all counted
        duty_ack = _ack(client.set_duty, 0.3)
        assert duty_ack.value == pytest.approx(0.3)
        with pytest.raises(ValueError):
            client.set_reference(-1)
        with pytest.raises(ValueError):
            client.set_duty(0.9)


@pytest.mark.parametrize("fault, kind", [(Fault.CORRUPT, "checksum"), (Fault.PARTIAL, "timeout"),
                                         (Fault.OVERLONG, "overlong"), (Fault.SILENCE, "timeout")])
def test_each_fault_is_counted_and_the_next_sample_is_good(emu, fault, kind):
    with StationClient(emu.path, timeout_s=T) as client:
        first = _next_good(client)
        emu.inject(fault)
        bad = client.request_sample()
        assert isinstance(bad, ClientError) and bad.kind == kind, bad
        good = _next_good(client)
        assert client.counters.errors[kind] >= 1 and emu.fault_counts[fault] == 1
        assert client.counters.consecutive_failures == 0
        # the board counted the spoiled sample too: every answer the client missed shows as a gap
        assert client.counters.lost_answers == good.sample.counter - first.sample.counter - 1 >= 1


def test_garbage_in_front_of_an_answer_is_counted_and_cut_off(emu):
    with StationClient(emu.path, timeout_s=T) as client:
        emu.inject(Fault.GARBAGE, times=3)
        for _ in range(3):
            _next_good(client)
        e = client.counters.errors   # a spoiled answer arriving after its timeout is stale, not garbage
        assert e["garbage"] >= 1 and e["garbage"] + e["timeout"] >= 3 and client.counters.samples == 3


def test_random_faults_over_many_requests(tmp_path):
    fw = StationFirmware(FirmwareConfig(plant=PlantConfig(seed=2)))
    with StationEmulator(fw, link=tmp_path / "s", fault_rate=0.3, seed=5) as emu, \
            StationClient(emu.path, timeout_s=T) as client:
        results = [client.request_sample() for _ in range(60)]
        good = [r for r in results if isinstance(r, StampedSample)]
        spoiled = sum(n for f, n in emu.fault_counts.items() if f is not Fault.GARBAGE)
        assert 0 < len(good) <= 60 - spoiled   # a loaded machine may add a timeout of its own, counted too
        assert sum(client.counters.errors.values()) >= spoiled
        assert client.counters.errors["timeout"] + client.counters.errors["checksum"] + \
            client.counters.errors["overlong"] == 60 - len(good)
        assert client.counters.samples == len(good)


def test_a_board_that_stops_answering(emu):
    with StationClient(emu.path, timeout_s=T) as client:
        _next_good(client)
        emu.stop_answering()
        for _ in range(4):
            r = client.request_sample()
            assert isinstance(r, ClientError) and r.kind == "timeout"
        assert client.counters.consecutive_failures == 4
        emu.resume()
        _next_good(client)
        assert client.counters.consecutive_failures == 0 and emu.ignored_lines == 4


def test_device_gone_and_back(tmp_path):
    link = tmp_path / "station"
    emu = StationEmulator(link=link).start()
    client = StationClient(str(link), timeout_s=T, reconnect_min_s=0.01, reconnect_max_s=0.05)
    try:
        _next_good(client)
        emu.stop()
        r = client.request_sample()
        assert isinstance(r, ClientError) and r.kind in ("device_gone", "timeout")
        for _ in range(3):
            r = client.request_sample()
            assert isinstance(r, ClientError)
        assert client.counters.errors["device_gone"] >= 1
        emu = StationEmulator(link=link).start()
        deadline = time.monotonic() + 3
        while not isinstance(client.request_sample(), StampedSample):
            assert time.monotonic() < deadline, client.counters.snapshot()
            time.sleep(0.02)
        assert client.counters.reconnects == 1
    finally:
        client.close()
        emu.stop()


def test_missing_port_never_raises(tmp_path):
    client = StationClient(str(tmp_path / "nothing"), timeout_s=0.01)
    r = client.request_sample()
    assert isinstance(r, ClientError) and r.kind == "device_gone"
    assert client.counters.open_failures == 1 and "cannot open" in client.counters.last_error
    client.close()
    assert client.request_sample().kind == "device_gone"


def test_a_write_timeout_is_a_timeout_not_a_lost_device():
    """A real pty whose other side reads nothing: once its buffer is full, pyserial's write times out."""
    import os
    import tty

    master, slave = os.openpty()
    tty.setraw(slave)
    try:
        os.set_blocking(slave, False)

        def fill() -> int:
            n = 0
            try:
                while True:
                    n += os.write(slave, b"x" * 64)   # fill the line towards the (silent) board
            except BlockingIOError:
                return n

        fill()
        for _ in range(50):  # the kernel moves pty data on in a worker: full only when a later fill adds nothing
            time.sleep(0.02)
            if fill() == 0:
                break
        client = StationClient(os.ttyname(slave), timeout_s=0.01)
        r = client.request_sample()
        assert isinstance(r, ClientError) and r.kind == "timeout" and "write" in r.detail, r
        assert client.connected and client.counters.disconnects == 0
        client.close()
    finally:
        os.close(master)
        os.close(slave)
