"""The camera worker process: frames of the virtual finger, JPEGs of a real camera, ordering and drops."""

import pytest

from softtwin.station.camera_worker import CameraWorker, WorkerSpec


def test_frames_in_order_with_their_radius():
    from softtwin.curvature.render import FlexCamera
    from softtwin.sim.camera import encode_jpeg

    w = CameraWorker(WorkerSpec(render=True, length_mm=100.0, seed=1), max_pending=50)
    try:
        curvatures = [0.005 + 0.004 * i for i in range(5)]
        for i, k in enumerate(curvatures):
            assert w.submit(1_000 + i, curvature_per_mm=k)
        # a real camera's JPEG (here one rendered in this process) and a broken one
        jpeg = encode_jpeg(FlexCamera(seed=2).render(0.02, 100.0), 85)
        assert w.submit(2_000, jpeg=jpeg) and w.submit(2_001, jpeg=b"not a jpeg")
        done = w.finish(30.0)
        assert [d[0] for d in done] == [1_000 + i for i in range(5)] + [2_000, 2_001]
        assert w.pending == 0 and w.dropped == 0
        for (t, data, radius), k in zip(done, curvatures + [0.02]):
            assert data[:2] == b"\xff\xd8" and radius["header"]["stamp"]["nanosec"] == t
            assert radius["status"] == 0 and radius["curvature_per_mm"] == pytest.approx(k, rel=0.05)
        assert done[5][1] == jpeg
        assert done[6][2]["status"] == 3 and done[6][2]["radius_mm"] == 0.0  # undecodable: DEGENERATE, no number
        assert w.camera_model_json is not None
    finally:
        w.close()
    assert w.core_counters.get("frames") == 7 and w.core_counters.get("undecodable") == 1


def test_without_a_model_frames_pass_without_radius_and_a_full_queue_drops():
    import os
    import signal

    w = CameraWorker(WorkerSpec(render=False), max_pending=2)
    try:
        assert w.camera_model_json is None
        os.kill(w.pid, signal.SIGSTOP)          # a worker that has fallen behind
        try:
            accepted = [w.submit(5 + i, jpeg=b"\xff\xd8frame") for i in range(5)]
        finally:
            os.kill(w.pid, signal.SIGCONT)
        assert accepted == [True, True, False, False, False] and w.dropped == 3
        assert w.finish(30.0) == [(5, b"\xff\xd8frame", None), (6, b"\xff\xd8frame", None)]
    finally:
        w.close()
    with pytest.raises(ValueError):
        CameraWorker(WorkerSpec(render=True), max_pending=0)
