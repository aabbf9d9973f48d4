"""`softtwin bench network`: latency of the 16-10-12 calibration network, numpy against ONNX Runtime.

Figures (medians over `rounds` rounds of `calls` calls each, in microseconds per sample): the numpy
formula on a 1-D input, `NetworkRuntime.run_one` with plain `sess.run` and with IO binding, and
the batch throughput of `run_batch` in samples/s. The network is the 2018 one when
../shared/data/softgripper-2018 is present, else a seeded random 16-10-12 network (same cost).
Target: single sample under 20 us (the paper: 0.68 ms).
"""

from __future__ import annotations

import tempfile
import time
from pathlib import Path

import numpy as np
import onnxruntime as ort

from softtwin.model.matlab_import import MatlabImportError, load_matlab_json
from softtwin.model.network import MinMaxScaling, MlpNetwork

SHARED_JSON = Path(__file__).resolve().parents[2].parent / "shared" / "data" / "softgripper-2018" / "ffnn-16-10-12.json"


def _network():
    if SHARED_JSON.is_file():
        try:
            return load_matlab_json(SHARED_JSON), "softgripper-2018 ffnn-16-10-12"
        except MatlabImportError:
            pass
    rng = np.random.default_rng(0)
    lo = rng.uniform(1000, 6000, 16)
    net = MlpNetwork(MinMaxScaling(lo, 2.0 / rng.uniform(300, 3000, 16)), rng.normal(0, 1, (10, 16)),
                     rng.normal(0, 1, 10), rng.normal(0, 1, (12, 10)), rng.normal(0, 1, 12),
                     MinMaxScaling(rng.uniform(0, 100, 12), rng.uniform(0.01, 1, 12)))
    return net, "random 16-10-12"


def _median_us(fn, xs: np.ndarray, calls: int, rounds: int) -> float:
    for i in range(min(calls, 500)):
        fn(xs[i % len(xs)])
    per = []
    for _ in range(rounds):
        t0 = time.perf_counter()
        for i in range(calls):
            fn(xs[i % len(xs)])
        per.append((time.perf_counter() - t0) / calls * 1e6)
    return float(np.median(per))


def run_network_bench(calls: int = 2000, rounds: int = 15, batch: int = 100_000, batch_rounds: int = 7,
                      dtype: str = "float64") -> dict:
    """Medians in us per sample for single samples; samples/s for the batch path."""
    # lazy: pulls in onnx
    from softtwin.model.onnx_export import export_onnx
    from softtwin.model.runtime import NetworkRuntime

    net, label = _network()
    r = net.input_scaling.ranges()
    rng = np.random.default_rng(1)
    xs = rng.uniform(r[:, 0], r[:, 1], size=(256, net.n_in))
    xb = rng.uniform(r[:, 0], r[:, 1], size=(batch, net.n_in))
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / "bench.onnx"
        export_onnx(net, path, dtype=dtype)
        plain = NetworkRuntime(path, io_binding=False)
        bound = NetworkRuntime(path, io_binding=True)
        out = np.empty(net.n_out, dtype=bound.dtype)
        res = {
            "network": label, "dtype": dtype,
            "numpy_single_us": _median_us(net.forward, xs, calls, rounds),
            "ort_run_single_us": _median_us(plain.run_one, xs, calls, rounds),
            "ort_iobinding_single_us": _median_us(bound.run_one, xs, calls, rounds),
            "ort_iobinding_single_out_us": _median_us(lambda x: bound.run_one(x, out=out), xs, calls, rounds),
        }
        # the bare library: a plain InferenceSession (one thread, like ours) and `run` on a (1, n_in) array
        so = ort.SessionOptions()
        so.intra_op_num_threads = 1
        sess = ort.InferenceSession(str(path), so, providers=["CPUExecutionProvider"])
        name = sess.get_inputs()[0].name
        rows = xs.astype(bound.dtype)[:, None, :]
        res["bare_ort_run_single_us"] = _median_us(lambda x: sess.run(None, {name: x}), rows, calls, rounds)
        res["ratio_to_bare"] = res["ort_iobinding_single_us"] / res["bare_ort_run_single_us"]
        xbd = xb.astype(bound.dtype)
        bound.run_batch(xbd)
        per = []
        for _ in range(batch_rounds):
            t0 = time.perf_counter()
            bound.run_batch(xbd)
            per.append(batch / (time.perf_counter() - t0))
        res["ort_batch_samples_per_s"] = float(np.median(per))
        res["batch_size"] = batch
        res["batch_threads"] = bound._batch_threads
        net.forward(xb)
        per = []
        for _ in range(3):
            t0 = time.perf_counter()
            net.forward(xb)
            per.append(batch / (time.perf_counter() - t0))
        res["numpy_batch_samples_per_s"] = float(np.median(per))
        np.testing.assert_allclose(bound.run_one(xs[0]), net.forward(xs[0]), rtol=1e-6 if dtype == "float64" else 1e-3)
    res["target_single_us"] = 20.0
    res["paper_network_us"] = 680.0
    return res


def format_network_bench(r: dict) -> str:
    bare = (f"\n  ours (NetworkRuntime.run_one, IO binding) {r['ort_iobinding_single_us']:.1f} us beside the bare "
            f"library (a plain InferenceSession.run on the same samples) {r['bare_ort_run_single_us']:.1f} us: "
            f"ratio {r['ratio_to_bare']:.2f}" if "ratio_to_bare" in r else "")
    return (f"network ({r['network']}, {r['dtype']}): numpy {r['numpy_single_us']:.1f} us | "
            f"ORT run {r['ort_run_single_us']:.1f} us | ORT IO binding {r['ort_iobinding_single_us']:.1f} us "
            f"({r['ort_iobinding_single_out_us']:.1f} us into a caller buffer) | batch "
            f"{r['ort_batch_samples_per_s'] / 1e6:.1f} M samples/s ORT, {r['numpy_batch_samples_per_s'] / 1e6:.1f} "
            f"M samples/s numpy (target < {r['target_single_us']:.0f} us; paper {r['paper_network_us']:.0f} us)"
            + bare)


if __name__ == "__main__":
    import json
    res = run_network_bench()
    print(format_network_bench(res))
    print(json.dumps(res, indent=2))
