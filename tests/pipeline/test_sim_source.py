"""The sim source over real Zenoh: what it publishes is `sensor_frame` and `truth_messages` of the
samples it took (its messages are built from templates made once), at its rate, stamped alike."""

from __future__ import annotations

import threading
import time

import numpy as np

from softtwin import keys
from softtwin.msgs import header_ns
from softtwin.profiles.profile import load_profile
from softtwin.sources.live import SimSource, sensor_frame, truth_messages

STREAMS = {"sensors/raw": "values", "truth/markers": "positions", "truth/armature": "orientations_xyzw"}
"""Each stream and a field that must not be empty."""


def test_sim_source_publishes_its_samples(zenoh_pair, registry):
    a, b, _ = zenoh_pair
    profile = load_profile("bellows-finger")
    got: dict[str, list[dict]] = {name: [] for name in STREAMS}
    lock = threading.Lock()

    def keep(name):
        type_name = keys.stream(name).type_name

        def on(sample):
            msg = registry.decode(type_name, sample.payload.to_bytes())
            with lock:
                got[name].append(msg)
        return on

    subs = [b.declare_subscriber(keys.data_key("simtest", name), keep(name)) for name in STREAMS]
    samples = []
    src = SimSource(a, profile, "simtest", registry, seed=3, rate_hz=100, on_sample=samples.append)
    time.sleep(0.5)
    src.start()
    time.sleep(1.0)
    src.close()
    n_closed = len(samples)
    time.sleep(0.3)
    assert len(samples) == n_closed                 # no tick after close returned
    for sub in subs:
        sub.undeclare()
    assert 80 <= len(samples) <= 120                # ~100 Hz for 1 s
    by_stamp = {s.t_ns: (i, s) for i, s in enumerate(samples)}
    for name, field in STREAMS.items():
        assert len(got[name]) >= len(samples) - 2
        for msg in got[name]:
            i, s = by_stamp[header_ns(msg)]
            want = sensor_frame(profile, s.t_ns, i, s.counts, "sim") if name == "sensors/raw" \
                else truth_messages(profile, s)[name]
            assert msg["header"]["frame_id"] == "base"
            assert np.asarray(want[field]).size > 0
            for key, value in want.items():
                if isinstance(value, np.ndarray):
                    np.testing.assert_array_equal(np.asarray(msg[key]).ravel(), value.ravel(), err_msg=key)
                elif isinstance(value, (list, tuple)):
                    assert np.asarray(msg[key]).tolist() == list(value), key
                elif key != "header":
                    assert msg[key] == value, key
            if name == "sensors/raw":
                assert msg["sample_index"] == i


def test_camera_frames_are_rendered_off_the_tick_and_keep_their_sample_stamp(zenoh_pair, registry):
    a, b, _ = zenoh_pair
    profile = load_profile("bellows-finger")
    frames, lock = [], threading.Lock()

    def on(sample):
        msg = registry.decode(keys.stream("camera/image").type_name, sample.payload.to_bytes())
        with lock:
            frames.append(msg)

    sub = b.declare_subscriber(keys.data_key("simcam", "camera/image"), on)
    samples = []
    src = SimSource(a, profile, "simcam", registry, seed=3, rate_hz=100, camera_fps=30,
                    on_sample=samples.append, camera_blur_px=0.8)
    time.sleep(0.5)
    src.start()
    time.sleep(1.0)
    src.close()
    time.sleep(0.3)
    sub.undeclare()
    counts = src.summary()["camera_frames"]
    assert counts["failed"] == 0 and counts["submitted"] >= 20
    assert counts["published"] == counts["submitted"]          # close publishes what was queued
    assert len(frames) == counts["published"]
    stamps = {s.t_ns for s in samples}
    assert all(header_ns(f) in stamps and f["format"] == "jpeg" and bytes(f["data"][:2]) == b"\xff\xd8"
               for f in frames)
