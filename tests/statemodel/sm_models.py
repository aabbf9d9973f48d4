"""State models built with `onnx.helper` (no torch) and a numpy LSTM to check the stage against.

The graph has the interface `softtwin train-lstm` exports (x, h, c -> curvature, h_out, c_out,
opset 17, the same metadata), with seeded random weights, so the stage and the runtime are tested
where PyTorch is not installed.
"""

from __future__ import annotations

import json

import numpy as np
import onnx
from onnx import TensorProto, helper, numpy_helper

from softtwin.statemodel.export import MODEL_FORMAT


def lstm_weights(hidden: int = 8, seed: int = 0) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(seed)
    return {"W": rng.normal(0, 0.6, (1, 4 * hidden, 2)).astype(np.float32),
            "R": rng.normal(0, 0.3, (1, 4 * hidden, hidden)).astype(np.float32),
            "B": rng.normal(0, 0.1, (1, 8 * hidden)).astype(np.float32),
            "head_w": rng.normal(0, 0.01, (1, hidden)).astype(np.float32),
            "head_b": np.array([0.02], dtype=np.float32)}


def _meta(model, kind: str, usual_index_step: int, fmt: str, warmup_steps: int = 0) -> None:
    for k, v in {"format": fmt, "kind": kind, "input_names": json.dumps(["pressure", "strain"]),
                 "input_units": json.dumps(["bar", "V"]), "usual_index_step": json.dumps(usual_index_step),
                 "warmup_steps": json.dumps(warmup_steps)}.items():
        e = model.metadata_props.add()
        e.key, e.value = k, v


def lstm_model_bytes(weights: dict, usual_index_step: int = 1, fmt: str = MODEL_FORMAT,
                     warmup_steps: int = 0) -> bytes:
    hidden = weights["R"].shape[2]
    f = TensorProto.FLOAT
    inits = [numpy_helper.from_array(weights[k], k) for k in ("W", "R", "B", "head_w", "head_b")]
    inits.append(numpy_helper.from_array(np.array([0], dtype=np.int64), "axis0"))
    nodes = [
        helper.make_node("Unsqueeze", ["x", "axis0"], ["X"]),
        helper.make_node("Unsqueeze", ["h", "axis0"], ["H0"]),
        helper.make_node("Unsqueeze", ["c", "axis0"], ["C0"]),
        helper.make_node("LSTM", ["X", "W", "R", "B", "", "H0", "C0"], ["Y", "Yh", "Yc"], hidden_size=hidden),
        helper.make_node("Squeeze", ["Yh", "axis0"], ["h_out"]),
        helper.make_node("Squeeze", ["Yc", "axis0"], ["c_out"]),
        helper.make_node("Gemm", ["h_out", "head_w", "head_b"], ["curvature"], transB=1),
    ]
    graph = helper.make_graph(
        nodes, "lstm_step",
        [helper.make_tensor_value_info("x", f, [1, 2]), helper.make_tensor_value_info("h", f, [1, hidden]),
         helper.make_tensor_value_info("c", f, [1, hidden])],
        [helper.make_tensor_value_info("curvature", f, [1, 1]), helper.make_tensor_value_info("h_out", f, [1, hidden]),
         helper.make_tensor_value_info("c_out", f, [1, hidden])], inits)
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    model.ir_version = 8
    _meta(model, "lstm", usual_index_step, fmt, warmup_steps)
    onnx.checker.check_model(model, full_check=True)
    return model.SerializeToString()


def ffnn_model_bytes(seed: int = 0) -> bytes:
    rng = np.random.default_rng(seed)
    f = TensorProto.FLOAT
    inits = [numpy_helper.from_array(rng.normal(0, 0.01, (1, 2)).astype(np.float32), "w"),
             numpy_helper.from_array(np.array([0.01], dtype=np.float32), "b")]
    graph = helper.make_graph([helper.make_node("Gemm", ["x", "w", "b"], ["curvature"], transB=1)], "ffnn_step",
                              [helper.make_tensor_value_info("x", f, [1, 2])],
                              [helper.make_tensor_value_info("curvature", f, [1, 1])], inits)
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    model.ir_version = 8
    _meta(model, "ffnn", 1, MODEL_FORMAT)
    return model.SerializeToString()


def _sigmoid(z):
    return 1.0 / (1.0 + np.exp(-z))


def numpy_lstm(weights: dict, inputs: np.ndarray) -> np.ndarray:
    """Curvature over a sequence from a zero state, ONNX gate order (i, o, f, c)."""
    W, R, B = (weights[k][0].astype(np.float64) for k in ("W", "R", "B"))
    hidden = R.shape[1]
    b = B[:4 * hidden] + B[4 * hidden:]
    h, c = np.zeros(hidden), np.zeros(hidden)
    out = []
    for x in np.asarray(inputs, dtype=np.float64):
        z = W @ x + R @ h + b
        i, o, f, g = (z[k * hidden:(k + 1) * hidden] for k in range(4))
        c = _sigmoid(f) * c + _sigmoid(i) * np.tanh(g)
        h = _sigmoid(o) * np.tanh(c)
        out.append(float(weights["head_w"][0] @ h + weights["head_b"][0]))
    return np.array(out)
