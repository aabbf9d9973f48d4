"""The linear baseline: ridge regression from sensor counts to marker coordinates, exported to ONNX.

It shows what the network buys over a linear map of the same inputs on the same labels and the
same split. Inputs are standardised with the training part's mean and standard deviation; the
penalty is the one of ``alphas`` with the lowest validation error (the training error when the
validation part is empty). The ONNX graph (``Sub -> Div -> Gemm``, input ``sensors``, output
``markers``) runs in the ffnn stage like any calibrated model.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from softtwin.model.baseline_fit import best_on, standardisation

ALPHAS = (1e-3, 1e-2, 1e-1, 1.0, 10.0, 100.0)


@dataclass(frozen=True)
class RidgeModel:
    x_mean: np.ndarray
    x_scale: np.ndarray
    coef: np.ndarray
    """(n_out, n_in) on standardised inputs."""
    intercept: np.ndarray
    alpha: float

    def predict(self, x: np.ndarray) -> np.ndarray:
        return ((np.asarray(x, dtype=np.float64) - self.x_mean) / self.x_scale) @ self.coef.T + self.intercept


def _solve(z: np.ndarray, y: np.ndarray, alpha: float) -> tuple[np.ndarray, np.ndarray]:
    y_mean = y.mean(axis=0)
    a = z.T @ z + alpha * np.eye(z.shape[1])
    coef = np.linalg.solve(a, z.T @ (y - y_mean)).T
    return coef, y_mean


def fit_ridge(x: np.ndarray, y: np.ndarray, train: np.ndarray, validation: np.ndarray,
              alphas=ALPHAS) -> RidgeModel:
    x, y = np.asarray(x, dtype=np.float64), np.asarray(y, dtype=np.float64)
    mean, scale = standardisation(x[train])
    zt = (x[train] - mean) / scale

    def model(alpha: float) -> RidgeModel:
        coef, icpt = _solve(zt, y[train], alpha)
        return RidgeModel(mean, scale, coef, icpt, float(alpha))
    return best_on((model(a) for a in alphas), x, y, validation if len(validation) else train)


def export_ridge_onnx(model: RidgeModel, path: str | Path, *, input_names, output_names,
                      metadata: dict | None = None) -> str:
    """Write the ONNX graph (float64); returns the file's sha256."""
    # lazy: pulls in onnx
    from onnx import TensorProto, helper, numpy_helper

    from softtwin.model.onnx_export import INPUT_NAME, OUTPUT_NAME, save_baseline_onnx

    n_in, n_out = model.coef.shape[1], model.coef.shape[0]
    inits = [numpy_helper.from_array(np.asarray(v, dtype=np.float64), name) for name, v in
             (("x_mean", model.x_mean), ("x_scale", model.x_scale), ("W", model.coef), ("b", model.intercept))]
    nodes = [helper.make_node("Sub", [INPUT_NAME, "x_mean"], ["xc"], name="standardise_sub"),
             helper.make_node("Div", ["xc", "x_scale"], ["z"], name="standardise_div"),
             helper.make_node("Gemm", ["z", "W", "b"], [OUTPUT_NAME], name="linear", transB=1)]
    graph = helper.make_graph(nodes, "softtwin_ridge",
                              [helper.make_tensor_value_info(INPUT_NAME, TensorProto.DOUBLE, ["N", n_in])],
                              [helper.make_tensor_value_info(OUTPUT_NAME, TensorProto.DOUBLE, ["N", n_out])],
                              initializer=inits, doc_string="ridge regression: y = ((x - x_mean) / x_scale) @ W.T + b")
    return save_baseline_onnx(graph, path, kind="ridge", input_names=input_names, output_names=output_names,
                              props={"alpha": repr(model.alpha)}, metadata=metadata)
