"""The nearest-neighbour baseline: the labels of the k calibration samples closest in sensor space.

Beside ridge (what a linear map gives) it shows what pure look-up gives: no model of the
actuator, only the calibration set. It interpolates well where calibration is dense and fails
where the counts move into directions the calibration never sampled (loads, contact), which is
what a network has to do better than. Inputs are standardised with the training part's mean and
standard deviation; the prediction is the inverse-distance weighted mean of the k nearest
training labels, k the one of ``KS`` with the lowest validation error. The ONNX graph (input
``sensors``, output ``markers``: distances, ``TopK``, ``Gather``, weighted mean) runs in the ffnn
stage like any calibrated model; the training set is stored in it.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from softtwin.model.baseline_fit import best_on, standardisation

KS = (1, 3, 5, 10)
EPS_WEIGHT = 1e-6
"""Added to each distance before inverting it, so an exact match does not divide by zero."""


@dataclass(frozen=True)
class NeighboursModel:
    x_mean: np.ndarray
    x_scale: np.ndarray
    train_z: np.ndarray
    """(n_train, n_in) standardised training inputs."""
    train_y: np.ndarray
    """(n_train, n_out) their labels."""
    k: int

    def predict(self, x: np.ndarray) -> np.ndarray:
        z = (np.atleast_2d(np.asarray(x, dtype=np.float64)) - self.x_mean) / self.x_scale
        d2 = (z * z).sum(1)[:, None] - 2.0 * z @ self.train_z.T + (self.train_z * self.train_z).sum(1)[None]
        k = min(self.k, len(self.train_z))
        idx = np.argpartition(d2, k - 1, axis=1)[:, :k]
        w = 1.0 / (np.sqrt(np.maximum(np.take_along_axis(d2, idx, 1), 0.0)) + EPS_WEIGHT)
        return (self.train_y[idx] * w[..., None]).sum(1) / w.sum(1, keepdims=True)


def fit_neighbours(x: np.ndarray, y: np.ndarray, train: np.ndarray, validation: np.ndarray,
                   ks=KS) -> NeighboursModel:
    x, y = np.asarray(x, dtype=np.float64), np.asarray(y, dtype=np.float64)
    mean, scale = standardisation(x[train])
    zt = (x[train] - mean) / scale
    models = [NeighboursModel(mean, scale, zt, y[train], int(min(k, len(zt)))) for k in ks]
    if not len(validation):
        return NeighboursModel(mean, scale, zt, y[train], int(min(5, len(zt))))
    return best_on(models, x, y, validation)


def export_neighbours_onnx(model: NeighboursModel, path: str | Path, *, input_names, output_names,
                           metadata: dict | None = None) -> str:
    """Write the ONNX graph (float64); returns the file's sha256."""
    # lazy: pulls in onnx
    from onnx import TensorProto, helper, numpy_helper

    from softtwin.model.onnx_export import INPUT_NAME, OUTPUT_NAME, save_baseline_onnx

    n_in, n_out = model.train_z.shape[1], model.train_y.shape[1]
    k = min(model.k, len(model.train_z))
    arrays = (("x_mean", model.x_mean), ("x_scale", model.x_scale), ("Zt", model.train_z.T),
              ("z_sq", (model.train_z ** 2).sum(1)), ("Y", model.train_y), ("minus_two", np.array(-2.0)),
              ("zero", np.array(0.0)), ("eps", np.array(EPS_WEIGHT)), ("one", np.array(1.0)))
    inits = [numpy_helper.from_array(np.asarray(v, dtype=np.float64), name) for name, v in arrays]
    inits.append(numpy_helper.from_array(np.array([k], dtype=np.int64), "k"))
    inits.append(numpy_helper.from_array(np.array([1], dtype=np.int64), "axis1"))
    inits.append(numpy_helper.from_array(np.array([2], dtype=np.int64), "axis2"))
    node = helper.make_node
    nodes = [
        node("Sub", [INPUT_NAME, "x_mean"], ["xc"]), node("Div", ["xc", "x_scale"], ["z"]),
        node("Mul", ["z", "z"], ["zz"]), node("ReduceSum", ["zz", "axis1"], ["q_sq"], keepdims=1),
        node("MatMul", ["z", "Zt"], ["cross"]), node("Mul", ["cross", "minus_two"], ["cross2"]),
        node("Add", ["cross2", "q_sq"], ["d_part"]), node("Add", ["d_part", "z_sq"], ["d2_raw"]),
        node("Max", ["d2_raw", "zero"], ["d2"]),
        node("TopK", ["d2", "k"], ["near_d2", "near_idx"], axis=1, largest=0, sorted=1),
        node("Sqrt", ["near_d2"], ["near_d"]), node("Add", ["near_d", "eps"], ["near_de"]),
        node("Div", ["one", "near_de"], ["w"]),
        node("Gather", ["Y", "near_idx"], ["near_y"], axis=0),
        node("Unsqueeze", ["w", "axis2"], ["w3"]), node("Mul", ["near_y", "w3"], ["wy"]),
        node("ReduceSum", ["wy", "axis1"], ["wy_sum"], keepdims=0),
        node("ReduceSum", ["w", "axis1"], ["w_sum"], keepdims=1),
        node("Div", ["wy_sum", "w_sum"], [OUTPUT_NAME]),
    ]
    graph = helper.make_graph(nodes, "softtwin_neighbours",
                              [helper.make_tensor_value_info(INPUT_NAME, TensorProto.DOUBLE, ["N", n_in])],
                              [helper.make_tensor_value_info(OUTPUT_NAME, TensorProto.DOUBLE, ["N", n_out])],
                              initializer=inits,
                              doc_string=f"{k} nearest neighbours, inverse-distance weighted, standardised inputs")
    return save_baseline_onnx(graph, path, kind="neighbours", input_names=input_names, output_names=output_names,
                              props={"k": str(k)}, metadata=metadata)
