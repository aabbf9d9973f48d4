"""Export of an `MlpNetwork` to ONNX (opset 17) with its scaling inside the graph.

Graph (input `sensors` [N, n_in] -> output `markers` [N, n_out], N dynamic), the published formula
node by node:

    Sub(x, in_xoffset) -> Mul(in_gain) -> Add(in_ymin)                    # mapminmax
    Gemm(xp, W1, b1, transB=1) -> Tanh                                    # hidden layer
    Gemm(a1, W2, b2, transB=1)                                            # linear output
    Sub(out_ymin) -> Div(out_gain) -> Add(out_xoffset)                    # mapminmax reversed

Precision: float64 by default. Measured on the 2018 network with 1000 inputs drawn uniformly in
its channel ranges: float64 agrees with the numpy formula to 1.2e-10 relative (worst element);
float32 reaches 3e-6 relative at the 99th percentile, and uniform independent channels extrapolate
off the calibration manifold to outputs near 0 px where its relative error is unbounded (0.4 seen,
1e-4 px absolute). A 1e-6 relative contract therefore needs float64, and it costs nothing
measurable at this size: single-sample latency is the session call (9 us either way here).
`dtype="float32"` stays available for targets that want it (agreement ~1e-4 of the output span).
"""

from __future__ import annotations

import hashlib
import json
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path

import numpy as np
import onnx
from onnx import TensorProto, helper, numpy_helper

from softtwin.model.network import MinMaxScaling, MlpNetwork

OPSET = 17
INPUT_NAME = "sensors"
OUTPUT_NAME = "markers"
PRODUCER = "softtwin"

_DTYPES = {"float64": (np.float64, TensorProto.DOUBLE), "float32": (np.float32, TensorProto.FLOAT)}


def build_onnx_model(net: MlpNetwork, *, dtype: str = "float64", input_name: str = INPUT_NAME,
                     output_name: str = OUTPUT_NAME, metadata: dict | None = None) -> onnx.ModelProto:
    """The ONNX model of `net`; checked with `onnx.checker` before it is returned."""
    if dtype not in _DTYPES:
        raise ValueError(f"dtype must be one of {', '.join(_DTYPES)}, got {dtype!r}")
    np_dtype, onnx_dtype = _DTYPES[dtype]
    si, so = net.input_scaling, net.output_scaling

    def init(name: str, value) -> onnx.TensorProto:
        return numpy_helper.from_array(np.asarray(value, dtype=np_dtype), name)

    initializers = [
        init("in_xoffset", si.xoffset), init("in_gain", si.gain), init("in_ymin", si.ymin),
        init("W1", net.w1), init("b1", net.b1), init("W2", net.w2), init("b2", net.b2),
        init("out_ymin", so.ymin), init("out_gain", so.gain), init("out_xoffset", so.xoffset),
    ]
    nodes = [
        helper.make_node("Sub", [input_name, "in_xoffset"], ["x_centered"], name="mapminmax_sub"),
        helper.make_node("Mul", ["x_centered", "in_gain"], ["x_gained"], name="mapminmax_mul"),
        helper.make_node("Add", ["x_gained", "in_ymin"], ["xp"], name="mapminmax_add"),
        helper.make_node("Gemm", ["xp", "W1", "b1"], ["n1"], name="hidden_gemm", transB=1),
        helper.make_node("Tanh", ["n1"], ["a1"], name="hidden_tanh"),
        helper.make_node("Gemm", ["a1", "W2", "b2"], ["a2"], name="output_gemm", transB=1),
        helper.make_node("Sub", ["a2", "out_ymin"], ["y_shifted"], name="reverse_sub"),
        helper.make_node("Div", ["y_shifted", "out_gain"], ["y_scaled"], name="reverse_div"),
        helper.make_node("Add", ["y_scaled", "out_xoffset"], [output_name], name="reverse_add"),
    ]
    graph = helper.make_graph(
        nodes, net.name or "softtwin_mlp",
        [helper.make_tensor_value_info(input_name, onnx_dtype, ["N", net.n_in])],
        [helper.make_tensor_value_info(output_name, onnx_dtype, ["N", net.n_out])],
        initializer=initializers,
        doc_string=f"{net.n_in}-{net.hidden}-{net.n_out} tanh MLP with mapminmax scaling: "
                   "xp=(x-in_xoffset)*in_gain+in_ymin; a1=tanh(W1@xp+b1); a2=W2@a1+b2; "
                   "y=(a2-out_ymin)/out_gain+out_xoffset")
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", OPSET)],
                              producer_name=PRODUCER, producer_version=_softtwin_version(),
                              doc_string=net.description or "softtwin calibration network")
    model.ir_version = min(model.ir_version, 8)  # opset 17 era; readable by any ONNX Runtime >= 1.14
    props = {
        "softtwin.format": "mlp-mapminmax/1",
        "softtwin.shape": json.dumps(list(net.shape)),
        "softtwin.dtype": dtype,
        "input_tensor": input_name, "output_tensor": output_name,
        "input_names": json.dumps(list(net.input_names)),
        "output_names": json.dumps(list(net.output_names)),
        "input_units": net.input_units, "output_units": net.output_units,
        "name": net.name,
    }
    for k, v in (metadata or {}).items():
        props[str(k)] = v if isinstance(v, str) else json.dumps(v)
    helper.set_model_props(model, props)
    onnx.checker.check_model(model, full_check=True)
    return model


def export_onnx(net: MlpNetwork, path: str | Path, *, dtype: str = "float64", metadata: dict | None = None,
                input_name: str = INPUT_NAME, output_name: str = OUTPUT_NAME) -> str:
    """Write `net` to `path` (atomically); returns the sha256 of the written file."""
    return write_onnx(build_onnx_model(net, dtype=dtype, metadata=metadata, input_name=input_name,
                                       output_name=output_name), path)


def save_baseline_onnx(graph: onnx.GraphProto, path: str | Path, *, kind: str, input_names, output_names,
                       props: dict[str, str], metadata: dict | None = None) -> str:
    """A baseline's graph (input ``sensors``, output ``markers``, mm) with the metadata the ffnn stage reads,
    checked and written atomically; returns the file's sha256."""
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", OPSET)], producer_name=PRODUCER)
    model.ir_version = min(model.ir_version, 8)
    meta = {"softtwin.format": f"{kind}/1", "softtwin.kind": kind, **props,
            "input_tensor": INPUT_NAME, "output_tensor": OUTPUT_NAME,
            "input_names": json.dumps(list(input_names)), "output_names": json.dumps(list(output_names)),
            "input_units": "counts", "output_units": "mm"}
    meta.update({str(k): v if isinstance(v, str) else json.dumps(v) for k, v in (metadata or {}).items()})
    helper.set_model_props(model, meta)
    onnx.checker.check_model(model, full_check=True)
    return write_onnx(model, path)


def write_onnx(model: onnx.ModelProto, path: str | Path) -> str:
    """Serialise `model` to `path` through a temporary file (a reader never sees half a model); its sha256."""
    data = model.SerializeToString()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_bytes(data)
    tmp.replace(path)
    return hashlib.sha256(data).hexdigest()


def model_metadata(model: onnx.ModelProto) -> dict[str, str]:
    return {p.key: p.value for p in model.metadata_props}


def network_from_onnx_model(model: onnx.ModelProto) -> MlpNetwork:
    """Read back a model written by `build_onnx_model` as an `MlpNetwork` (for numpy fallbacks and tests)."""
    meta = model_metadata(model)
    if meta.get("softtwin.format") != "mlp-mapminmax/1":
        raise ValueError("not a softtwin MLP model (metadata softtwin.format missing)")
    w = {t.name: numpy_helper.to_array(t).astype(np.float64) for t in model.graph.initializer}
    try:
        return MlpNetwork(
            input_scaling=MinMaxScaling(w["in_xoffset"], w["in_gain"], float(w["in_ymin"])),
            w1=w["W1"], b1=w["b1"], w2=w["W2"], b2=w["b2"],
            output_scaling=MinMaxScaling(w["out_xoffset"], w["out_gain"], float(w["out_ymin"])),
            input_names=tuple(json.loads(meta.get("input_names", "[]"))),
            output_names=tuple(json.loads(meta.get("output_names", "[]"))),
            input_units=meta.get("input_units", ""), output_units=meta.get("output_units", ""),
            name=meta.get("name", ""))
    except KeyError as exc:
        raise ValueError(f"softtwin MLP model without initializer {exc.args[0]!r}") from None


def _softtwin_version() -> str:
    try:
        return version("softtwin")
    except PackageNotFoundError:
        return "0"
