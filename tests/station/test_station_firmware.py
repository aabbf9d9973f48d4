"""The firmware core in simulated time: closed loop vs open loop, tracking, and its protocol answers."""

import math

import numpy as np
import pytest

from softtwin.station import protocol as proto
from softtwin.station.filters import PIConfig
from softtwin.station.firmware import FirmwareConfig, StationFirmware
from softtwin.station.plant import PlantConfig

QUIET = PlantConfig(pressure_glitch_per_s=0.0, strain_glitch_per_s=0.0)


def _rise_time_s(trace, target, dt_s):
    trace = np.asarray(trace)
    t10 = np.argmax(trace >= 0.1 * target)
    t90 = np.argmax(trace >= 0.9 * target)
    assert trace[t90] >= 0.9 * target, "never reached 90 % of the set point"
    return (t90 - t10) * dt_s


def _step(fw, seconds):
    trace = []
    for _ in range(int(seconds * 1000)):
        fw.tick()
        trace.append(fw.truth().pressure_bar)
    return np.array(trace)


def test_pi_reaches_a_step_about_five_times_faster_than_open_loop():
    target = 1.0
    closed = StationFirmware(FirmwareConfig(plant=QUIET))
    closed.set_reference(target)
    closed_trace = _step(closed, 30.0)
    open_ = StationFirmware(FirmwareConfig(plant=QUIET))
    open_.set_duty(target / QUIET.gain_bar_per_duty)  # the duty whose steady state is the set point
    open_trace = _step(open_, 60.0)
    rise_closed = _rise_time_s(closed_trace, target, 1e-3)
    rise_open = _rise_time_s(open_trace, target, 1e-3)
    assert 12.0 < rise_open < 20.0          # slow: about 15 s
    assert 1.5 < rise_closed < 4.5          # about 3 s
    assert 3.5 < rise_open / rise_closed < 8.0
    assert open_trace.max() > 1.02 * open_trace[-5000:].mean()      # the open loop is underdamped
    assert abs(closed_trace[-3000:].mean() - target) < 0.05          # no steady-state error worth the name
    assert closed.duty <= 0.7 and max(closed.controller.integral, 0) <= 0.7


def test_tracks_a_pseudo_random_sequence():
    rng = np.random.default_rng(3)
    fw = StationFirmware(FirmwareConfig(plant=QUIET))
    errors, reported = [], []
    for ref in rng.uniform(0.2, 1.4, size=8):
        fw.set_reference(float(ref))
        fw.run_for(9.0)  # descents are slower than rises: one inlet valve, the air leaves through the leak
        tail = []
        for _ in range(1000):
            fw.tick()
            tail.append(fw.truth().pressure_bar)
        errors.append(abs(np.mean(tail) - ref))
        reported.append(abs(fw.pressure_bar - ref))
    assert max(errors) < 0.06, errors
    assert max(reported) < 0.15, reported


def test_a_saturating_step_does_not_wind_up():
    fw = StationFirmware(FirmwareConfig(plant=QUIET))
    fw.set_reference(3.5)              # beyond what 70 % duty can reach (2.8 bar): saturated throughout
    fw.run_for(20.0)
    assert fw.duty == pytest.approx(0.7)
    assert fw.controller.integral <= 0.7
    fw.set_reference(0.3)
    fw.run_for(0.1)
    assert fw.duty == 0.0   # a wound-up integral (about 0.3 * 0.7 bar * 20 s = 4.2) would hold the valve open
    trace = _step(fw, 30.0)
    assert trace[-1000:].mean() == pytest.approx(0.3, abs=0.06)


def test_handle_answers_every_line():
    fw = StationFirmware(FirmwareConfig(plant=QUIET))
    ans, s = fw.handle(proto.encode_reference(1.0))
    assert proto.parse_board_line(ans) == proto.Ack("REF", 1.0) and s is None
    fw.run_for(0.5)
    ans, s = fw.handle(proto.encode_sample_request())
    parsed = proto.parse_board_line(ans)
    assert parsed == proto.Sample(0, 0.5, round(s.pressure_bar, 3), round(s.strain_v, 4), round(s.valve_duty, 4), 1.0)
    assert parsed.board_time_s == 0.5 and parsed.reference_bar == 1.0
    ans, _ = fw.handle(proto.encode_duty(0.2))
    assert proto.parse_board_line(ans) == proto.Ack("DUT", 0.2)
    fw.run_for(0.1)
    ans, s = fw.handle(proto.encode_sample_request())
    assert (s.counter == 1 and s.valve_duty == pytest.approx(0.2)
            and math.isnan(proto.parse_board_line(ans).reference_bar))
    for bad, code in ((b"$REF,9*00", "checksum"), (proto.frame("REF,9"), "range"), (b"hello", "garbage"),
                      (proto.frame("XYZ"), "unknown")):
        ans, s = fw.handle(bad)
        assert proto.parse_board_line(ans) == proto.BoardRefusal(code) and s is None
    assert fw.refused["range"] == 1


def test_bad_firmware_config():
    with pytest.raises(ValueError):
        FirmwareConfig(pi=PIConfig(rate_hz=300.0))
    with pytest.raises(ValueError):
        FirmwareConfig(loop_hz=0)
