"""The issue's final check: a full session against the emulated station over a pseudo-terminal
(`softtwin session`, virtual camera, radius from the frames), recorded, used by `softtwin train-lstm`,
whose LSTM beats the feed-forward model on the held-out block; then the trained model runs as the
live `state` stage (`softtwin stage state`) over the replayed session on real Zenoh."""

from __future__ import annotations

import json
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).parents[1]))
from softtwin.bus.ports import free_port  # noqa: E402
from st_helpers import bus_flags, run_softtwin, softtwin_cmd  # noqa: E402

pytest.importorskip("torch", reason="training needs the optional extra: pip install 'softtwin[train]'")
pytestmark = pytest.mark.e2e

SESSION_S = 120
"""The emulated finger bends slowly (a ~30 s natural period) and its flex sensor has a dead band after
each reversal: a 60-90 s session often holds no example of the branch the held-out block needs (the
LSTM then loses to the baseline by chance, measured); 120 s with short holds (1-4 s) covers both."""
ROBOT = "flex1"


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    folder = tmp_path_factory.mktemp("e2e")
    rec = folder / "session.mcap"
    r = run_softtwin("session", "--duration", str(SESSION_S), "--hold", "1", "4", "-o", str(rec), "--seed", "3",
                     *bus_flags(),
                     timeout=SESSION_S + 120)
    assert r.returncode == 0, r.stderr[-2000:]
    return rec


@pytest.fixture(scope="module")
def trained(recorded):
    model = recorded.parent / "state.onnx"
    r = run_softtwin("train-lstm", str(recorded), "-o", str(model), "--epochs", "40", "--seed", "0", "--no-progress",
                     timeout=300)
    assert r.returncode == 0, r.stderr[-2000:]
    return model, r


def test_session_trains_an_lstm_that_beats_the_feed_forward_model(trained):
    model, r = trained
    card = json.loads(model.with_name("state.card.json").read_text())
    h = card["held_out"]
    lstm, ffnn = h["lstm"]["camera"]["rmse_per_mm"], h["ffnn"]["camera"]["rmse_per_mm"]
    print(f"held-out curvature RMSE: LSTM {lstm * 1e3:.3f} 1/m, FFNN {ffnn * 1e3:.3f} 1/m "
          f"({h['lstm']['camera']['n']} samples); vs truth LSTM {h['lstm']['truth']['rmse_per_mm'] * 1e3:.3f}, "
          f"FFNN {h['ffnn']['truth']['rmse_per_mm'] * 1e3:.3f}")
    assert card["data"]["frames"] > 0.8 * SESSION_S * 10, card["data"]
    assert h["lstm"]["truth"]["n"] > 0, "an emulated session records truth/radius"
    assert card["verification"]["onnxruntime_vs_torch_max_abs_per_mm"] <= 1e-5
    assert lstm < ffnn, f"LSTM {lstm} vs FFNN {ffnn}"
    assert card["lstm_beats_ffnn"] and "LSTM beats FFNN" in r.stdout


def test_the_model_runs_as_the_live_state_stage_over_the_replayed_session(trained, recorded):
    import zenoh

    from softtwin.bus.session import BusConfig, open_session
    from softtwin.msgs import CURVATURE, SchemaRegistry
    from softtwin.replay.timeline import Timeline
    from softtwin.statemodel.stage import StateConfig, StateCore

    model, _ = trained
    # the expected output: the same core offline over the recorded frames
    reg = SchemaRegistry.default()
    tl = Timeline([recorded])
    frames = [reg.decode("softtwin_msgs/msg/SensorFrame", s.payload) for s in tl.samples()
              if s.key == f"softtwin/{ROBOT}/sensors/raw"]
    tl.close()
    core = StateCore(StateConfig(model))
    expected = {(f["header"]["stamp"]["sec"], f["header"]["stamp"]["nanosec"]): o["curvature_per_mm"]
                for f in frames if (o := core.step(f)) is not None}
    assert len(expected) > 0.9 * len(frames)

    endpoint = f"tcp/127.0.0.1:{free_port()}"
    stage = subprocess.Popen(softtwin_cmd("stage", "state", "--profile", "flex-finger", "--robot", ROBOT,
                                          "--model", str(model), *bus_flags(listen=endpoint)),
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    sess = open_session(BusConfig(connect=(endpoint,), listen=(), multicast=False))
    got: dict = {}
    lock = threading.Lock()

    def on(sample):
        m = reg.decode(CURVATURE, sample.payload.to_bytes())
        with lock:
            got[(m["header"]["stamp"]["sec"], m["header"]["stamp"]["nanosec"])] = m

    up = threading.Event()
    sub = sess.declare_subscriber(f"softtwin/{ROBOT}/radius", zenoh.handlers.Callback(on))
    diag = sess.declare_subscriber(f"softtwin/{ROBOT}/diag/state", zenoh.handlers.Callback(lambda s: up.set()))
    try:
        # the stage's node publishes diagnostics once it is subscribed
        assert up.wait(60), "no diagnostics from `softtwin stage state`"
        assert stage.poll() is None, stage.communicate()[1][-2000:]
        r = run_softtwin("replay", str(recorded), "--include", f"softtwin/{ROBOT}/sensors/raw",
                         "--rate", "20", *bus_flags(connect=endpoint), timeout=120)
        assert r.returncode == 0, r.stderr[-2000:]
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline:
            with lock:
                if len(got) >= len(expected):
                    break
            time.sleep(0.1)
    finally:
        sub.undeclare()
        diag.undeclare()
        sess.close()
        stage.terminate()
        stage.communicate(timeout=20)
    with lock:
        live = dict(got)
    assert len(live) == len(expected), (len(live), len(expected))
    assert all(m["source"] == "lstm" for m in live.values())
    diff = np.array([live[k]["curvature_per_mm"] - expected[k] for k in expected])
    assert np.max(np.abs(diff)) < 1e-6
