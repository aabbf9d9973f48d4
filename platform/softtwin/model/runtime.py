"""ONNX Runtime wrapper for the calibration network: a low-latency single-sample path and a batch path.

Single sample: one session with one intra-op thread (a thread pool only adds wake-up latency for a
16-10-12 network), a preallocated (1, n_in) input and (1, n_out) output bound once with IO binding,
so a call is a copy into the bound buffer plus `run_with_iobinding`. Measured on the 2018 network:
`sess.run` 9.2 us, IO binding 6.4 us (see `softtwin_bench.network`). Batch: a second session,
created on first use, with `batch_threads` intra-op threads and no spinning between calls (it
shares 2 cores with the other stages).
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import onnxruntime as ort

from softtwin.errors import SofttwinError


class ModelLoadError(SofttwinError, ValueError):
    """A model file that is missing, corrupt, or does not fit the robot profile."""


_ORT_DTYPES = {"tensor(double)": np.float64, "tensor(float)": np.float32}


def _session_options(threads: int, spinning: bool) -> ort.SessionOptions:
    so = ort.SessionOptions()
    so.intra_op_num_threads = threads
    so.inter_op_num_threads = 1
    so.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
    so.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    so.log_severity_level = 3
    so.add_session_config_entry("session.intra_op.allow_spinning", "1" if spinning else "0")
    return so


class NetworkRuntime:
    """An ONNX calibration network loaded for inference.

    `n_inputs` (or `profile`, whose sensor channel count is used) is checked against the model's
    input width; `n_outputs` likewise against its output width. Errors are `ModelLoadError`.
    """

    def __init__(self, path: str | Path | bytes, *, n_inputs: int | None = None, n_outputs: int | None = None,
                 profile=None, io_binding: bool = True, batch_threads: int | None = None) -> None:
        if isinstance(path, (bytes, bytearray)):
            self.path = None
            self._model_bytes = bytes(path)
            where = "model"
        else:
            self.path = Path(path)
            where = str(self.path)
            if not self.path.exists():
                raise ModelLoadError(f"model file {self.path} not found")
            if not self.path.is_file():
                raise ModelLoadError(f"{self.path} is not a file")
            try:
                self._model_bytes = self.path.read_bytes()
            except OSError as exc:
                raise ModelLoadError(f"{self.path}: cannot read ({exc.strerror or exc})") from None
        if not self._model_bytes:
            raise ModelLoadError(f"{where}: empty file, not an ONNX model")
        try:
            self._sess = ort.InferenceSession(self._model_bytes, _session_options(1, spinning=False),
                                              providers=["CPUExecutionProvider"])
        except Exception as exc:  # ORT raises its own pybind exception types (InvalidProtobuf, Fail, ...)
            msg = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
            raise ModelLoadError(f"{where}: not a valid ONNX model ({msg[:200]})") from None

        inputs, outputs = self._sess.get_inputs(), self._sess.get_outputs()
        if len(inputs) != 1 or len(outputs) != 1:
            raise ModelLoadError(f"{where}: expected one input and one output, "
                                 f"got {len(inputs)} and {len(outputs)}")
        inp, out = inputs[0], outputs[0]
        if inp.type not in _ORT_DTYPES or out.type != inp.type:
            raise ModelLoadError(f"{where}: input/output must be float or double tensors, got {inp.type}/{out.type}")
        if len(inp.shape) != 2 or not isinstance(inp.shape[1], int):
            raise ModelLoadError(f"{where}: input must be [N, n_inputs], got {inp.shape}")
        if len(out.shape) != 2 or not isinstance(out.shape[1], int):
            raise ModelLoadError(f"{where}: output must be [N, n_outputs], got {out.shape}")
        self.input_tensor, self.output_tensor = inp.name, out.name
        self.n_in, self.n_out = int(inp.shape[1]), int(out.shape[1])
        self.dtype = np.dtype(_ORT_DTYPES[inp.type])

        if profile is not None:
            expected = profile.sensors.n_inputs
            if n_inputs is not None and n_inputs != expected:
                raise ValueError("n_inputs and profile disagree")
            n_inputs = expected
            who = f"profile {profile.name!r} has {expected} sensor channels"
        else:
            who = f"{n_inputs} expected"
        if n_inputs is not None and self.n_in != n_inputs:
            raise ModelLoadError(f"{where}: the model takes {self.n_in} inputs, {who}")
        if n_outputs is not None and self.n_out != n_outputs:
            raise ModelLoadError(f"{where}: the model gives {self.n_out} outputs, {n_outputs} expected")

        self.metadata: dict[str, str] = dict(self._sess.get_modelmeta().custom_metadata_map)
        self.input_names = self._names("input_names", self.n_in)
        self.output_names = self._names("output_names", self.n_out)
        self.input_units = self.metadata.get("input_units", "")
        self.output_units = self.metadata.get("output_units", "")

        self._in = np.zeros((1, self.n_in), dtype=self.dtype)
        self._out = np.zeros((1, self.n_out), dtype=self.dtype)
        self._in_row = self._in[0]
        self._out_row = self._out[0]
        self._binding = None
        if io_binding:
            self._binding = self._sess.io_binding()
            self._binding.bind_ortvalue_input(self.input_tensor, ort.OrtValue.ortvalue_from_numpy(self._in))
            self._binding.bind_ortvalue_output(self.output_tensor, ort.OrtValue.ortvalue_from_numpy(self._out))
            self._run_bound = self._sess.run_with_iobinding
        self._feed = {self.input_tensor: self._in}
        self._batch_threads = batch_threads or min(2, os.cpu_count() or 1)
        self._batch_sess = None

    def _names(self, key: str, n: int) -> tuple[str, ...]:
        try:
            names = tuple(json.loads(self.metadata.get(key, "[]")))
        except (TypeError, ValueError):
            names = ()
        return names if len(names) == n else ()

    def run_one(self, x, out: np.ndarray | None = None) -> np.ndarray:
        """One sample (n_in,) -> (n_out,) in the model's dtype; a new array unless `out` is given."""
        try:
            np.copyto(self._in_row, x, casting="same_kind")
        except ValueError:
            raise ValueError(f"expected {self.n_in} inputs, got shape {np.shape(x)}") from None
        if self._binding is not None:
            self._run_bound(self._binding)
            res = self._out_row
        else:
            res = self._sess.run(None, self._feed)[0][0]
        if out is None:
            return res.copy()
        np.copyto(out, res)
        return out

    def run_batch(self, x) -> np.ndarray:
        """A batch (N, n_in) -> (N, n_out), on the multi-threaded batch session."""
        x = np.ascontiguousarray(x, dtype=self.dtype)
        if x.ndim != 2 or x.shape[1] != self.n_in:
            raise ValueError(f"expected inputs of shape (N, {self.n_in}), got {x.shape}")
        if x.shape[0] <= 64:
            return self._sess.run(None, {self.input_tensor: x})[0]
        if self._batch_sess is None:
            self._batch_sess = ort.InferenceSession(self._model_bytes,
                                                    _session_options(self._batch_threads, spinning=False),
                                                    providers=["CPUExecutionProvider"])
        return self._batch_sess.run(None, {self.input_tensor: x})[0]

    def __call__(self, x) -> np.ndarray:
        x = np.asarray(x)
        return self.run_one(x) if x.ndim == 1 else self.run_batch(x)

    def __repr__(self) -> str:
        return f"NetworkRuntime({self.path or 'bytes'}, {self.n_in}->{self.n_out}, {self.dtype})"


def load_runtime(path: str | Path, profile=None, **kwargs) -> NetworkRuntime:
    """Convenience: `NetworkRuntime(path, profile=profile, ...)`."""
    return NetworkRuntime(path, profile=profile, **kwargs)
